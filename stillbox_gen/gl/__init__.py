"""The OpenGL edge, the only room that touches GL: :mod:`.renderer` (:class:`GLRenderer`,
backend choice, the OpenCV -> OpenGL axis flip), :mod:`.context` (the GL side: program, draw,
readback; imported only once ``PYOPENGL_PLATFORM`` is set), :mod:`.platform` (headless EGL /
OSMesa contexts), :mod:`.objects` (shaders, textures, buffers), :mod:`.api` (the ctypes entry
points) and :mod:`.fake` (a GL-free renderer for tests and ``--renderer fake``).

Importing this package loads no GL library: the pipeline imports it cheaply.
"""

from __future__ import annotations

import sys

#: Modules whose presence in ``sys.modules`` means this process has a GL platform loaded:
#: PyOpenGL (pyrender's fallback path) or our own ctypes GL side.
_GL_MODULES = ("OpenGL", f"{__name__}.context", f"{__name__}.platform")


def loaded() -> bool:
    """True once this process has loaded an OpenGL platform (our ctypes GL side or PyOpenGL).

    The one answer to "is GL loaded here", used by backend selection (one GL platform per
    process: a loaded one is the only one possible) and by the choice of a worker start method
    (a forked child of a process that loaded GL hangs in the driver, so its workers are
    spawned)."""
    return any(name in sys.modules for name in _GL_MODULES)
