"""The OpenGL edge: render RGB + planar z-depth of a scene's meshes from OpenCV camera poses.

This is the only module (with its private helper :mod:`stillbox_gen.gl.context`) that touches
pyrender/OpenGL, and it imports neither at module import time: ``PYOPENGL_PLATFORM`` must be
set before the first OpenGL import, and the pipeline must be able to import this module
cheaply (and run with :class:`stillbox_gen.gl.fake.FakeRenderer`, no GL at all).

Conventions (docs/conventions.md): camera frame = OpenCV (x right, y down, z forward);
``T_world_cam`` maps camera to world coordinates; integer pixel coordinates are pixel centres;
depth is planar z-depth in metres, float32, 0 where nothing is hit. The OpenCV -> OpenGL axis
flip ``T_cam_gl = diag(1, -1, -1, 1)`` lives here (:func:`opengl_pose`) and nowhere else.

Backend choice (``backend`` argument, else env ``STILLBOX_GL``, else ``auto``): ``egl``
(headless; a GPU or Mesa's llvmpipe), ``osmesa`` (Mesa software), ``auto`` = EGL if it can be
initialised, else OSMesa. Probing uses ctypes only, so the choice is made before OpenGL is
imported. See docs/rendering.md for the design, the pyrender pitfalls avoided and timings.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
from collections.abc import Callable
from typing import Protocol

import numpy as np

# Library names probed for each backend (module-level names here so tests can simulate a
# missing one; defined in .api, the lowest layer, from which the GL side loads them).
from ..core.config import RENDER_BACKENDS, SHADING_MODES
from . import loaded as gl_loaded
from .api import EGL_LIBS, GL_LIBS, OSMESA_LIBS

# One list each, owned by the typed config (which validates them before a renderer exists).
BACKENDS = RENDER_BACKENDS
SHADINGS = SHADING_MODES

#: OpenCV camera axes -> OpenGL camera axes (y up, z backward): ``T_cam_gl``.
T_CAM_GL = np.diag([1.0, -1.0, -1.0, 1.0])

EGL_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0"
OSMESA_PACKAGES = "libosmesa6"


class RendererUnavailable(RuntimeError):
    """No usable OpenGL backend. The message is one line naming the Debian packages and env var."""


class Renderer(Protocol):
    """What the pipeline needs from a renderer (implemented by :class:`GLRenderer` and
    :class:`stillbox_gen.gl.fake.FakeRenderer`).

    ``meshes`` maps texture id -> mesh (``stillbox_gen.world.meshes.MeshData`` fields: positions
    ``(V, 3) float32`` world metres, uv ``(V, 2) float32``, faces ``(F, 3) uint32``, normals
    ``(V, 3) float32``, optional light ``(V,) float32``). Pass the SAME dict object for every
    frame/resolution of a scene: implementations cache GPU state on its identity.
    """

    def render(
        self, meshes: dict, T_world_cam: np.ndarray, K: np.ndarray, width: int, height: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """``T_world_cam: (4, 4) float64``, ``K: (3, 3) float64`` -> ``rgb (H, W, 3) uint8``,
        ``depth (H, W) float32`` planar z-depth in metres (0 = nothing hit)."""
        ...

    def render_sequence(
        self, meshes: dict, poses: np.ndarray, K: np.ndarray, width: int, height: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """``poses: (N, 4, 4) float64`` T_world_cam -> ``rgb (N, H, W, 3) uint8``,
        ``depth (N, H, W) float32``: frame i equals ``render(meshes, poses[i], ...)``."""
        ...

    def close(self) -> None: ...


# ---------------------------------------------------------------------------------- camera


def opengl_pose(T_world_cam: np.ndarray) -> np.ndarray:
    """OpenCV camera-to-world ``(4, 4)`` -> OpenGL camera-to-world ``T_world_gl`` (float64)."""
    return np.asarray(T_world_cam, dtype=np.float64) @ T_CAM_GL


def pyrender_intrinsics(K: np.ndarray) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` for ``pyrender.IntrinsicsCamera`` such that pixel centres sit at
    integer coordinates of ``K`` (conventions "Pixels and intrinsics").

    pyrender maps a camera point to the image-EDGE coordinate ``u_edge = fx X/Z + cx_pr`` (and
    the same for rows after its bottom-up -> top-down flip); pixel ``i`` spans
    ``u_edge in [i, i+1]`` so its centre is ``u_edge = i + 0.5``. Requiring ``i = fx X/Z + cx``
    at the centre gives ``cx_pr = cx + 0.5`` (and ``cy_pr = cy + 0.5``; checked on screen by
    tests/gen/test_depth_raycast.py against a ray caster)."""
    K = np.asarray(K, dtype=np.float64)
    if abs(K[0, 1]) > 1e-12 or np.any(K[2] != (0.0, 0.0, 1.0)):
        raise ValueError(f"K must be [[fx,0,cx],[0,fy,cy],[0,0,1]], got {K.tolist()}")
    return float(K[0, 0]), float(K[1, 1]), float(K[0, 2]) + 0.5, float(K[1, 2]) + 0.5


def gl_projection(fx, fy, cx, cy, width, height, z_near, z_far) -> np.ndarray:
    """OpenGL projection ``(4, 4)`` of pyrender's ``IntrinsicsCamera.get_projection_matrix``
    (same formula without the object; tests/gen/test_render.py checks they agree). Arguments in
    pyrender's convention (see :func:`pyrender_intrinsics`), clip planes in metres."""
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / width
    P[1, 1] = 2.0 * fy / height
    P[0, 2] = 1.0 - 2.0 * cx / width
    P[1, 2] = 2.0 * cy / height - 1.0
    P[3, 2] = -1.0
    P[2, 2] = (z_far + z_near) / (z_near - z_far)
    P[2, 3] = 2.0 * z_far * z_near / (z_near - z_far)
    return P


def clip_from_camera(K: np.ndarray, width: int, height: int, z_near: float,
                     z_far: float) -> np.ndarray:
    """``(4, 4) float64``: OpenCV camera coordinates -> OpenGL clip coordinates (pyrender's
    projection of :func:`pyrender_intrinsics` after ``T_gl_cam``; ``T_CAM_GL`` is its own
    inverse). Rows are NOT flipped for top-down readback: that is the GL side's business."""
    fx, fy, cx, cy = pyrender_intrinsics(K)
    return gl_projection(fx, fy, cx, cy, width, height, z_near, z_far) @ T_CAM_GL


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid ``(4, 4)`` transform (cheaper than geometry's batched version)."""
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


# --------------------------------------------------------------------------------- backends


def _load_any(names: tuple[str, ...]):
    for name in names:
        try:
            return ctypes.CDLL(name)
        except OSError:
            continue
    return None


def probe_egl(device_index: int = 0) -> str | None:
    """None if an EGL display can be initialised on device ``device_index``, else the reason.

    ctypes only: nothing of PyOpenGL is imported, so a failed probe still allows OSMesa."""
    egl = _load_any(EGL_LIBS)
    if egl is None:
        return f"{EGL_LIBS[0]} not found"
    if _load_any(GL_LIBS) is None:
        return f"{GL_LIBS[0]} not found"
    egl.eglGetProcAddress.restype = ctypes.c_void_p
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    egl.eglGetDisplay.restype = ctypes.c_void_p
    egl.eglGetDisplay.argtypes = [ctypes.c_void_p]
    egl.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    display = None
    query = egl.eglGetProcAddress(b"eglQueryDevicesEXT")
    get_display = egl.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
    if query and get_display:
        vp, ip = ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_int)
        query_fn = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, vp, ip)(query)
        n = ctypes.c_int(0)
        devices = (ctypes.c_void_p * 16)()
        if not query_fn(16, devices, ctypes.byref(n)) or n.value < 1:
            return "no EGL device"
        if device_index >= n.value:
            return f"EGL device {device_index} requested, {n.value} available"
        c_vp = ctypes.c_void_p
        display_fn = ctypes.CFUNCTYPE(c_vp, ctypes.c_uint, c_vp, c_vp)(get_display)
        display = display_fn(0x313F, devices[device_index], None)  # EGL_PLATFORM_DEVICE_EXT
    elif device_index == 0:
        display = egl.eglGetDisplay(None)
    if not display:
        return "no EGL display"
    major, minor = ctypes.c_int(), ctypes.c_int()
    if not egl.eglInitialize(display, ctypes.byref(major), ctypes.byref(minor)):
        return "eglInitialize failed (no Mesa/GPU driver?)"
    # No eglTerminate: the display is per process and shared with live contexts (terminating
    # it would invalidate them); pyrender initialises the same display again, which is a no-op.
    return None


def probe_osmesa() -> str | None:
    """None if libOSMesa can be loaded and exports OSMesaCreateContextAttribs, else the reason."""
    lib = _load_any(OSMESA_LIBS)
    if lib is None:
        return f"{OSMESA_LIBS[-1]} not found"
    if not hasattr(lib, "OSMesaCreateContextAttribs"):
        return "libOSMesa lacks OSMesaCreateContextAttribs"
    return None


def _unavailable(egl_why: str | None, osmesa_why: str | None) -> RendererUnavailable:
    parts = []
    if egl_why is not None:
        parts.append(f"EGL: {egl_why} (apt-get install {EGL_PACKAGES})")
    if osmesa_why is not None:
        parts.append(f"OSMesa: {osmesa_why} (apt-get install {OSMESA_PACKAGES})")
    return RendererUnavailable(
        "no OpenGL backend: " + "; ".join(parts) + "; choose one with STILLBOX_GL=egl|osmesa"
    )


def select_backend(requested: str = "auto", device_index: int | None = None) -> str:
    """Resolve ``"auto" | "egl" | "osmesa"`` (env ``STILLBOX_GL`` overrides ``auto``) to a
    working backend, or raise :class:`RendererUnavailable`.

    If a GL platform was already loaded in this process (:func:`stillbox_gen.gl.loaded`), its
    platform is the only possible one."""
    if requested not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {requested!r}")
    if requested == "auto":
        requested = os.environ.get("STILLBOX_GL", "auto").strip().lower() or "auto"
        if requested not in BACKENDS:
            raise RendererUnavailable(f"STILLBOX_GL={requested!r}: choose egl or osmesa")
    current = os.environ.get("PYOPENGL_PLATFORM")
    if gl_loaded() and current in ("egl", "osmesa"):
        if requested not in ("auto", current):
            raise RendererUnavailable(
                f"OpenGL already initialised for {current} in this process; cannot use "
                f"{requested} (one GL platform per process: set STILLBOX_GL before starting)"
            )
        return current  # it already works in this process: no need to probe
    dev = 0 if device_index is None else int(device_index)
    if requested == "egl":
        why = probe_egl(dev)
        if why is not None:
            raise _unavailable(why, None)
        return "egl"
    if requested == "osmesa":
        why = probe_osmesa()
        if why is not None:
            raise _unavailable(None, why)
        return "osmesa"
    egl_why = probe_egl(dev)
    if egl_why is None:
        return "egl"
    osmesa_why = probe_osmesa()
    if osmesa_why is None:
        return "osmesa"
    raise _unavailable(egl_why, osmesa_why)


def _prepare_platform(backend: str, device_index: int | None) -> None:
    """Set the env vars PyOpenGL/pyrender read, before their first import."""
    os.environ["PYOPENGL_PLATFORM"] = backend
    if backend == "egl" and device_index is not None:
        os.environ["EGL_DEVICE_ID"] = str(int(device_index))  # what pyrender reads


# --------------------------------------------------------------------------------- renderer


class GLRenderer:
    """Offscreen renderer on pyrender's EGL/OSMesa platforms with a lean single-sample pass.

    textures: ``texture_id -> (H, W, 3) uint8`` (image row 0 = top of the texture = v = 1);
    each id is uploaded once per process (LRU of ``max_textures``, never evicting the current
    scene's). shading: ``"flat"`` (unlit texture colour) or ``"lit"`` (texture colour times
    ``ambient + (1 - ambient) * light``, ``light`` = the mesh's per-vertex direct light from
    world-fixed lights, :mod:`stillbox_gen.world.lighting`; view-independent, so brightness
    constancy holds in both modes). z_near / z_far: clip planes, metres.
    device_index: EGL device (GPU) to use; None = env ``EGL_DEVICE_ID`` or 0.
    cache_dir: folder for the driver's mipmap chains (:mod:`texture_cache`; the bank's cache
    folder, ``texture_cache.cache_folder``), None = generate mipmaps in every process.
    cull_back_faces: skip back faces (~1.5x faster on llvmpipe). Relies on the MeshData
    contract: faces counter-clockwise seen from the front (outside; walls: inside the box),
    checked on sampled scenes by tests/gen/test_depth_raycast.py.

    The GL context is created lazily on the first render. One scene's GPU buffers are cached
    on the identity of the ``meshes`` dict (and of its values) and freed when another arrives.
    """

    def __init__(
        self,
        textures: Callable[[str], np.ndarray],
        shading: str = "flat",
        backend: str = "auto",
        z_near: float = 0.05,
        z_far: float = 500.0,
        ambient: float = 0.35,
        device_index: int | None = None,
        max_textures: int = 256,
        cull_back_faces: bool = True,
        cache_dir=None,
    ):
        if shading not in SHADINGS:
            raise ValueError(f"shading must be one of {SHADINGS}, got {shading!r}")
        if not 0 < z_near < z_far:
            raise ValueError(f"need 0 < z_near < z_far, got {z_near}, {z_far}")
        if device_index is None and os.environ.get("EGL_DEVICE_ID"):
            device_index = int(os.environ["EGL_DEVICE_ID"])
        self.backend = select_backend(backend, device_index)
        self.textures = textures
        self.shading = shading
        self.z_near = float(z_near)
        self.z_far = float(z_far)
        self.ambient = float(ambient)
        self.device_index = device_index
        self.max_textures = int(max_textures)
        self.cull_back_faces = bool(cull_back_faces)
        self.mip_cache = None  # texture_cache.TextureCache of the driver's mipmap chains
        if cache_dir is not None:
            from ..world.texture_cache import TextureCache

            self.mip_cache = TextureCache(cache_dir)
        self._gl = None
        self._clip_cache: dict[tuple, np.ndarray] = {}

    def _context(self):
        if self._gl is None:
            _prepare_platform(self.backend, self.device_index)
            from . import context as render_gl

            try:
                self._gl = render_gl.GLContext(self)
            except render_gl.ContextError as e:
                other = "osmesa" if self.backend == "egl" else "egl"
                raise RendererUnavailable(
                    f"{self.backend} context creation failed ({e}); try STILLBOX_GL={other} "
                    f"in a fresh process (apt-get install {EGL_PACKAGES} / {OSMESA_PACKAGES})"
                ) from e
        return self._gl

    def _clip(self, K, width: int, height: int) -> np.ndarray:
        """:func:`clip_from_camera` cached per (K, size): it is the same for a whole scene."""
        K = np.asarray(K, dtype=np.float64)
        key = (K.tobytes(), width, height)
        M = self._clip_cache.get(key)
        if M is None:
            M = clip_from_camera(K, width, height, self.z_near, self.z_far)
            if len(self._clip_cache) > 64:
                self._clip_cache.clear()
            self._clip_cache[key] = M
        return M

    def _frame(self, gl, meshes, T_world_cam, K, width: int, height: int, out=None):
        T_cam_world = invert_rigid(np.asarray(T_world_cam, dtype=np.float64))
        return gl.render(meshes, T_cam_world, self._clip(K, width, height), width, height, out)

    def render(self, meshes, T_world_cam, K, width, height):
        """One frame: ``rgb (H, W, 3) uint8``, ``depth (H, W) float32`` (see :class:`Renderer`)."""
        return self._frame(self._context(), meshes, T_world_cam, K, int(width), int(height))

    def render_sequence(self, meshes, poses, K, width, height):
        """``poses: (N, 4, 4) float64`` -> ``rgb (N, H, W, 3) uint8``,
        ``depth (N, H, W) float32``."""
        poses = np.asarray(poses, dtype=np.float64)
        rgb = np.empty((len(poses), height, width, 3), np.uint8)
        depth = np.empty((len(poses), height, width), np.float32)
        gl = self._context()
        for i, T in enumerate(poses):
            self._frame(gl, meshes, T, K, int(width), int(height), out=(rgb[i], depth[i]))
        return rgb, depth

    def render_labels(self, mesh, poses, K, width, height):
        """Instance ids and normals of ``mesh`` (``world.label_mesh.InstanceMesh`` of the scene
        whose meshes :meth:`render_sequence` draws) from ``poses (N, 4, 4) float64``
        T_world_cam -> ``normals (N, H, W, 3) float32`` unit, OpenCV camera frame, towards the
        camera (0 = nothing hit), ``ids (N, H, W) uint16`` (``instances.NO_HIT`` = nothing).
        A pass of its own (:mod:`.labels`): RGB and depth are unchanged by it."""
        poses = np.asarray(poses, dtype=np.float64)
        w, h = int(width), int(height)
        normals = np.empty((len(poses), h, w, 3), np.float32)
        ids = np.empty((len(poses), h, w), np.uint16)
        gl, clip = self._context(), self._clip(K, w, h)
        for i, T in enumerate(poses):
            gl.render_labels(mesh, invert_rigid(T), clip, w, h, normals[i], ids[i])
        return normals, ids

    def describe(self) -> dict[str, str]:
        """What rendered: ``backend`` (egl / osmesa), ``vendor``, ``renderer``, ``version``
        (the GL strings; on Mesa the version names the Mesa release, e.g. ``4.5 (Core
        Profile) Mesa 24.2.8``). Creates the context if needed. Recorded in dataset.json: the
        byte-identity of a dataset holds for one renderer and driver."""
        vendor, renderer, version = self._context().driver_strings()
        return {"backend": self.backend, "vendor": vendor, "renderer": renderer,
                "version": version}

    def stats(self) -> dict[str, int]:
        """Live GL object counts (buffers, vertex arrays, textures, framebuffers, programs) and
        cache sizes, for leak tests. Creates the context if needed."""
        return self._context().stats()

    def close(self) -> None:
        """Free every GL object and the context. Safe to call twice."""
        if self._gl is not None:
            self._gl.close()
            self._gl = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        if sys.is_finalizing():
            return  # context.py's atexit hook frees contexts before shutdown
        try:
            self.close()
        except Exception:  # noqa: BLE001 - never raise from __del__
            pass


#: The class's name before it stopped using pyrender's renderer (its platforms are only the
#: fallback now); kept so that code written against it still runs.
PyrenderRenderer = GLRenderer
