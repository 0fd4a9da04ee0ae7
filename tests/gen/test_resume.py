"""Crash safety: `kill -9` of `stillbox-gen generate` at several moments, then the same command
again, gives exactly the bytes of an uninterrupted run; leftovers of a killed run are cleaned;
a second run on the same directory is locked out; a config change is refused."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from processes import child_pids

REPO = Path(__file__).resolve().parents[2]
# 4 shards of 2 scenes, 3 frames, 64 px; the fake renderer keeps each run ~1 s (rendering is
# not what is tested here; tests/gen/test_executors.py runs the real one through the pool).
# 8 scenes split by scene 4 / 2 / 2, 2 per shard: 4 shards (train 0000-0001, val 0002, test 0003)
ARGS = ["--preset", "tiny", "--scenes", "8", "--frames", "3", "--scenes-per-shard", "2", "--quiet",
        "--set", "output.split_fractions=0.5,0.25,0.25"]
RUN_FACTS = ("created", "last_run")


def cli(out: Path, *extra: str, env: dict | None = None, renderer: str = "fake", wait: bool = True):
    cmd = [
        sys.executable,
        "-m",
        "stillbox_gen",
        "generate",
        "--out",
        str(out),
        "--renderer",
        renderer,
        *ARGS,
        *extra,
    ]
    full_env = dict(os.environ, PYTHONPATH=str(REPO), **(env or {}))
    if not wait:
        return subprocess.Popen(
            cmd, env=full_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
    return subprocess.run(cmd, env=full_env, capture_output=True, text=True, timeout=180)


def dataset_digest(out: Path) -> dict[str, str]:
    """sha256 of every file under the resolution roots + dataset.json minus its run facts.
    Any extra file (a leftover temp file, a partial shard) shows up as an extra key."""
    d = {
        str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(out.rglob("*"))
        if p.is_file() and p.relative_to(out).parts[0].isdigit()
    }
    info = json.loads((out / "dataset.json").read_text())
    for k in RUN_FACTS:
        info.pop(k)
    d["dataset.json"] = hashlib.sha256(json.dumps(info, sort_keys=True).encode()).hexdigest()
    d["dirs"] = ",".join(
        sorted(
            str(p.relative_to(out))
            for p in out.rglob("*")
            if p.is_dir() and p.relative_to(out).parts[0].isdigit()
        )
    )
    return d


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[str, str]:
    out = tmp_path_factory.mktemp("ref") / "ds"
    res = cli(out, "--workers", "1")
    assert res.returncode == 0, res.stderr
    return dataset_digest(out)


@pytest.mark.parametrize(
    "point,expect",
    [
        ("scene:3", "mid-shard: 1 shard published, the 2nd half-staged"),
        ("published:1", "right after the first shard is published"),
        ("published:4", "all shards published, index not written"),
        ("finalize:2", "during finalize: 2 of 3 split lists written, no dataset.json"),
    ],
)
def test_kill9_then_rerun_is_byte_identical(tmp_path, reference, point, expect):
    out = tmp_path / "ds"
    res = cli(out, "--workers", "1", env={"STILLBOX_KILL_AT": point})
    assert res.returncode == -signal.SIGKILL, (point, res.returncode, res.stderr)
    assert not (out / "dataset.json").exists(), expect  # the index is always written last
    shards = sorted(p.name for p in (out / "64").iterdir() if p.is_dir())
    want = {"scene:3": ["0000"], "published:1": ["0000"]}.get(
        point, ["0000", "0001", "0002", "0003"]
    )
    assert shards == want, expect
    if point == "scene:3":
        assert (out / ".stillbox" / "partial" / "64" / "0001").is_dir()  # half a shard, staged
    res = cli(out, "--workers", "1")
    assert res.returncode == 0, res.stderr
    assert f"{len(want) if point != 'finalize:2' else 4} already complete" in res.stdout
    assert dataset_digest(out) == reference
    assert not (out / ".stillbox" / "partial").exists()


def test_external_kill9_of_a_pool_run(tmp_path, reference):
    """A real `kill -9` from outside, mid-run, with 2 worker processes: the workers die with
    the driver (no orphan keeps writing), and the rerun completes identically."""
    out = tmp_path / "ds"
    proc = cli(out, "--workers", "2", wait=False)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / "64" / "0000").is_dir():
        time.sleep(0.01)
    children = child_pids(proc.pid)
    proc.send_signal(signal.SIGKILL)
    assert len(children) >= 2, "the driver should have had its worker processes"
    proc.wait(timeout=30)
    for _ in range(200):  # PR_SET_PDEATHSIG: the kernel kills the workers with the driver
        if not any(_alive(c) for c in children):
            break
        time.sleep(0.05)
    assert not any(_alive(c) for c in children), "worker processes outlived the driver"
    res = cli(out, "--workers", "2")
    assert res.returncode == 0, res.stderr
    assert dataset_digest(out) == reference


def test_leftovers_are_cleaned_and_rerun_is_a_no_op(tmp_path, reference):
    out = tmp_path / "ds"
    assert cli(out, "--workers", "1").returncode == 0
    # what a kill between a temp write and its rename, or mid-shard, leaves behind
    (out / "64" / ".train.txt.tmp-12345").write_text("0000\n")
    (out / ".dataset.json.tmp-12345").write_text("{")
    stale = out / ".stillbox" / "partial" / "64" / "0002"
    stale.mkdir(parents=True)
    (stale / "RGB_0000_00.jpg").write_bytes(b"\xff\xd8 half a jpeg")
    res = cli(out, "--workers", "1")
    assert res.returncode == 0 and "0 shards generated, 4 already complete" in res.stdout
    assert not (out / ".dataset.json.tmp-12345").exists()
    assert not stale.exists()
    assert dataset_digest(out) == reference


def test_second_run_on_the_same_directory_is_locked_out(tmp_path):
    import fcntl

    out = tmp_path / "ds"
    (out / ".stillbox").mkdir(parents=True)
    # what a running generate has written: its config, and it holds the lock
    printed = cli(out, "--print-config").stdout
    (out / ".stillbox" / "config.json").write_text(printed.rstrip("\n"))
    with open(out / ".stillbox" / "lock", "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running generate holds it
        f.write("4242")
        f.flush()
        res = cli(out, "--workers", "1")
        assert not (out / "64").exists()
    assert res.returncode == 2, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert "another stillbox-gen run (pid 4242)" in res.stderr
    assert cli(out, "--workers", "1").returncode == 0  # once the lock is released


def test_config_change_refused_and_resume_keeps_going(tmp_path, reference):
    out = tmp_path / "ds"
    res = cli(out, "--workers", "1", env={"STILLBOX_KILL_AT": "published:2"})
    assert res.returncode == -signal.SIGKILL
    res = cli(out, "--workers", "1", "--frames", "4")  # not the same command: refused
    assert res.returncode == 2 and "different config" in res.stderr
    assert "trajectory.num_frames: 3 then, 4 now" in res.stderr
    assert cli(out, "--workers", "1").returncode == 0
    assert dataset_digest(out) == reference


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"
