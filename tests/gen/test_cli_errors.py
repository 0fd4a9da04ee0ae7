"""Bad input to ``stillbox-gen``: exit code 2, one line naming the problem, nothing written."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

CASES = [
    (["--preset", "nope"], "unknown preset 'nope'"),
    (["--scenes", "-3"], "num_scenes=-3"),
    (["--frames", "1"], "trajectory.num_frames=1"),
    (["--resolutions", "0"], "render.resolutions"),
    (["--fov", "200"], "render.hfov_deg=200"),
    (["--max-heading", "190"], "trajectory.max_heading_deg=190"),
    (["--set", "scene.box_extent_range=[1,1]"], "box"),  # camera path cannot fit
    (["--set", "scene.primitive_distance_range=[500,600]", "--set", "scene.frontal_fraction=0"],
     "cannot place primitive"),  # objects cannot fit
    (["--set", "no.such=1"], "unknown config key 'no.such'"),
    (["--set", "output.jpeg_quality=abc"], "output.jpeg_quality"),
    (["--workers", "0"], "--workers 0"),
    (["--angular-speed", "1", "2", "3"], "--angular-speed"),
    (["--textures", "/nonexistent/photos"], "/nonexistent/photos"),
]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    return subprocess.run(
        [sys.executable, "-m", "stillbox_gen", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )


@pytest.mark.parametrize("args,expected", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_input_exits_2_with_one_line(tmp_path, args, expected):
    out = tmp_path / "out"
    res = run_cli("generate", "--out", str(out), "--renderer", "fake", "--quiet", *args)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert "Traceback" not in res.stderr
    assert expected in lines[0]
    assert not out.exists(), "nothing may be written on bad input"


def test_unwritable_output(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):  # root ignores permission bits: use a path under a file instead
            blocker = tmp_path / "file"
            blocker.write_text("x")
            target = blocker / "out"
        else:
            target = ro / "out"
        res = run_cli("generate", "--out", str(target), "--renderer", "fake", "--quiet")
        assert res.returncode == 2
        assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
        assert str(target.parent) in res.stderr or str(target) in res.stderr
    finally:
        ro.chmod(0o700)


def test_missing_subcommand_and_unknown_flag():
    for args in ([], ["generate", "--out", "x", "--bogus"]):
        res = run_cli(*args)
        assert res.returncode == 2
        assert len(res.stderr.strip().splitlines()) == 1


def test_refuses_other_config_then_overwrite(tmp_path):
    out = tmp_path / "ds"
    base = ["generate", "--out", str(out), "--renderer", "fake", "--quiet", "--scenes", "10"]
    assert run_cli(*base).returncode == 0
    res = run_cli(*base, "--seed", "5")
    assert res.returncode == 2 and "different config" in res.stderr and "seed" in res.stderr
    assert run_cli(*base, "--seed", "5", "--overwrite").returncode == 0
    # a non-empty foreign directory is refused as well
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    res = run_cli("generate", "--out", str(foreign), "--renderer", "fake", "--quiet")
    assert res.returncode == 2 and "not empty" in res.stderr
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
