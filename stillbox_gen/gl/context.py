"""GL side of :mod:`stillbox_gen.gl.renderer` — import only after ``PYOPENGL_PLATFORM`` is set.

It imports nothing from :mod:`stillbox_gen.gl.renderer` (which imports it lazily): the camera math
(OpenCV -> OpenGL axes, pyrender's projection) stays there, and a frame arrives here as two
matrices, ``T_cam_world`` and ``clip_from_cam``.

Follows pyrender where it is right (its EGL/OSMesa context attributes and its mipmapped texture
upload, both redone with ctypes so a worker never imports pyrender, trimesh, scipy or
PyOpenGL — :mod:`.platform` with pyrender's platforms as the fallback, :mod:`.objects`,
:mod:`.api`; its IntrinsicsCamera projection formula) and replaces its ``Renderer``
forward pass with a lean one, because that pass is where pyrender's problems on these
machines are (docs/rendering.md, "What is done differently from stock pyrender"):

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
- numpy 2 removed ``np.infty`` (pyrender uses it in ``Mesh.bounds``): shimmed, for the
  pyrender fallback and for callers (doctor, tests) that import pyrender after this module.
- Per-frame Python overhead: one VAO + one draw per texture id (material scenes: one draw per
  primitive of a cached template, :mod:`.instanced`), uniform locations looked up
  once, rows flipped in the projection (no numpy flip copy), readback straight into the output
  arrays with the raw ``glReadPixels``.
"""

from __future__ import annotations

import atexit
import os
import weakref
from collections import OrderedDict

import numpy as np

if not hasattr(np, "infty"):  # numpy >= 2: pyrender.mesh uses np.infty
    np.infty = np.inf

assert os.environ.get("PYOPENGL_PLATFORM") in ("egl", "osmesa"), "set PYOPENGL_PLATFORM first"

from ..world.instances import SceneDraws  # noqa: E402
from . import api as A  # noqa: E402
from .api import GLFunctions  # noqa: E402
from .instanced import SceneBuffers, draw_items  # noqa: E402
from .labels import LabelPass  # noqa: E402
from .objects import compile_program, create_framebuffer, upload_mesh, upload_texture  # noqa: E402
from .platform import ContextError, create_context  # noqa: E402,F401 - re-exported
from .shading import (  # noqa: E402
    MATTE_FRAGMENT,
    MATTE_VERTEX,
    MaterialProgram,
    face_intrinsics,
    face_views,
    upload_cube_map,
)

gl: GLFunctions | None = None  # the entry points, resolved once per process (first context)

_FLIP_ROWS = np.diag([1.0, -1.0, 1.0, 1.0])  # GL rows are bottom-up; render them top-down
_GL_TYPES = ("buffers", "vertex_arrays", "textures", "framebuffers", "renderbuffers", "programs")

_current = None  # the GLContext made current last (make_current only when switching)
_live: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _close_all():
    """Free contexts while the GL libraries are still loaded (not from __del__ at shutdown)."""
    for ctx in list(_live):
        try:
            ctx.close()
        except Exception:  # noqa: BLE001 - best effort at exit
            pass


class GLContext:
    """One GL context with its programs, framebuffers, current scene and texture cache."""

    def __init__(self, owner):
        self.owner = owner
        self.backend = owner.backend
        global gl
        self._platform = self._create_platform(owner.backend, owner.device_index)
        self._make_current()
        if gl is None:
            gl = GLFunctions(self._platform.get_proc)
        gl.glPixelStorei(A.GL_UNPACK_ALIGNMENT, 1)
        gl.glPixelStorei(A.GL_PACK_ALIGNMENT, 1)
        defines = "#define LIT\n" if owner.shading == "lit" else ""
        frag = MATTE_FRAGMENT.replace("#version 330 core\n", "#version 330 core\n" + defines, 1)
        # A bound VAO is needed while validating the program (core profile).
        self._dummy_vao = gl.gen(gl.glGenVertexArrays, 1)[0]
        gl.glBindVertexArray(self._dummy_vao)
        self._program = compile_program(gl, MATTE_VERTEX, frag)
        gl.glBindVertexArray(0)
        self._loc = {
            n: gl.glGetUniformLocation(self._program, n.encode())
            for n in ("PV", "zrow", "tex", "ambient")
        }
        gl.glUseProgram(self._program)
        gl.glUniform1i(self._loc["tex"], 0)
        if owner.shading == "lit":
            gl.glUniform1f(self._loc["ambient"], owner.ambient)
        gl.glEnable(A.GL_DEPTH_TEST)
        gl.glDepthFunc(A.GL_LESS)
        gl.glDisable(A.GL_BLEND)
        gl.glDisable(A.GL_MULTISAMPLE)
        if owner.cull_back_faces:
            gl.glEnable(A.GL_CULL_FACE)
            gl.glFrontFace(A.GL_CW)  # CCW in the world is CW after the row flip
        else:
            gl.glDisable(A.GL_CULL_FACE)
        gl.glActiveTexture(A.GL_TEXTURE0)
        self._fbos: dict[tuple[int, int], tuple[int, list[int]]] = {}
        self._fbo_bound = None
        self._textures: OrderedDict[str, int] = OrderedDict()  # id -> GL texture name
        self._scene_ref = None  # strong ref: the dict's id cannot be reused while cached
        self._scene_sig = None
        self._draws: list[tuple[int, int, int, int, int]] = []  # tex, vao, vbo, ebo, count
        self._material: MaterialProgram | None = None  # compiled on the first shaded scene
        self._shaded = False  # the current scene uses the material program
        self._cube: int | None = None  # the current scene's cube map
        self._buffers: SceneBuffers | None = None  # material scenes (world.instances)
        self._templates: dict = {}  # mesh template key -> (vao, vbo, ebo), kept per context
        self._driver_id: str | None = None
        self._labels: LabelPass | None = None  # the id/normal pass, compiled on first use
        self._zero4 = np.zeros(4, np.float32)
        self._one = np.ones(1, np.float32)
        self._check("context setup")
        self._closed = False
        _live.add(self)

    # ------------------------------------------------------------------ platform

    @staticmethod
    def _create_platform(backend: str, device_index: int | None):
        return create_context(backend, device_index)  # .platform: direct, pyrender fallback

    def _make_current(self):
        global _current
        if _current is not self:
            self._platform.make_current()
            _current = self

    def _check(self, what: str):
        err = gl.glGetError()
        if err != A.GL_NO_ERROR:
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

        self._draw(T_cam_world, clip_from_cam)
        if out is None:
            rgb = np.empty((height, width, 3), np.uint8)
            depth = np.empty((height, width), np.float32)
        else:
            rgb, depth = out
            assert rgb.flags.c_contiguous and depth.flags.c_contiguous
        # glReadPixels straight into the output arrays (no allocation, no copy).
        gl.glReadBuffer(A.GL_COLOR_ATTACHMENT0)
        gl.glReadPixels(0, 0, width, height, A.GL_RGB, A.GL_UNSIGNED_BYTE, rgb.ctypes.data)
        gl.glReadBuffer(A.GL_COLOR_ATTACHMENT1)
        gl.glReadPixels(0, 0, width, height, A.GL_RED, A.GL_FLOAT, depth.ctypes.data)
        return rgb, depth

    def render_labels(self, mesh, T_cam_world, clip_from_cam, width, height, normals, ids):
        """The id/normal pass (:mod:`.labels`) of ``mesh`` (a ``world.label_mesh.InstanceMesh``)
        from the same camera as :meth:`render`, into ``normals (H, W, 3) float32`` and ``ids
        (H, W) uint16``; the RGB/depth pass's program and framebuffer are rebound after."""
        from ..world.label_mesh import NO_HIT

        self._make_current()
        if self._labels is None:
            self._labels = LabelPass(gl, NO_HIT)
        PV = (_FLIP_ROWS @ clip_from_cam @ T_cam_world).astype(np.float32)
        self._labels.render(gl, mesh, PV, T_cam_world[:3, :3], width, height, normals, ids)
        gl.glBindVertexArray(0)
        gl.glUseProgram(self._material.program if self._shaded else self._program)
        self._fbo_bound = None  # the next render() rebinds its own framebuffer
        self._check("label pass")

    def _draw(self, T_cam_world, clip_from_cam, items=None):
        """Clear the bound framebuffer and draw the current scene from ``T_cam_world``
        (material scenes: draw list ``items``, default the scene's)."""
        # rows flipped: GL reads rows bottom-up, the images are top-down
        PV = (_FLIP_ROWS @ clip_from_cam @ T_cam_world).astype(np.float32)
        zrow = T_cam_world[2].astype(np.float32)
        if self._shaded:
            self._material.set_view(gl, PV, zrow, T_cam_world)
        else:
            gl.glUniformMatrix4fv(self._loc["PV"], 1, A.GL_TRUE, PV.ctypes.data)
            gl.glUniform4fv(self._loc["zrow"], 1, zrow.ctypes.data)
        gl.glClearBufferfv(A.GL_COLOR, 0, self._zero4.ctypes.data)
        gl.glClearBufferfv(A.GL_COLOR, 1, self._zero4.ctypes.data)
        gl.glClearBufferfv(A.GL_DEPTH, 0, self._one.ctypes.data)
        bind_texture, bind_vao, draw = gl.glBindTexture, gl.glBindVertexArray, gl.glDrawElements
        if not self._shaded:
            for tex, vao, _vbo, _ebo, count in self._draws:
                bind_texture(A.GL_TEXTURE_2D, tex)
                bind_vao(vao)
                draw(A.GL_TRIANGLES, count, A.GL_UNSIGNED_INT, None)
            return
        draw_items(gl, self._material.loc, self._buffers.items if items is None else items)

    def _render_environment(self, shading):
        """The scene's cube map: six 90-degree views from ``shading.env_origin`` with the
        material program minus reflections, read back and uploaded mipmapped to unit 1."""
        size = shading.env_size
        clip = self.owner._clip(face_intrinsics(size), size, size)  # the owner's camera math
        faces = np.empty((6, size, size, 3), np.uint8)
        self._bind_fbo(size, size)
        gl.glUniform1f(self._material.loc["use_env"], 0.0)
        gl.glFrontFace(A.GL_CCW)  # the face frames are mirrored: windings flip back
        gl.glReadBuffer(A.GL_COLOR_ATTACHMENT0)
        for i, T in enumerate(face_views(shading.env_origin)):
            self._draw(T, clip, self._buffers.env_items)
            gl.glReadPixels(0, 0, size, size, A.GL_RGB, A.GL_UNSIGNED_BYTE, faces[i].ctypes.data)
        gl.glFrontFace(A.GL_CW)
        gl.glUniform1f(self._material.loc["use_env"], 1.0)
        self._cube = upload_cube_map(gl, faces)

    # ------------------------------------------------------------------ framebuffers

    def _bind_fbo(self, width: int, height: int):
        key = (width, height)
        if key not in self._fbos:
            self._fbos[key] = create_framebuffer(gl, width, height, (A.GL_RGBA8, A.GL_R32F))
            self._fbo_bound = None
        if self._fbo_bound != key:
            gl.glBindFramebuffer(A.GL_FRAMEBUFFER, self._fbos[key][0])
            gl.glViewport(0, 0, width, height)
            self._fbo_bound = key

    # ------------------------------------------------------------------ scene + textures

    @staticmethod
    def _signature(meshes) -> tuple:
        if isinstance(meshes, SceneDraws):
            return ("draws", id(meshes.draws))
        return tuple((k, id(v)) for k, v in meshes.items())

    def _load_scene(self, meshes):
        """Upload a scene: ``texture id -> MeshData`` (the matte program) or a
        ``world.instances.SceneDraws`` (the material program: cached templates)."""
        self._free_scene()
        self._shaded = isinstance(meshes, SceneDraws)
        ids = meshes.textures() if self._shaded else list(meshes)
        for tid in ids:
            self._texture(tid)
        self._evict_textures(keep=set(ids))
        if not self._shaded:
            for tid, mesh in meshes.items():
                vao, vbo, ebo, count = upload_mesh(gl, mesh)
                self._draws.append((self._textures[tid], vao, vbo, ebo, count))
            gl.glBindVertexArray(0)
            gl.glUseProgram(self._program)
        else:
            if self._material is None:
                gl.glBindVertexArray(self._dummy_vao)  # validation needs a bound VAO
                self._material = MaterialProgram(gl)
                gl.glBindVertexArray(0)
            self._buffers = SceneBuffers(gl, meshes, self._templates, self._texture)
            gl.glUseProgram(self._material.program)
            self._material.set_scene(gl, meshes.shading)
            if meshes.shading.env_size:
                self._render_environment(meshes.shading)
        self._check("scene upload")
        self._scene_ref = meshes
        self._scene_sig = self._signature(meshes)

    def _free_scene(self):
        if self._draws:  # one call per object type
            gl.delete(gl.glDeleteVertexArrays, [d[1] for d in self._draws])
            gl.delete(gl.glDeleteBuffers, [b for d in self._draws for b in d[2:4]])
        self._draws = []
        if self._buffers is not None:
            self._buffers.free(gl)
            self._buffers = None
        if self._cube is not None:
            gl.delete(gl.glDeleteTextures, [self._cube])
            self._cube = None
        self._scene_ref = None
        self._scene_sig = None

    def _texture(self, tid: str) -> int:
        if tid in self._textures:
            self._textures.move_to_end(tid)
            return self._textures[tid]
        img = np.asarray(self.owner.textures(tid))
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(
                f"texture {tid!r}: expected (H, W, 3) uint8, got {img.shape} {img.dtype}"
            )
        self._textures[tid] = upload_texture(gl, img, self.owner.mip_cache, self._driver())
        return self._textures[tid]

    def driver_strings(self) -> tuple[str, str, str]:
        """``(GL_VENDOR, GL_RENDERER, GL_VERSION)`` of this context (the version string names
        the Mesa release on Mesa)."""
        return tuple(self._driver().split(" | ", 2))

    def _driver(self) -> str:
        """``vendor | renderer | version`` of this context (keys the cached mipmaps)."""
        if self._driver_id is None:
            self._driver_id = " | ".join(
                (gl.glGetString(e) or b"?").decode(errors="replace")
                for e in (A.GL_VENDOR, A.GL_RENDERER, A.GL_VERSION))
        return self._driver_id

    def _evict_textures(self, keep: set):
        cap = max(self.owner.max_textures, len(keep))
        for tid in list(self._textures):
            if len(self._textures) <= cap:
                break
            if tid not in keep:
                gl.delete(gl.glDeleteTextures, [self._textures.pop(tid)])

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
        out["scene_draws"] = len(self._draws) + len(self._buffers.items if self._buffers else ())
        out["cached_templates"] = len(self._templates)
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
            for vao, vbo, ebo in self._templates.values():
                gl.delete(gl.glDeleteVertexArrays, [vao])
                gl.delete(gl.glDeleteBuffers, [vbo, ebo])
            self._templates.clear()
            gl.delete(gl.glDeleteTextures, self._textures.values())
            self._textures.clear()
            for fbo, rbs in self._fbos.values():
                gl.delete(gl.glDeleteFramebuffers, [fbo])
                gl.delete(gl.glDeleteRenderbuffers, rbs)
            self._fbos.clear()
            gl.glDeleteProgram(self._program)
            if self._labels is not None:
                self._labels.close(gl)
            if self._material is not None:
                gl.glDeleteProgram(self._material.program)
            gl.delete(gl.glDeleteVertexArrays, [self._dummy_vao])
            gl.glFinish()
        finally:
            self._platform.close()  # never eglTerminate: the display is shared
            if _current is self:
                _current = None
