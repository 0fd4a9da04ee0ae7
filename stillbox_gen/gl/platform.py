"""Headless GL contexts made directly (ctypes on libEGL / libOSMesa, :mod:`.api`), pyrender's
platforms as the fallback. Import only after ``PYOPENGL_PLATFORM`` is set (the fallback needs it;
``renderer._prepare_platform``).

Why not pyrender here: ``from pyrender.platforms import egl`` runs ``pyrender/__init__``, which
imports trimesh, scipy and networkx — ~2 s of CPU per process on a busy core, more than the whole of
a small shard's rendering (docs/rendering.md, "What is done differently from stock pyrender"). The
direct path asks for exactly what pyrender's platforms ask for (same EGL config and context
attributes, GL 4.1 core on EGL, 3.3 core on OSMesa, a 1x1 OSMesa buffer: we draw into our own
framebuffers), so the frames are the same bytes (tests/gen/test_render.py compares both paths).

``STILLBOX_GL_CONTEXT``: ``direct`` (default) or ``pyrender`` (force the fallback, e.g. to rule
the direct path out when a driver misbehaves). The direct path falling back to pyrender on an
error is automatic.

A context object has ``make_current()``, ``get_proc(name: bytes) -> address`` (the GL entry
points, :class:`.api.GLFunctions`) and ``close()``; ``close`` never ``eglTerminate``s the
display: it is shared by every context of the process.
"""

from __future__ import annotations

import ctypes
import os

from . import api as A

CONTEXT_PATHS = ("direct", "pyrender")


class ContextError(RuntimeError):
    """The platform could not create or bind a GL context."""


def context_path() -> str:
    """``STILLBOX_GL_CONTEXT`` (``direct`` | ``pyrender``), default ``direct``."""
    v = os.environ.get("STILLBOX_GL_CONTEXT", "direct").strip().lower() or "direct"
    if v not in CONTEXT_PATHS:
        raise ContextError(f"STILLBOX_GL_CONTEXT={v!r}: choose one of {CONTEXT_PATHS}")
    return v


def create_context(backend: str, device_index: int | None):
    """A current context on ``backend`` (``egl`` on EGL device ``device_index`` (None = 0), or
    ``osmesa``). Tries the direct path, then pyrender's; ContextError if both fail."""
    errors = []
    paths = ("direct", "pyrender") if context_path() == "direct" else ("pyrender",)
    for path in paths:
        try:
            if path == "direct":
                ctx = _EGLContext(device_index) if backend == "egl" else _OSMesaContext()
            else:
                ctx = _PyrenderContext(backend, device_index)
            ctx.make_current()
            ctx.path = path
            return ctx
        except Exception as e:  # noqa: BLE001 - any platform failure: try the next path
            errors.append(f"{path}: {type(e).__name__}: {e}")
    raise ContextError("; ".join(errors))


def _load_first(names: tuple[str, ...]) -> ctypes.CDLL:
    for name in names:
        try:
            return ctypes.CDLL(name)
        except OSError:
            continue
    raise ContextError(f"{names[0]} not found")


class _EGLContext:
    """Surfaceless EGL context (GL 4.1 core) on one EGL device, through ctypes only."""

    def __init__(self, device_index: int | None):
        _load_first(A.GL_LIBS)  # GLVND: the GL dispatch library must be loaded for EGL's GL
        self._egl = egl = A.load_egl(_load_first(A.EGL_LIBS))
        display = self._display(egl, 0 if device_index is None else int(device_index))
        major, minor = ctypes.c_int(), ctypes.c_int()
        if not display or not egl.eglInitialize(display, ctypes.byref(major),
                                                 ctypes.byref(minor)):
            raise ContextError(f"eglInitialize failed (0x{egl.eglGetError():x})")
        config_attributes = A.int_array([
            A.EGL_SURFACE_TYPE, A.EGL_PBUFFER_BIT,
            A.EGL_BLUE_SIZE, 8, A.EGL_RED_SIZE, 8, A.EGL_GREEN_SIZE, 8, A.EGL_DEPTH_SIZE, 24,
            A.EGL_COLOR_BUFFER_TYPE, A.EGL_RGB_BUFFER,
            A.EGL_RENDERABLE_TYPE, A.EGL_OPENGL_BIT, A.EGL_CONFORMANT, A.EGL_OPENGL_BIT,
            A.EGL_NONE,
        ])
        context_attributes = A.int_array([
            A.EGL_CONTEXT_MAJOR_VERSION, 4, A.EGL_CONTEXT_MINOR_VERSION, 1,
            A.EGL_CONTEXT_OPENGL_PROFILE_MASK, A.EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT,
            A.EGL_NONE,
        ])
        config, n = ctypes.c_void_p(), ctypes.c_int(0)
        if not egl.eglChooseConfig(display, config_attributes, ctypes.byref(config), 1,
                                   ctypes.byref(n)) or n.value < 1:
            raise ContextError("eglChooseConfig found no config")
        if not egl.eglBindAPI(A.EGL_OPENGL_API):
            raise ContextError("eglBindAPI(EGL_OPENGL_API) failed")
        context = egl.eglCreateContext(display, config, None, context_attributes)
        if not context:
            raise ContextError(f"eglCreateContext failed (0x{egl.eglGetError():x})")
        self._display_handle, self._context = display, context

    @staticmethod
    def _display(egl, device_index: int):
        """The EGL display of device ``device_index`` (EGL_EXT_platform_device, as pyrender),
        else the default display for device 0 (with ``DISPLAY`` unset: never an X server)."""
        query = egl.eglGetProcAddress(b"eglQueryDevicesEXT")
        get_display = egl.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
        if query and get_display:
            vp = ctypes.c_void_p
            query_fn = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, vp, vp)(query)
            display_fn = ctypes.CFUNCTYPE(vp, ctypes.c_uint, vp, vp)(get_display)
            n = ctypes.c_int(0)
            if not query_fn(0, None, ctypes.byref(n)) or n.value < 1:
                raise ContextError("no EGL device")
            devices = (vp * n.value)()
            if not query_fn(n.value, devices, ctypes.byref(n)) or device_index >= n.value:
                raise ContextError(f"EGL device {device_index} requested, {n.value} available")
            return display_fn(A.EGL_PLATFORM_DEVICE_EXT, devices[device_index], None)
        if device_index != 0:
            raise ContextError("EGL_EXT_device_enumeration missing: only device 0")
        saved = os.environ.pop("DISPLAY", None)
        try:
            return egl.eglGetDisplay(None)  # EGL_DEFAULT_DISPLAY
        finally:
            if saved is not None:
                os.environ["DISPLAY"] = saved

    def get_proc(self, name: bytes):
        return self._egl.eglGetProcAddress(name)

    def make_current(self):
        if not self._egl.eglMakeCurrent(self._display_handle, None, None, self._context):
            raise ContextError(f"eglMakeCurrent failed (0x{self._egl.eglGetError():x})")

    def close(self):
        if self._context is not None:
            self._egl.eglMakeCurrent(self._display_handle, None, None, None)
            self._egl.eglDestroyContext(self._display_handle, self._context)
            self._context = None


class _OSMesaContext:
    """OSMesa context (GL 3.3 core) bound to a 1x1 RGBA buffer (we render into FBOs)."""

    def __init__(self):
        self._lib = lib = A.load_osmesa(_load_first(A.OSMESA_LIBS))
        attrs = A.int_array([
            A.OSMESA_FORMAT, A.GL_RGBA, A.OSMESA_DEPTH_BITS, 24,
            A.OSMESA_PROFILE, A.OSMESA_CORE_PROFILE,
            A.OSMESA_CONTEXT_MAJOR_VERSION, 3, A.OSMESA_CONTEXT_MINOR_VERSION, 3, 0,
        ])
        self._context = lib.OSMesaCreateContextAttribs(attrs, None)
        if not self._context:
            raise ContextError("OSMesaCreateContextAttribs returned NULL")
        self._buffer = (ctypes.c_ubyte * 4)()

    def get_proc(self, name: bytes):
        return self._lib.OSMesaGetProcAddress(name)

    def make_current(self):
        if not self._lib.OSMesaMakeCurrent(self._context, self._buffer, A.GL_UNSIGNED_BYTE,
                                           1, 1):
            raise ContextError("OSMesaMakeCurrent failed")

    def close(self):
        if self._context is not None:
            self._lib.OSMesaDestroyContext(self._context)
            self._context = None
            self._buffer = None


class _PyrenderContext:
    """pyrender's EGL/OSMesa platform (the fallback; imports pyrender, trimesh, scipy)."""

    def __init__(self, backend: str, device_index: int | None):
        import numpy as np

        if not hasattr(np, "infty"):  # numpy >= 2: pyrender.mesh uses np.infty
            np.infty = np.inf
        self.backend = backend
        if backend == "egl":
            from pyrender.platforms import egl as pegl

            device = pegl.get_device_by_index(0 if device_index is None else int(device_index))
            self._platform = pegl.EGLPlatform(1, 1, device=device)
        else:
            from pyrender.platforms.osmesa import OSMesaPlatform

            self._platform = OSMesaPlatform(1, 1)
        self._platform.init_context()
        if backend == "osmesa" and not self._platform._context:
            raise ContextError("OSMesaCreateContextAttribs returned NULL")
        lib = _load_first(A.EGL_LIBS if backend == "egl" else A.OSMESA_LIBS)
        self.get_proc = (A.load_egl(lib).eglGetProcAddress if backend == "egl"
                         else A.load_osmesa(lib).OSMesaGetProcAddress)

    def make_current(self):
        self._platform.make_current()

    def close(self):
        """For EGL, destroy the context but do not eglTerminate the display (pyrender's
        delete_context would kill the other live contexts of the process)."""
        p = self._platform
        if self.backend == "egl":
            from OpenGL import EGL

            if p._egl_context is not None:
                none = EGL.EGL_NO_SURFACE
                EGL.eglMakeCurrent(p._egl_display, none, none, EGL.EGL_NO_CONTEXT)
                EGL.eglDestroyContext(p._egl_display, p._egl_context)
                p._egl_context = None
            p._egl_display = None  # else pyrender's Platform.__del__ would eglTerminate it
        else:
            p.delete_context()
