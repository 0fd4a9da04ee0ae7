"""Faults and hostile input to ``stillbox-gen`` that used to pass, hang or leave debris:
absurd ranges and worker counts, a scene count whose plan used not to fit in memory, a
truncated photo in ``--textures``, a Ray cluster that cannot be joined (its ``.stillbox/``
was left behind), ``preview`` writing into a resolution root.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fixtures import make_bed, one_line, run
from PIL import Image
from test_attack_generate import NO_RAY, REPO, generate  # the attack suite's small run

from stillbox_gen.cli import main as gen


@pytest.mark.parametrize("args,needle", [
    (["--set", "scene.wall_texture_repeats_range=[1e300,1e300]"],
     "scene.wall_texture_repeats_range"),
    (["--workers", "100000"], "--workers 100000"),
])
def test_ranges_and_worker_counts_beyond_reason(tmp_path, capsys, args, needle):
    out = tmp_path / "out"
    rc, _, err = run(gen, generate(out, *args), capsys)
    one_line(err, rc, 2, needle)
    assert not out.exists()


def _first_shard_peak_rss_kb(out: Path, scenes: int) -> int:
    """Start ``generate --no-space-check --scenes SCENES``, wait for its first published
    shard, and return the driver's peak resident memory then (kB); the run is killed."""
    proc = subprocess.Popen([sys.executable, "-m", "stillbox_gen", "generate", "--out",
                             str(out), "--renderer", "fake", "--quiet", "--no-space-check",
                             "--workers", "1", "--frames", "2", "--resolutions", "32",
                             "--set", "output.scenes_per_shard=2", "--scenes", str(scenes)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        deadline = time.monotonic() + 60
        while not (out / "32" / "0000" / "metadata.json").is_file():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no shard published within 60 s"
            time.sleep(0.05)
        status = Path(f"/proc/{proc.pid}/status").read_text()
        return int(next(ln.split()[1] for ln in status.splitlines() if ln.startswith("VmHWM")))
    finally:
        proc.kill()
        proc.wait()


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="reads /proc (Linux)")
def test_a_run_of_10_12_scenes_starts_at_once_in_the_memory_of_a_small_one(tmp_path):
    # 10**12 scenes of 2 per shard: 5 * 10**11 shards, never listed. It used to be refused
    # (a cap of 10**6 shards), and before that built every shard's tuple before the first.
    small = _first_shard_peak_rss_kb(tmp_path / "small", 10)
    huge = _first_shard_peak_rss_kb(tmp_path / "huge", 10**12)
    assert huge < 1.25 * small + 10_000, (small, huge)


def test_a_truncated_photo_in_textures_is_refused_before_anything_is_written(tmp_path,
                                                                              capsys):
    tex = tmp_path / "tex"
    tex.mkdir()
    rng = np.random.default_rng(0)
    for name in ("a.jpg", "b.jpg"):
        Image.fromarray(rng.integers(0, 256, (64, 64, 3), np.uint8)).save(tex / name)
    raw = (tex / "b.jpg").read_bytes()
    (tex / "b.jpg").write_bytes(raw[: len(raw) * 2 // 3])  # header intact, scans cut
    out = tmp_path / "out"
    # the real renderer (the fake one never reads a texture): every scene uses both photos
    rc, _, err = run(gen, generate(out, "--textures", tex, "--renderer", "pyrender",
                                   "--resolutions", "32"), capsys)
    one_line(err, rc, 2, "b.jpg", "does not decode")
    assert not out.exists(), "no .stillbox/ left behind"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(NO_RAY, reason="ray is not installed")
def test_a_failed_ray_address_leaves_nothing_in_out(tmp_path):
    out = tmp_path / "o"
    res = subprocess.run([sys.executable, "-m", "stillbox_gen", *map(str, generate(
        out, "--ray-address", f"127.0.0.1:{_free_port()}", "--ray-timeout", "3"))],
        capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=60)
    one_line(res.stderr, res.returncode, 2, "cannot join the Ray cluster")
    assert not out.exists(), sorted(p.name for p in out.rglob("*"))
    out.mkdir()
    (out / "keep.txt").write_text("mine")  # a folder the user made: kept, and its files
    subprocess.run([sys.executable, "-m", "stillbox_gen", *map(str, generate(
        out, "--ray-address", f"127.0.0.1:{_free_port()}", "--ray-timeout", "3",
        "--overwrite"))], capture_output=True, env={**os.environ, "PYTHONPATH": str(REPO)},
        timeout=60)
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_preview_never_writes_inside_a_resolution_root(tmp_path, capsys):
    bed = make_bed(tmp_path)
    rc, out, err = run(gen, ["preview", bed.root, "--scenes", "1", "--no-gif"], capsys)
    assert rc == 0, err
    assert not (bed.root / "preview").exists(), "a non-shard folder in the root"
    assert (bed.root.parent / "preview" / "contact_sheet.png").is_file()
    rc, _, err = run(gen, ["preview", bed.root, "--out", bed.root / "mine"], capsys)
    one_line(err, rc, 2, "inside the resolution root")
    assert not (bed.root / "mine").exists()
    rc, _, err = run(gen, ["verify", bed.root], capsys)
    assert rc == 0, err
