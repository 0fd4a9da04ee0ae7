"""The wheel is the product: build it, install it into a fresh venv the way the README says
(torch==2.13.0 first, then the wheel with its `train` extra; no pyrender: it is the optional
`pyrender` extra), check that `pip check` is clean, and use it from a folder outside the
source tree: doctor, generate --preset tiny, verify, fit a few steps, eval, preview. Nothing of
the checkout is importable there.

Measured on the shared 2-core machine (load ~2.5): build + installs 65 s, all 156 s (pip's
cache and the torch wheel on disk; --no-compile skips writing .pyc files, which Python makes
on import anyway: the torch install alone took 84 s with them, 24 s without). Marked
``wheel`` and ``slow``; the default ``addopts`` leave it out of ``make test``: ``make
test-wheel`` (``pytest -m wheel``) runs it, and .ci/run does after the suite.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TORCH = "torch==2.13.0"

pytestmark = [pytest.mark.slow, pytest.mark.wheel]


def sh(*cmd, cwd: Path, env: dict, timeout: float = 400) -> str:
    res = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=timeout)
    assert res.returncode == 0, f"{cmd} exited {res.returncode}:\n{res.stdout[-2000:]}\n" \
                                f"{res.stderr[-3000:]}"
    return res.stdout


def clean_env() -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME", "PYTHONSTARTUP")}
    env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PIP_DISABLE_PIP_VERSION_CHECK="1")
    return env


def build_wheel(dist: Path, env: dict) -> Path:
    """Build from a copy of the tree (as a fresh clone would: no venv, no build leftovers)."""
    src = dist.parent / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "*.egg-info", "__pycache__", ".pytest_cache", ".ruff_cache",
        "demo", "runs", "out"))
    try:  # offline build with this venv's setuptools when it is recent enough
        import setuptools

        isolation = [] if int(setuptools.__version__.split(".")[0]) >= 77 else None
    except ImportError:
        isolation = None
    flags = ["--no-build-isolation"] if isolation is not None else []
    sh(sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", *flags, "-w", dist, src,
       cwd=dist.parent, env=env)
    (wheel,) = dist.glob("stillbox-*.whl")
    return wheel


def test_wheel_installs_and_works_outside_the_checkout(tmp_path):
    t0 = time.perf_counter()
    env = clean_env()
    wheel = build_wheel(tmp_path / "dist", env)
    # the wheel carries the texture bank and its licences
    import zipfile

    names = zipfile.ZipFile(wheel).namelist()
    assert "stillbox_gen/photos/licences.json" in names
    assert len([n for n in names if n.startswith("stillbox_gen/photos/") and
                n.endswith(".jpg")]) >= 10
    venv = tmp_path / "venv"
    sh(sys.executable, "-m", "venv", venv, cwd=tmp_path, env=env)
    pip = [venv / "bin" / "python", "-m", "pip", "install", "-q", "--no-compile"]
    sh(*pip, TORCH, cwd=tmp_path, env=env)  # first and pinned (README, Makefile)
    sh(*pip, f"{wheel}[train]", cwd=tmp_path, env=env)
    installed = time.perf_counter() - t0
    # an honest install: every requirement of every installed package is met
    check = subprocess.run([venv / "bin" / "python", "-m", "pip", "check"], cwd=tmp_path,
                           env=env, capture_output=True, text=True)
    assert check.returncode == 0, f"pip check:\n{check.stdout}{check.stderr}"
    assert "No broken requirements found" in check.stdout
    res = subprocess.run([venv / "bin" / "python", "-c", "import pyrender"], cwd=tmp_path,
                         env=env, capture_output=True)
    assert res.returncode != 0, "pyrender got installed: it is an optional extra"

    work = tmp_path / "work"  # outside the source tree, nothing of it on the path
    work.mkdir()
    bin_ = venv / "bin"
    where = sh(bin_ / "python", "-c", "import stillbox_gen, trainer; "
               "print(stillbox_gen.__file__); print(trainer.__file__)", cwd=work, env=env)
    assert all(str(venv) in line for line in where.split()), where
    # base dependencies only what the code imports: scipy is not needed
    res = subprocess.run([bin_ / "python", "-c", "import scipy"], cwd=work, env=env,
                         capture_output=True)
    assert res.returncode != 0, "scipy got installed: a dependency pulls it in"

    assert sh(bin_ / "stillbox-gen", "--version", cwd=work, env=env).strip() == \
        sh(bin_ / "stillbox-train", "--version", cwd=work, env=env).strip().replace(
            "stillbox-train", "stillbox-gen")
    doctor = sh(bin_ / "stillbox-gen", "doctor", cwd=work, env=env)
    assert "[  ok] bundled textures:" in doctor and doctor.strip().splitlines()[-1].startswith("OK")
    sh(bin_ / "stillbox-gen", "generate", "--preset", "tiny", "--out", "data", cwd=work, env=env)
    assert (work / "data" / "README.md").is_file()
    sh(bin_ / "stillbox-gen", "verify", "data", cwd=work, env=env)
    sh(bin_ / "stillbox-train", "fit", "--data", "data/64", "--out", "run", "--max-steps", "3",
       "--batch-size", "4", "--val-every", "3", "--val-max-pairs", "4", "--threads", "1",
       "--workers", "0", cwd=work, env=env)
    assert (work / "run" / "curves.png").is_file()
    table = sh(bin_ / "stillbox-train", "eval", "--checkpoint", "run/best.pt", "--data",
               "data/64", "--split", "val", "--max-pairs", "8", "--json", "eval.json",
               cwd=work, env=env)
    assert "pose_scale" in table and (work / "eval.json").is_file()
    sh(bin_ / "stillbox-gen", "preview", "data", "--no-gif", cwd=work, env=env)
    assert (work / "data" / "preview" / "contact_sheet.png").is_file()
    total = time.perf_counter() - t0
    print(f"wheel test: build + install {installed:.0f} s, total {total:.0f} s")
