"""GL objects of :mod:`stillbox_gen.gl.context`: the shader program, textures, mesh buffers,
framebuffers.

Every function takes ``gl`` (:class:`.api.GLFunctions`) and works on the current context.
Textures are uploaded exactly as pyrender's ``Texture._add_to_context`` does (the frames are
the same bytes as with pyrender); their mipmap chains can come from :mod:`texture_cache`.
"""

from __future__ import annotations

import ctypes

import numpy as np

from . import api as A


def create_framebuffer(gl, width: int, height: int, colour_formats: tuple[int, int],
                       what: str = "framebuffer") -> tuple[int, list[int]]:
    """A bound framebuffer of single-sample renderbuffers (colour and depth of a pixel come
    from one fragment): two colour attachments of ``colour_formats`` (GL internal formats,
    drawn to as outputs 0 and 1) and a 24-bit depth; ``(fbo, [rb0, rb1, rb_depth])``.
    RuntimeError naming ``what`` if the driver calls it incomplete."""
    rbs = gl.gen(gl.glGenRenderbuffers, 3)
    fbo = gl.gen(gl.glGenFramebuffers, 1)[0]
    gl.glBindFramebuffer(A.GL_FRAMEBUFFER, fbo)
    for attach, fmt, rb in ((A.GL_COLOR_ATTACHMENT0, colour_formats[0], rbs[0]),
                            (A.GL_COLOR_ATTACHMENT1, colour_formats[1], rbs[1]),
                            (A.GL_DEPTH_ATTACHMENT, A.GL_DEPTH_COMPONENT24, rbs[2])):
        gl.glBindRenderbuffer(A.GL_RENDERBUFFER, rb)
        gl.glRenderbufferStorage(A.GL_RENDERBUFFER, fmt, width, height)
        gl.glFramebufferRenderbuffer(A.GL_FRAMEBUFFER, attach, A.GL_RENDERBUFFER, rb)
    gl.glDrawBuffers(2, (A.GLenum * 2)(A.GL_COLOR_ATTACHMENT0, A.GL_COLOR_ATTACHMENT1))
    status = gl.glCheckFramebufferStatus(A.GL_FRAMEBUFFER)
    if status != A.GL_FRAMEBUFFER_COMPLETE:
        raise RuntimeError(f"{what} {width}x{height} incomplete: 0x{status:x}")
    return fbo, rbs


def compile_program(gl, vertex: str, fragment: str, validate: bool = True) -> int:
    """Compile, link and validate a program (what PyOpenGL's ``shaders.compileProgram`` does);
    RuntimeError with the driver's log on failure. ``validate=False``: the caller validates
    with :func:`validate_program` once its samplers point at distinct texture units."""
    shaders = []
    for src, kind in ((vertex, A.GL_VERTEX_SHADER), (fragment, A.GL_FRAGMENT_SHADER)):
        sh = gl.glCreateShader(kind)
        text = ctypes.c_char_p(src.encode())
        gl.glShaderSource(sh, 1, ctypes.addressof(text), None)
        gl.glCompileShader(sh)
        if not _status(gl.glGetShaderiv, sh, A.GL_COMPILE_STATUS):
            raise RuntimeError(f"shader compile failure: {_log(gl.glGetShaderInfoLog, sh)}")
        shaders.append(sh)
    prog = gl.glCreateProgram()
    for sh in shaders:
        gl.glAttachShader(prog, sh)
    gl.glLinkProgram(prog)
    if not _status(gl.glGetProgramiv, prog, A.GL_LINK_STATUS):
        raise RuntimeError(f"program link failure: {_log(gl.glGetProgramInfoLog, prog)}")
    if validate:
        validate_program(gl, prog)
    for sh in shaders:
        gl.glDeleteShader(sh)
    return int(prog)


def validate_program(gl, prog: int) -> None:
    """glValidateProgram; RuntimeError with the driver's log if it fails."""
    gl.glValidateProgram(prog)
    if not _status(gl.glGetProgramiv, prog, A.GL_VALIDATE_STATUS):
        raise RuntimeError(f"program validation failure: {_log(gl.glGetProgramInfoLog, prog)}")


def _status(fn, obj: int, what: int) -> int:
    v = ctypes.c_int(0)
    fn(obj, what, ctypes.addressof(v))
    return v.value


def _log(fn, obj: int) -> str:
    buf = ctypes.create_string_buffer(4096)
    fn(obj, len(buf), None, buf)
    return buf.value.decode(errors="replace").strip()


def _mip_sizes(w: int, h: int) -> list[tuple[int, int]]:
    """(width, height) of every mipmap level down to 1x1 (what glGenerateMipmap makes)."""
    sizes = [(w, h)]
    while sizes[-1] != (1, 1):
        sizes.append((max(1, sizes[-1][0] // 2), max(1, sizes[-1][1] // 2)))
    return sizes


def upload_texture(gl, img: np.ndarray, mip_cache=None, driver: str = "") -> int:
    """``(H, W, 3) uint8`` (row 0 = top = v 1) -> a new mipmapped GL_RGB texture name, exactly as
    pyrender's ``Texture._add_to_context`` uploads it (rows flipped, so image row 0 lands at
    t = 1; trilinear, REPEAT, border 255 as pyrender passes it), so frames are the same bytes
    as with pyrender (checked against a dataset made with the pyrender-based code).

    ``mip_cache`` (a :class:`texture_cache.TextureCache`, optional): the levels this driver's
    ``glGenerateMipmap`` made are read back once and stored; a later process uploads them level
    by level instead (the same texels, without llvmpipe's ~0.2 s JIT of the mipmap blit)."""
    tex = gl.gen(gl.glGenTextures, 1)[0]
    gl.glBindTexture(A.GL_TEXTURE_2D, tex)
    data = np.ascontiguousarray(img[::-1])
    h, w = img.shape[:2]
    sizes = _mip_sizes(w, h)
    key = chain = None
    if mip_cache is not None:
        from ..world.texture_cache import mipmap_key, source_digest

        key = mipmap_key(data, driver)
        source = source_digest(data.tobytes())  # the chain is derived from the level-0 texels
        chain = mip_cache.get_bytes(key, sum(3 * a * b for a, b in sizes), source)
    if chain is not None:
        offset = 0
        for level, (lw, lh) in enumerate(sizes):
            lvl = np.frombuffer(chain, np.uint8, count=3 * lw * lh, offset=offset)
            gl.glTexImage2D(A.GL_TEXTURE_2D, level, A.GL_RGB, lw, lh, 0, A.GL_RGB,
                            A.GL_UNSIGNED_BYTE, lvl.ctypes.data)
            offset += 3 * lw * lh
    else:
        gl.glTexImage2D(A.GL_TEXTURE_2D, 0, A.GL_RGB, w, h, 0, A.GL_RGB, A.GL_UNSIGNED_BYTE,
                        data.ctypes.data)
        gl.glGenerateMipmap(A.GL_TEXTURE_2D)
        if key is not None:
            levels = [data.reshape(-1)]
            for level, (lw, lh) in enumerate(sizes[1:], 1):
                lvl = np.empty(3 * lw * lh, np.uint8)
                gl.glGetTexImage(A.GL_TEXTURE_2D, level, A.GL_RGB, A.GL_UNSIGNED_BYTE,
                                 lvl.ctypes.data)
                levels.append(lvl)
            mip_cache.put_bytes(key, np.concatenate(levels).tobytes(), source)
    for name, value in ((A.GL_TEXTURE_MAG_FILTER, A.GL_LINEAR),
                        (A.GL_TEXTURE_MIN_FILTER, A.GL_LINEAR_MIPMAP_LINEAR),
                        (A.GL_TEXTURE_WRAP_S, A.GL_REPEAT),
                        (A.GL_TEXTURE_WRAP_T, A.GL_REPEAT)):
        gl.glTexParameteri(A.GL_TEXTURE_2D, name, value)
    border = np.full(4, 255.0, np.float32)
    gl.glTexParameterfv(A.GL_TEXTURE_2D, A.GL_TEXTURE_BORDER_COLOR, border.ctypes.data)
    gl.glBindTexture(A.GL_TEXTURE_2D, 0)
    return tex


def upload_mesh(gl, mesh, normals: bool = False) -> tuple[int, int, int, int]:
    """Interleaved ``position(3) uv(2) light(1)`` float32 VBO + uint32 EBO in a new VAO
    (``light`` = 1 where the mesh has none; normals are not needed: lighting is per vertex).
    ``normals=True`` (the material shader, :mod:`gl.shading`, lights per fragment): also
    ``normal(3)`` at location 3."""
    pos = np.asarray(mesh.positions, dtype=np.float32)
    uv = np.asarray(mesh.uv, dtype=np.float32)
    light = getattr(mesh, "light", None)
    light = np.ones(len(pos), np.float32) if light is None else np.asarray(light, np.float32)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.uint32)
    if (not (pos.shape[0] == uv.shape[0] == light.shape[0])
            or faces.ndim != 2 or faces.shape[1] != 3):
        raise ValueError(f"bad mesh shapes {pos.shape} {uv.shape} {light.shape} {faces.shape}")
    columns = [pos, uv, light[:, None]]
    layout = [(0, 3, 0), (1, 2, 12), (2, 1, 20)]  # (location, floats, byte offset)
    if normals:
        columns.append(np.asarray(mesh.normals, np.float32))
        layout.append((3, 3, 24))
    data = np.ascontiguousarray(np.hstack(columns), dtype=np.float32)
    stride = 4 * data.shape[1]
    vao = gl.gen(gl.glGenVertexArrays, 1)[0]
    gl.glBindVertexArray(vao)
    vbo, ebo = gl.gen(gl.glGenBuffers, 2)
    gl.glBindBuffer(A.GL_ARRAY_BUFFER, vbo)
    gl.glBufferData(A.GL_ARRAY_BUFFER, data.nbytes, data.ctypes.data, A.GL_STATIC_DRAW)
    for loc, size, offset in layout:
        gl.glEnableVertexAttribArray(loc)
        gl.glVertexAttribPointer(loc, size, A.GL_FLOAT, A.GL_FALSE, stride, offset)
    gl.glBindBuffer(A.GL_ELEMENT_ARRAY_BUFFER, ebo)
    gl.glBufferData(A.GL_ELEMENT_ARRAY_BUFFER, faces.nbytes, faces.ctypes.data, A.GL_STATIC_DRAW)
    return int(vao), int(vbo), int(ebo), int(faces.size)
