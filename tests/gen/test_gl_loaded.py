"""One answer to "is GL loaded in this process" (:func:`stillbox_gen.gl.loaded`), used both by
backend selection and by the choice of a worker start method.

Each case runs in a fresh interpreter (with a timeout): whether GL is loaded is process state,
and a forked child of a process that loaded GL can hang in the driver, which is exactly what
the shared answer must prevent.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

AFTER_CTYPES_RENDER = """
import json, multiprocessing, sys
import numpy as np
from stillbox_gen import gl
from stillbox_gen.stream import worker_context

before = {"loaded": gl.loaded(), "gl": worker_context("gl"), "fake": worker_context("fake")}

from stillbox_gen.gl.fake import pattern_textures, synthetic_meshes
from stillbox_gen.gl.renderer import GLRenderer, select_backend

meshes = synthetic_meshes(np.random.default_rng(0), num_primitives=4)
K = np.array([[16.0, 0, 16], [0, 16.0, 16], [0, 0, 1]])
r = GLRenderer(pattern_textures(16))
here = r.render(meshes, np.eye(4), K, 32, 32)[1]
backend = r.backend
after = {"loaded": gl.loaded(), "gl": worker_context("gl"), "fake": worker_context("fake"),
         "opengl_imported": "OpenGL" in sys.modules, "backend_again": select_backend("auto")}

def render_in_worker(_):
    import numpy as np
    from stillbox_gen.gl.fake import pattern_textures, synthetic_meshes
    from stillbox_gen.gl.renderer import GLRenderer
    meshes = synthetic_meshes(np.random.default_rng(0), num_primitives=4)
    K = np.array([[16.0, 0, 16], [0, 16.0, 16], [0, 0, 1]])
    with GLRenderer(pattern_textures(16)) as w:
        return w.render(meshes, np.eye(4), K, 32, 32)[1].tolist()

if __name__ == "__main__":
    ctx = multiprocessing.get_context(after["gl"])  # what a DataLoader would be given
    with ctx.Pool(1) as pool:
        there = np.asarray(pool.map(render_in_worker, [0])[0], dtype=np.float32)
    after["worker_depth_equal"] = bool(np.array_equal(here, there))
    print(json.dumps({"before": before, "after": after, "backend": backend}))
"""


def _run(code: str, tmp_path: Path, timeout: float = 180) -> dict:
    script = tmp_path / "case.py"
    script.write_text(textwrap.dedent(code))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("PYOPENGL_PLATFORM", None)
    proc = subprocess.run([sys.executable, str(script)], env=env, capture_output=True,
                          text=True, timeout=timeout, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_a_pool_started_after_a_ctypes_render_spawns_and_renders(tmp_path):
    """After a render on the default ctypes path (PyOpenGL never imported), GL counts as
    loaded for both questions: workers are spawned, not forked (a fork would hang), the
    spawned worker renders the same depth, and backend selection keeps the loaded platform."""
    out = _run(AFTER_CTYPES_RENDER, tmp_path)
    assert out["before"] == {"loaded": False, "gl": None, "fake": None}
    after = out["after"]
    assert after["opengl_imported"] is False  # the case the old check missed
    assert after["loaded"] is True
    assert after["gl"] == "spawn" and after["fake"] is None
    assert after["backend_again"] == out["backend"]
    assert after["worker_depth_equal"] is True


def test_loaded_sees_pyopengl_and_our_gl_side(monkeypatch):
    """The modules that count: PyOpenGL (pyrender's fallback) and our ctypes GL side."""
    from stillbox_gen import gl

    for name in ("OpenGL", "stillbox_gen.gl.context", "stillbox_gen.gl.platform"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    assert gl.loaded() is False
    for name in ("OpenGL", "stillbox_gen.gl.context", "stillbox_gen.gl.platform"):
        monkeypatch.setitem(sys.modules, name, object())
        assert gl.loaded() is True
        monkeypatch.delitem(sys.modules, name)
