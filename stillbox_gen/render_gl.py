"""GL side of :mod:`stillbox_gen.render` — import only after ``PYOPENGL_PLATFORM`` is set.

It imports nothing from :mod:`stillbox_gen.render` (which imports it lazily): the camera math
(OpenCV -> OpenGL axes, pyrender's projection) stays there, and a frame arrives here as two
matrices, ``T_cam_world`` and ``clip_from_cam``.

Uses pyrender for what it does well (headless EGL/OSMesa context creation with EGL device
selection, mipmapped texture upload; its IntrinsicsCamera projection formula) and replaces its
``Renderer`` forward pass with a lean one, because that pass is where pyrender's problems on
these machines are (DESIGN §6, docs/rendering.md):

- MSAA: pyrender draws into a hard-coded 4x multisample framebuffer and blits depth from one
  sample, so ~3 % of edge pixels get a depth that does not match their (antialiased) colour.
  Here the framebuffer is single-sample by construction: colour and depth come from the same
  fragment.
- Depth precision: pyrender reads the 24-bit depth buffer back and linearises it in float32,
  which loses precision far from the camera (error grows like z^2 / z_near). Here the
  fragment shader writes the planar z-depth ``dot(zrow, p_world)`` (perspective-correct,
  float32) into an R32F colour attachment cleared to 0: the readback IS the depth map
  (0 = nothing hit), no post-processing.
- OSMesa shader cache: pyrender's ``ShaderProgramCache`` keys programs on
  ``OpenGL.contextdata.getContext()``, a fresh ctypes pointer under OSMesa that never compares
  equal, so it recompiles (and leaks) shaders on every draw (measured: +1 program per draw,
  +2.9 MB per frame). Here the one program is compiled once per context and kept in an
  attribute; pyrender's cache is never used.
- numpy 2 removed ``np.infty`` (pyrender uses it in ``Mesh.bounds``): shimmed before import.
- Per-frame Python overhead: one VAO + one draw per texture id, uniform locations looked up
  once, rows flipped in the projection (no numpy flip copy), readback straight into the output
  arrays with the raw ``glReadPixels``.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import weakref
from collections import OrderedDict

import numpy as np

if not hasattr(np, "infty"):  # numpy >= 2: pyrender.mesh uses np.infty
    np.infty = np.inf

assert os.environ.get("PYOPENGL_PLATFORM") in ("egl", "osmesa"), "set PYOPENGL_PLATFORM first"

import OpenGL.GL as gl  # noqa: E402
from OpenGL.GL import shaders as gl_shaders  # noqa: E402
from OpenGL.raw.GL.VERSION.GL_1_0 import glReadPixels as _raw_read_pixels  # noqa: E402
from OpenGL.raw.GL.VERSION.GL_1_1 import glDrawElements as _raw_draw_elements  # noqa: E402

_VERTEX = """
#version 330 core
layout(location = 0) in vec3 position;   // world frame, metres
layout(location = 1) in vec2 uv;         // u right, v up (REPEAT)
layout(location = 2) in float light;     // direct light of world-fixed lights, [0, 1]
uniform mat4 PV;                         // clip <- world, rows flipped for top-down readback
uniform vec4 zrow;                       // OpenCV camera z of a world point: dot(zrow, p)
out vec2 v_uv;
out float v_z;
out float v_light;
void main() {
    vec4 p = vec4(position, 1.0);
    gl_Position = PV * p;
    v_z = dot(zrow, p);
    v_uv = uv;
    v_light = light;
}
"""

_FRAGMENT = """
#version 330 core
in vec2 v_uv;
in float v_z;
in float v_light;
uniform sampler2D tex;
#ifdef LIT
uniform float ambient;
#endif
layout(location = 0) out vec4 color;
layout(location = 1) out float zdepth;
void main() {
    vec4 c = texture(tex, v_uv);
#ifdef LIT
    // Lambertian, lights fixed in the world (stillbox_gen.lighting): view-independent.
    c.rgb *= ambient + (1.0 - ambient) * v_light;
#endif
    color = vec4(c.rgb, 1.0);
    zdepth = v_z;
}
"""

_FLIP_ROWS = np.diag([1.0, -1.0, 1.0, 1.0])  # GL rows are bottom-up; render them top-down
_GL_TYPES = ("buffers", "vertex_arrays", "textures", "framebuffers", "renderbuffers", "programs")

_current = None  # the GLContext made current last (make_current only when switching)
_live: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _close_all():
    """Free contexts while PyOpenGL can still be imported (not from __del__ at shutdown)."""
    for ctx in list(_live):
        try:
            ctx.close()
        except Exception:  # noqa: BLE001 - best effort at exit
            pass


class ContextError(RuntimeError):
    """The platform could not create or bind a GL context."""


class GLContext:
    """One GL context with its programs, framebuffers, current scene and texture cache."""

    def __init__(self, owner):
        self.owner = owner
        self.backend = owner.backend
        self._platform = self._create_platform(owner.backend, owner.device_index)
        self._make_current()
        gl.glPixelStorei(gl.GL_UNPACK_ALIGNMENT, 1)
        gl.glPixelStorei(gl.GL_PACK_ALIGNMENT, 1)
        defines = "#define LIT\n" if owner.shading == "lit" else ""
        frag = _FRAGMENT.replace("#version 330 core\n", "#version 330 core\n" + defines, 1)
        # A bound VAO is needed while validating the program (core profile).
        self._dummy_vao = gl.glGenVertexArrays(1)
        gl.glBindVertexArray(self._dummy_vao)
        self._program = gl_shaders.compileProgram(
            gl_shaders.compileShader(_VERTEX, gl.GL_VERTEX_SHADER),
            gl_shaders.compileShader(frag, gl.GL_FRAGMENT_SHADER),
        )
        gl.glBindVertexArray(0)
        self._loc = {
            n: gl.glGetUniformLocation(self._program, n)
            for n in ("PV", "zrow", "tex", "ambient")
        }
        gl.glUseProgram(self._program)
        gl.glUniform1i(self._loc["tex"], 0)
        if owner.shading == "lit":
            gl.glUniform1f(self._loc["ambient"], owner.ambient)
        gl.glEnable(gl.GL_DEPTH_TEST)
        gl.glDepthFunc(gl.GL_LESS)
        gl.glDisable(gl.GL_BLEND)
        gl.glDisable(gl.GL_MULTISAMPLE)
        if owner.cull_back_faces:
            gl.glEnable(gl.GL_CULL_FACE)
            gl.glFrontFace(gl.GL_CW)  # CCW in the world is CW after the row flip
        else:
            gl.glDisable(gl.GL_CULL_FACE)
        gl.glActiveTexture(gl.GL_TEXTURE0)
        self._fbos: dict[tuple[int, int], tuple[int, list[int]]] = {}
        self._fbo_bound = None
        self._textures: OrderedDict[str, object] = OrderedDict()
        self._scene_ref = None  # strong ref: the dict's id cannot be reused while cached
        self._scene_sig = None
        self._draws: list[tuple[object, int, int, int, int]] = []  # tex, vao, vbo, ebo, count
        self._zero4 = np.zeros(4, np.float32)
        self._one = np.ones(1, np.float32)
        self._check("context setup")
        self._closed = False
        _live.add(self)

    # ------------------------------------------------------------------ platform

    @staticmethod
    def _create_platform(backend: str, device_index: int | None):
        try:
            if backend == "egl":
                from pyrender.platforms import egl as pegl

                device = pegl.get_device_by_index(0 if device_index is None else int(device_index))
                platform = pegl.EGLPlatform(1, 1, device=device)
            else:
                from pyrender.platforms.osmesa import OSMesaPlatform

                platform = OSMesaPlatform(1, 1)  # we render into our own FBOs
            platform.init_context()
        except Exception as e:  # noqa: BLE001 - any platform failure means "unavailable"
            raise ContextError(f"{type(e).__name__}: {e}") from e
        if backend == "osmesa" and not platform._context:
            raise ContextError("OSMesaCreateContextAttribs returned NULL")
        return platform

    def _make_current(self):
        global _current
        if _current is not self:
            self._platform.make_current()
            _current = self

    def _check(self, what: str):
        err = gl.glGetError()
        if err != gl.GL_NO_ERROR:
            raise RuntimeError(f"OpenGL error 0x{err:x} during {what}")

    # ------------------------------------------------------------------ render

    def render(self, meshes, T_cam_world, clip_from_cam, width, height, out=None):
        """One frame into ``out = (rgb (H, W, 3) uint8, depth (H, W) float32)`` (allocated when
        None). ``T_cam_world``: ``(4, 4) float64`` world -> OpenCV camera; ``clip_from_cam``:
        ``(4, 4) float64`` OpenCV camera -> GL clip coordinates (``render.clip_from_camera``)."""
        self._make_current()
        if meshes is not self._scene_ref or self._signature(meshes) != self._scene_sig:
            self._load_scene(meshes)
        self._bind_fbo(width, height)

        # rows flipped: GL reads rows bottom-up, the images are top-down
        PV = (_FLIP_ROWS @ clip_from_cam @ T_cam_world).astype(np.float32)
        gl.glUniformMatrix4fv(self._loc["PV"], 1, gl.GL_TRUE, PV)
        gl.glUniform4fv(self._loc["zrow"], 1, T_cam_world[2].astype(np.float32))

        gl.glClearBufferfv(gl.GL_COLOR, 0, self._zero4)
        gl.glClearBufferfv(gl.GL_COLOR, 1, self._zero4)
        gl.glClearBufferfv(gl.GL_DEPTH, 0, self._one)
        for tex, vao, _vbo, _ebo, count in self._draws:
            gl.glBindTexture(gl.GL_TEXTURE_2D, tex._texid)
            gl.glBindVertexArray(vao)
            _raw_draw_elements(gl.GL_TRIANGLES, count, gl.GL_UNSIGNED_INT, None)

        if out is None:
            rgb = np.empty((height, width, 3), np.uint8)
            depth = np.empty((height, width), np.float32)
        else:
            rgb, depth = out
            assert rgb.flags.c_contiguous and depth.flags.c_contiguous
        # Raw glReadPixels straight into the output arrays (the wrapper would allocate + copy).
        gl.glReadBuffer(gl.GL_COLOR_ATTACHMENT0)
        rgb_ptr, depth_ptr = ctypes.c_void_p(rgb.ctypes.data), ctypes.c_void_p(depth.ctypes.data)
        _raw_read_pixels(0, 0, width, height, gl.GL_RGB, gl.GL_UNSIGNED_BYTE, rgb_ptr)
        gl.glReadBuffer(gl.GL_COLOR_ATTACHMENT1)
        _raw_read_pixels(0, 0, width, height, gl.GL_RED, gl.GL_FLOAT, depth_ptr)
        return rgb, depth

    # ------------------------------------------------------------------ framebuffers

    def _bind_fbo(self, width: int, height: int):
        key = (width, height)
        if key not in self._fbos:
            rbs = list(gl.glGenRenderbuffers(3))
            fbo = gl.glGenFramebuffers(1)
            gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, fbo)
            for attach, fmt, rb in (
                (gl.GL_COLOR_ATTACHMENT0, gl.GL_RGBA8, rbs[0]),
                (gl.GL_COLOR_ATTACHMENT1, gl.GL_R32F, rbs[1]),
                (gl.GL_DEPTH_ATTACHMENT, gl.GL_DEPTH_COMPONENT24, rbs[2]),
            ):
                gl.glBindRenderbuffer(gl.GL_RENDERBUFFER, rb)
                # Single-sample storage: colour and depth of a pixel come from one fragment.
                gl.glRenderbufferStorage(gl.GL_RENDERBUFFER, fmt, width, height)
                gl.glFramebufferRenderbuffer(gl.GL_FRAMEBUFFER, attach, gl.GL_RENDERBUFFER, rb)
            gl.glDrawBuffers(2, [gl.GL_COLOR_ATTACHMENT0, gl.GL_COLOR_ATTACHMENT1])
            status = gl.glCheckFramebufferStatus(gl.GL_FRAMEBUFFER)
            if status != gl.GL_FRAMEBUFFER_COMPLETE:
                raise RuntimeError(f"framebuffer {width}x{height} incomplete: 0x{status:x}")
            self._fbos[key] = (fbo, rbs)
            self._fbo_bound = None
        if self._fbo_bound != key:
            gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, self._fbos[key][0])
            gl.glViewport(0, 0, width, height)
            self._fbo_bound = key

    # ------------------------------------------------------------------ scene + textures

    @staticmethod
    def _signature(meshes) -> tuple:
        return tuple((k, id(v)) for k, v in meshes.items())

    def _load_scene(self, meshes):
        self._free_scene()
        ids = list(meshes)
        for tid in ids:
            self._texture(tid)
        self._evict_textures(keep=set(ids))
        for tid, mesh in meshes.items():
            vao, vbo, ebo, count = _upload_mesh(mesh)
            self._draws.append((self._textures[tid], vao, vbo, ebo, count))
        gl.glBindVertexArray(0)
        gl.glUseProgram(self._program)
        self._check("scene upload")
        self._scene_ref = meshes
        self._scene_sig = self._signature(meshes)

    def _free_scene(self):
        if self._draws:  # one call per object type: PyOpenGL list conversion is slow
            gl.glDeleteVertexArrays(len(self._draws), [d[1] for d in self._draws])
            gl.glDeleteBuffers(2 * len(self._draws), [b for d in self._draws for b in d[2:4]])
        self._draws = []
        self._scene_ref = None
        self._scene_sig = None

    def _texture(self, tid: str):
        if tid in self._textures:
            self._textures.move_to_end(tid)
            return self._textures[tid]
        import pyrender
        from pyrender.constants import GLTF

        img = np.asarray(self.owner.textures(tid))
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(
                f"texture {tid!r}: expected (H, W, 3) uint8, got {img.shape} {img.dtype}"
            )
        sampler = pyrender.Sampler(
            magFilter=GLTF.LINEAR,
            minFilter=GLTF.LINEAR_MIPMAP_LINEAR,  # trilinear
            wrapS=GLTF.REPEAT,
            wrapT=GLTF.REPEAT,
        )
        # pyrender flips rows on upload: image row 0 (top) lands at t = 1, i.e. v up.
        tex = pyrender.Texture(source=img, source_channels="RGB", sampler=sampler)
        tex._add_to_context()
        self._textures[tid] = tex
        return tex

    def _evict_textures(self, keep: set):
        cap = max(self.owner.max_textures, len(keep))
        for tid in list(self._textures):
            if len(self._textures) <= cap:
                break
            if tid not in keep:
                self._textures.pop(tid).delete()

    # ------------------------------------------------------------------ bookkeeping

    def stats(self) -> dict[str, int]:
        self._make_current()
        probes = {
            "buffers": gl.glIsBuffer,
            "vertex_arrays": gl.glIsVertexArray,
            "textures": gl.glIsTexture,
            "framebuffers": gl.glIsFramebuffer,
            "renderbuffers": gl.glIsRenderbuffer,
            "programs": gl.glIsProgram,
        }
        out = {name: sum(bool(fn(i)) for i in range(1, 4096)) for name, fn in probes.items()}
        out["cached_textures"] = len(self._textures)
        out["scene_draws"] = len(self._draws)
        out["framebuffer_sizes"] = len(self._fbos)
        return out

    def close(self):
        global _current
        if self._closed:
            return
        self._closed = True
        _live.discard(self)
        try:
            self._make_current()
            self._free_scene()
            for tex in self._textures.values():
                tex.delete()
            self._textures.clear()
            for fbo, rbs in self._fbos.values():
                gl.glDeleteFramebuffers(1, [fbo])
                gl.glDeleteRenderbuffers(len(rbs), rbs)
            self._fbos.clear()
            gl.glDeleteProgram(self._program)
            gl.glDeleteVertexArrays(1, [self._dummy_vao])
            gl.glFinish()
        finally:
            _destroy_platform(self._platform, self.backend)
            if _current is self:
                _current = None


def _destroy_platform(platform, backend: str):
    """Destroy the context but, for EGL, do not eglTerminate the display: it is shared by every
    context of the process (pyrender's delete_context would kill other live renderers)."""
    if backend == "egl":
        from OpenGL import EGL

        if platform._egl_context is not None:
            none = EGL.EGL_NO_SURFACE
            EGL.eglMakeCurrent(platform._egl_display, none, none, EGL.EGL_NO_CONTEXT)
            EGL.eglDestroyContext(platform._egl_display, platform._egl_context)
            platform._egl_context = None
        platform._egl_display = None  # else pyrender's Platform.__del__ would eglTerminate it
    else:
        platform.delete_context()


def _upload_mesh(mesh) -> tuple[int, int, int, int]:
    """Interleaved ``position(3) uv(2) light(1)`` float32 VBO + uint32 EBO in a new VAO
    (``light`` = 1 where the mesh has none; normals are not needed: lighting is per vertex)."""
    pos = np.asarray(mesh.positions, dtype=np.float32)
    uv = np.asarray(mesh.uv, dtype=np.float32)
    light = getattr(mesh, "light", None)
    light = np.ones(len(pos), np.float32) if light is None else np.asarray(light, np.float32)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.uint32)
    if (not (pos.shape[0] == uv.shape[0] == light.shape[0])
            or faces.ndim != 2 or faces.shape[1] != 3):
        raise ValueError(f"bad mesh shapes {pos.shape} {uv.shape} {light.shape} {faces.shape}")
    data = np.ascontiguousarray(np.hstack([pos, uv, light[:, None]]), dtype=np.float32)
    vao = gl.glGenVertexArrays(1)
    gl.glBindVertexArray(vao)
    vbo, ebo = gl.glGenBuffers(2)
    gl.glBindBuffer(gl.GL_ARRAY_BUFFER, vbo)
    gl.glBufferData(gl.GL_ARRAY_BUFFER, data.nbytes, data, gl.GL_STATIC_DRAW)
    for loc, size, offset in ((0, 3, 0), (1, 2, 12), (2, 1, 20)):
        gl.glEnableVertexAttribArray(loc)
        gl.glVertexAttribPointer(loc, size, gl.GL_FLOAT, gl.GL_FALSE, 24, ctypes.c_void_p(offset))
    gl.glBindBuffer(gl.GL_ELEMENT_ARRAY_BUFFER, ebo)
    gl.glBufferData(gl.GL_ELEMENT_ARRAY_BUFFER, faces.nbytes, faces, gl.GL_STATIC_DRAW)
    return int(vao), int(vbo), int(ebo), int(faces.size)
