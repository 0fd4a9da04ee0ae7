"""The few OpenGL / EGL / OSMesa entry points the renderer uses, bound with ctypes.

Why not PyOpenGL on the hot path: ``import OpenGL.GL`` builds wrappers for every GL entry point
and costs ~0.5 s of CPU per process on a busy core (``python -X importtime``; docs/rendering.md),
more than rendering a 64-px scene; and each wrapped call converts its arguments in Python. Here each
function is one ``ctypes.CFUNCTYPE`` from the platform's ``*GetProcAddress`` with fixed argument
types: pointers are passed as ``int`` addresses (``ndarray.ctypes.data``) or ctypes arrays.
The constants are the Khronos values (tests/gen/test_render.py checks them against PyOpenGL's).

Use: ``gl = load_gl(get_proc)`` after a context exists; ``gl.glViewport(0, 0, w, h)``.
"""

from __future__ import annotations

import ctypes
from ctypes import c_char_p, c_float, c_int, c_ssize_t, c_ubyte, c_uint, c_void_p

#: shared-library names tried in order (renderer.py probes them; platform.py loads them)
EGL_LIBS = ("libEGL.so.1", "libEGL.so")
GL_LIBS = ("libOpenGL.so.0", "libGL.so.1", "libOpenGL.so", "libGL.so")
OSMESA_LIBS = ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so")

GLenum = GLuint = GLbitfield = c_uint
GLint = GLsizei = c_int
GLboolean = c_ubyte
P = c_void_p  # every pointer argument: an int address, None or a ctypes array

# ------------------------------------------------------------------------------- GL constants
GL_NO_ERROR, GL_FALSE, GL_TRUE = 0, 0, 1
GL_TRIANGLES = 0x0004
GL_LESS = 0x0201
GL_CW = 0x0900
GL_CCW = 0x0901
GL_CULL_FACE = 0x0B44
GL_DEPTH_TEST = 0x0B71
GL_BLEND = 0x0BE2
GL_UNPACK_ALIGNMENT = 0x0CF5
GL_PACK_ALIGNMENT = 0x0D05
GL_TEXTURE_2D = 0x0DE1
GL_TEXTURE_BORDER_COLOR = 0x1004
GL_VENDOR = 0x1F00
GL_RENDERER = 0x1F01
GL_VERSION = 0x1F02
GL_UNSIGNED_BYTE = 0x1401
GL_UNSIGNED_SHORT = 0x1403
GL_UNSIGNED_INT = 0x1405
GL_FLOAT = 0x1406
GL_COLOR = 0x1800
GL_DEPTH = 0x1801
GL_RED = 0x1903
GL_RGB = 0x1907
GL_RGBA = 0x1908
GL_LINEAR = 0x2601
GL_LINEAR_MIPMAP_LINEAR = 0x2703
GL_TEXTURE_MAG_FILTER = 0x2800
GL_TEXTURE_MIN_FILTER = 0x2801
GL_TEXTURE_WRAP_S = 0x2802
GL_TEXTURE_WRAP_T = 0x2803
GL_REPEAT = 0x2901
GL_RGBA8 = 0x8058
GL_TEXTURE_BASE_LEVEL = 0x813C
GL_TEXTURE_MAX_LEVEL = 0x813D
GL_MULTISAMPLE = 0x809D
GL_DEPTH_COMPONENT24 = 0x81A6
GL_R32F = 0x822E
GL_R16UI = 0x8234
GL_RGBA32F = 0x8814
GL_RED_INTEGER = 0x8D94
GL_TEXTURE0 = 0x84C0
GL_TEXTURE1 = 0x84C1
GL_TEXTURE_CUBE_MAP = 0x8513
GL_TEXTURE_CUBE_MAP_POSITIVE_X = 0x8515  # + i: -X, +Y, -Y, +Z, -Z
GL_TEXTURE_CUBE_MAP_SEAMLESS = 0x884F
GL_CLAMP_TO_EDGE = 0x812F
GL_ARRAY_BUFFER = 0x8892
GL_ELEMENT_ARRAY_BUFFER = 0x8893
GL_STATIC_DRAW = 0x88E4
GL_FRAGMENT_SHADER = 0x8B30
GL_VERTEX_SHADER = 0x8B31
GL_COMPILE_STATUS = 0x8B81
GL_LINK_STATUS = 0x8B82
GL_VALIDATE_STATUS = 0x8B83
GL_INFO_LOG_LENGTH = 0x8B84
GL_FRAMEBUFFER_COMPLETE = 0x8CD5
GL_COLOR_ATTACHMENT0 = 0x8CE0
GL_COLOR_ATTACHMENT1 = 0x8CE1
GL_DEPTH_ATTACHMENT = 0x8D00
GL_FRAMEBUFFER = 0x8D40
GL_RENDERBUFFER = 0x8D41

# name -> (restype, argtypes)
_GL_FUNCS: dict[str, tuple] = {
    "glGetError": (GLenum, ()),
    "glGetString": (c_char_p, (GLenum,)),
    "glFinish": (None, ()),
    "glPixelStorei": (None, (GLenum, GLint)),
    "glEnable": (None, (GLenum,)),
    "glDisable": (None, (GLenum,)),
    "glDepthFunc": (None, (GLenum,)),
    "glFrontFace": (None, (GLenum,)),
    "glActiveTexture": (None, (GLenum,)),
    "glViewport": (None, (GLint, GLint, GLsizei, GLsizei)),
    # shaders and uniforms
    "glCreateShader": (GLuint, (GLenum,)),
    "glShaderSource": (None, (GLuint, GLsizei, P, P)),
    "glCompileShader": (None, (GLuint,)),
    "glGetShaderiv": (None, (GLuint, GLenum, P)),
    "glGetShaderInfoLog": (None, (GLuint, GLsizei, P, P)),
    "glDeleteShader": (None, (GLuint,)),
    "glCreateProgram": (GLuint, ()),
    "glAttachShader": (None, (GLuint, GLuint)),
    "glLinkProgram": (None, (GLuint,)),
    "glValidateProgram": (None, (GLuint,)),
    "glGetProgramiv": (None, (GLuint, GLenum, P)),
    "glGetProgramInfoLog": (None, (GLuint, GLsizei, P, P)),
    "glDeleteProgram": (None, (GLuint,)),
    "glUseProgram": (None, (GLuint,)),
    "glGetUniformLocation": (GLint, (GLuint, c_char_p)),
    "glUniform1i": (None, (GLint, GLint)),
    "glUniform1f": (None, (GLint, c_float)),
    "glUniform4fv": (None, (GLint, GLsizei, P)),
    "glUniformMatrix4fv": (None, (GLint, GLsizei, GLboolean, P)),
    # buffers, vertex arrays, drawing
    "glGenBuffers": (None, (GLsizei, P)),
    "glDeleteBuffers": (None, (GLsizei, P)),
    "glBindBuffer": (None, (GLenum, GLuint)),
    "glBufferData": (None, (GLenum, c_ssize_t, P, GLenum)),
    "glGenVertexArrays": (None, (GLsizei, P)),
    "glDeleteVertexArrays": (None, (GLsizei, P)),
    "glBindVertexArray": (None, (GLuint,)),
    "glEnableVertexAttribArray": (None, (GLuint,)),
    "glVertexAttribPointer": (None, (GLuint, GLint, GLenum, GLboolean, GLsizei, P)),
    "glDrawElements": (None, (GLenum, GLsizei, GLenum, P)),
    "glClearBufferfv": (None, (GLenum, GLint, P)),
    "glClearBufferuiv": (None, (GLenum, GLint, P)),
    # textures
    "glGenTextures": (None, (GLsizei, P)),
    "glDeleteTextures": (None, (GLsizei, P)),
    "glBindTexture": (None, (GLenum, GLuint)),
    "glTexImage2D": (None, (GLenum, GLint, GLint, GLsizei, GLsizei, GLint, GLenum, GLenum, P)),
    "glGenerateMipmap": (None, (GLenum,)),
    "glGetTexImage": (None, (GLenum, GLint, GLenum, GLenum, P)),
    "glTexParameteri": (None, (GLenum, GLenum, GLint)),
    "glTexParameterfv": (None, (GLenum, GLenum, P)),
    # framebuffers and readback
    "glGenFramebuffers": (None, (GLsizei, P)),
    "glDeleteFramebuffers": (None, (GLsizei, P)),
    "glBindFramebuffer": (None, (GLenum, GLuint)),
    "glCheckFramebufferStatus": (GLenum, (GLenum,)),
    "glFramebufferRenderbuffer": (None, (GLenum, GLenum, GLenum, GLuint)),
    "glGenRenderbuffers": (None, (GLsizei, P)),
    "glDeleteRenderbuffers": (None, (GLsizei, P)),
    "glBindRenderbuffer": (None, (GLenum, GLuint)),
    "glRenderbufferStorage": (None, (GLenum, GLenum, GLsizei, GLsizei)),
    "glDrawBuffers": (None, (GLsizei, P)),
    "glReadBuffer": (None, (GLenum,)),
    "glReadPixels": (None, (GLint, GLint, GLsizei, GLsizei, GLenum, GLenum, P)),
    # leak bookkeeping
    "glIsBuffer": (GLboolean, (GLuint,)),
    "glIsVertexArray": (GLboolean, (GLuint,)),
    "glIsTexture": (GLboolean, (GLuint,)),
    "glIsFramebuffer": (GLboolean, (GLuint,)),
    "glIsRenderbuffer": (GLboolean, (GLuint,)),
    "glIsProgram": (GLboolean, (GLuint,)),
}


class GLFunctions:
    """Attribute per entry point of :data:`_GL_FUNCS` (``gl.glDrawElements(...)``)."""

    def __init__(self, get_proc):
        """``get_proc(name: bytes) -> int | None``: the platform's ``*GetProcAddress``."""
        missing = []
        for name, (restype, argtypes) in _GL_FUNCS.items():
            addr = get_proc(name.encode())
            if not addr:
                missing.append(name)
                continue
            setattr(self, name, ctypes.CFUNCTYPE(restype, *argtypes)(addr))
        if missing:
            raise OSError(f"GL entry points not found: {', '.join(missing)}")

    # --- helpers for the "n names in, out" calls (ctypes arrays, not Python lists)
    def gen(self, fn, n: int) -> list[int]:
        """``glGen*(n, out)`` -> the ``n`` new names."""
        out = (GLuint * n)()
        fn(n, out)
        return list(out)

    def delete(self, fn, names) -> None:
        """``glDelete*(n, names)`` (no-op for an empty list)."""
        names = list(names)
        if names:
            fn(len(names), (GLuint * len(names))(*names))


# ------------------------------------------------------------------------------ EGL / OSMesa
EGL_PBUFFER_BIT = 0x0001
EGL_OPENGL_BIT = 0x0008
EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT = 0x0001
EGL_BLUE_SIZE = 0x3022
EGL_GREEN_SIZE = 0x3023
EGL_RED_SIZE = 0x3024
EGL_DEPTH_SIZE = 0x3025
EGL_SURFACE_TYPE = 0x3033
EGL_NONE = 0x3038
EGL_COLOR_BUFFER_TYPE = 0x303F
EGL_RENDERABLE_TYPE = 0x3040
EGL_CONFORMANT = 0x3042
EGL_RGB_BUFFER = 0x308E
EGL_CONTEXT_MAJOR_VERSION = 0x3098
EGL_OPENGL_API = 0x30A2
EGL_CONTEXT_MINOR_VERSION = 0x30FB
EGL_CONTEXT_OPENGL_PROFILE_MASK = 0x30FD
EGL_PLATFORM_DEVICE_EXT = 0x313F

OSMESA_FORMAT = 0x22
OSMESA_DEPTH_BITS = 0x30
OSMESA_PROFILE = 0x33
OSMESA_CORE_PROFILE = 0x34
OSMESA_CONTEXT_MAJOR_VERSION = 0x36
OSMESA_CONTEXT_MINOR_VERSION = 0x37


def load_egl(lib: ctypes.CDLL) -> ctypes.CDLL:
    """Declare the EGL 1.4 entry points used by :mod:`.platform` on ``lib`` (libEGL)."""
    for name, restype, argtypes in (
        ("eglGetProcAddress", c_void_p, (c_char_p,)),
        ("eglGetDisplay", c_void_p, (c_void_p,)),
        ("eglInitialize", c_uint, (c_void_p, c_void_p, c_void_p)),
        ("eglChooseConfig", c_uint, (c_void_p, c_void_p, c_void_p, c_int, c_void_p)),
        ("eglBindAPI", c_uint, (c_uint,)),
        ("eglCreateContext", c_void_p, (c_void_p, c_void_p, c_void_p, c_void_p)),
        ("eglMakeCurrent", c_uint, (c_void_p, c_void_p, c_void_p, c_void_p)),
        ("eglDestroyContext", c_uint, (c_void_p, c_void_p)),
        ("eglGetError", c_int, ()),
    ):
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = restype, argtypes
    return lib


def load_osmesa(lib: ctypes.CDLL) -> ctypes.CDLL:
    """Declare the OSMesa entry points used by :mod:`.platform` on ``lib`` (libOSMesa)."""
    for name, restype, argtypes in (
        ("OSMesaCreateContextAttribs", c_void_p, (c_void_p, c_void_p)),
        ("OSMesaMakeCurrent", c_ubyte, (c_void_p, c_void_p, c_uint, c_int, c_int)),
        ("OSMesaDestroyContext", None, (c_void_p,)),
        ("OSMesaGetProcAddress", c_void_p, (c_char_p,)),
    ):
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = restype, argtypes
    return lib


def int_array(values) -> ctypes.Array:
    """A ``c_int`` array (attribute lists)."""
    values = list(values)
    return (c_int * len(values))(*values)
