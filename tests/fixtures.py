"""The tests' fixture module: the datasets tests run on, and (re-exported, so that
``from fixtures import ...`` is the one import a test needs) the helpers that build them.

Pytest fixtures (session-scoped, registered by conftest.py): ``tiny_dataset`` / ``tiny_root``
(a real ``stillbox-gen generate --preset tiny`` run, pyrender on Mesa's software EGL, so tests
that read it exercise the users' code path), ``fake_root`` / ``fake_rot_root`` (GL-free plane
roots, :func:`write_plane_root`), ``ckpt`` (an untrained DepthNet's bare state dict, the
smallest checkpoint the trainer loads) and ``frames`` (a folder of five 64 px random PNG
frames, what ``infer --images`` reads). Per test: ``fast_path`` (parametrised: the fast path
forced on, then off, through ``STILLBOX_FAST_PATH``; conftest.py sets it off for the rest),
``one_torch_thread``.

The helpers live by responsibility:

- :mod:`synthetic_roots`: GL-free roots with exact depth and poses (:func:`write_plane_root`,
  :func:`write_box_root`, :func:`write_footage_folder`, :func:`render_box_view`, ...);
- :mod:`attack_beds`: the attack suites' hostile beds and crafts (:func:`make_bed`,
  :data:`ESCAPES`) and the checks every bad input must pass (:func:`one_line`, :func:`run`,
  :func:`snapshot`, :func:`dead_pid`, :func:`nan_depths`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from attack_beds import (
    ESCAPES,
    Bed,
    dead_pid,
    make_bed,
    nan_depths,
    one_line,
    run,
    snapshot,
)
from PIL import Image
from synthetic_roots import (
    HALF,
    plane_depth,
    render_box_view,
    scene_poses,
    write_box_root,
    write_footage_folder,
    write_plane_root,
)

__all__ = [  # the helpers re-exported from their modules, for `from fixtures import ...`
    "ESCAPES", "HALF", "Bed", "dead_pid", "make_bed", "nan_depths", "one_line",
    "plane_depth", "render_box_view", "run", "scene_poses", "snapshot", "write_box_root",
    "write_footage_folder", "write_plane_root",
]


# ----------------------------------------------------------------------------- generated


@pytest.fixture(params=["on", "off"])
def fast_path(request, monkeypatch) -> bool:
    """The fast path (bf16 autocast + channels_last) forced on, then off, whatever the CPU:
    ``STILLBOX_FAST_PATH`` for this test (in-process commands and the subprocesses they
    start). The value is True for on."""
    monkeypatch.setenv("STILLBOX_FAST_PATH", request.param)
    return request.param == "on"


@pytest.fixture(scope="session")
def ckpt(tmp_path_factory) -> Path:
    import torch  # here, not at the top: the generator's tests never pay torch's import

    from trainer.models import DepthNet

    p = tmp_path_factory.mktemp("ck") / "bare.pt"
    torch.save(DepthNet().state_dict(), p)
    return p


@pytest.fixture(scope="session")
def frames(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("frames")
    rng = np.random.default_rng(0)
    for k in range(5):
        Image.fromarray(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)).save(d / f"{k}.png")
    return d



def generate(out: Path, *args: str, renderer: str = "pyrender") -> Path:
    """Run ``stillbox-gen generate`` in-process with ``args``; assert success; return ``out``."""
    from stillbox_gen.cli import main

    rc = main(["generate", "--out", str(out), "--quiet", "--renderer", renderer, *args])
    assert rc == 0, f"generate failed with exit code {rc}"
    return out


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """The ``tiny`` preset, seed 0: 16 scenes, 6 frames, 64 px, rotation on, npy depth."""
    return generate(tmp_path_factory.mktemp("tiny") / "ds", "--preset", "tiny", "--seed", "0")


@pytest.fixture(scope="session")
def tiny_root(tiny_dataset) -> Path:
    """The 64 px resolution root of :func:`tiny_dataset`."""
    return tiny_dataset / "64"


@pytest.fixture(scope="session")
def fake_root(tmp_path_factory) -> Path:
    """Rotation-free fake root, two speeds (0.1 and 0.05 m/frame), 6 frames, 64 px."""
    return write_plane_root(tmp_path_factory.mktemp("fake") / "64", displacements=(0.1, 0.05))


@pytest.fixture(scope="session")
def fake_rot_root(tmp_path_factory) -> Path:
    """Fake root whose scenes rotate at 0.3 rad/s."""
    return write_plane_root(tmp_path_factory.mktemp("fakerot") / "64", angular_speed=0.3)


@pytest.fixture
def one_torch_thread():
    """One torch thread for the test: with other busy processes on 2 cores, 2 threads ran
    3-11x slower. Modules use it with ``pytestmark = pytest.mark.usefixtures(...)``."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
