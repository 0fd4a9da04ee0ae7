"""Chaos in the workers: ``kill -9`` of local pool workers and of a Ray worker at random
moments of a ``generate`` (real renderer), and a worker that keeps dying.

A killed worker breaks the pool; the driver rebuilds it and reruns the shards that were in
flight, each at most ``MAX_SHARD_ATTEMPTS`` times: the run finishes with the bytes of an
undisturbed run, the summary line counts the retries, and a shard whose worker dies on every
attempt fails the run naming it and its attempts. The random kills run under
``make test-attack`` (marker ``attack``); ``STILLBOX_CHAOS_RUNS`` repeats them.
"""

from __future__ import annotations

import importlib.util
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from processes import child_pids
from test_resume import cli, dataset_digest

from stillbox_gen.executors import MAX_SHARD_ATTEMPTS

RUNS = int(os.environ.get("STILLBOX_CHAOS_RUNS", "2"))


def pool_workers(driver: int) -> list[int]:
    """Pids of the driver's spawned pool workers (not multiprocessing's resource tracker)."""
    return child_pids(driver, skip=b"resource_tracker", need=b"spawn_main")


def descendants(root: int) -> dict[int, bytes]:
    """``{pid: cmdline}`` of every process below ``root`` (Ray's raylet starts the workers,
    so they are grandchildren; only this test's own tree is ever touched)."""
    parent, cmd = {}, {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            parent[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
            cmd[int(d.name)] = (d / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue
    out, frontier = {}, [root]
    while frontier:
        p = frontier.pop()
        for c, pp in parent.items():
            if pp == p and c not in out:
                out[c] = cmd.get(c, b"")
                frontier.append(c)
    return out


def _retries(stdout: str) -> int:
    m = re.search(r"(\d+) retried \((\d+) after a worker died\)", stdout)
    return int(m.group(1)) if m else 0


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory) -> dict[str, str]:
    out = tmp_path_factory.mktemp("calm") / "ds"
    assert cli(out, "--workers", "2", renderer="pyrender").returncode == 0
    return dataset_digest(out)


@pytest.mark.attack
@pytest.mark.parametrize("seed", range(RUNS))
def test_random_worker_kills_never_change_the_bytes(tmp_path, undisturbed, seed):
    rng = np.random.default_rng([27, seed])
    out = tmp_path / "ds"
    proc = cli(out, "--workers", "2", renderer="pyrender", wait=False)
    kills, deadline = 0, time.monotonic() + 240
    # at most MAX_SHARD_ATTEMPTS - 1 kills: a shard in flight at every kill still has an
    # attempt left, so the run must finish (more kills are the test below)
    while proc.poll() is None and kills < MAX_SHARD_ATTEMPTS - 1 and time.monotonic() < deadline:
        workers = pool_workers(proc.pid)
        if not workers:
            time.sleep(0.05)
            continue
        # a random moment of that worker's life (short: on a quiet machine the run lasts ~2 s)
        time.sleep(float(rng.uniform(0.0, 0.3)))
        alive = [w for w in workers if Path(f"/proc/{w}").exists()]
        if alive and proc.poll() is None:
            try:
                os.kill(int(rng.choice(alive)), signal.SIGKILL)
                kills += 1
            except ProcessLookupError:
                pass
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert dataset_digest(out) == undisturbed, "a killed worker changed the output"
    assert kills >= 1
    assert _retries(stdout) >= 1, stdout  # counted, and printed in the summary line
    assert "Traceback" not in stderr


def test_a_worker_that_keeps_dying_fails_the_run_naming_its_attempts(tmp_path):
    out = tmp_path / "ds"
    res = cli(out, "--workers", "2", env={"STILLBOX_FAIL_SHARDS": "0",
                                          "STILLBOX_FAIL_MODE": "crash"})
    assert res.returncode == 1
    failed = [ln for ln in res.stderr.splitlines() if ln.startswith("shard ")]
    assert failed == [f"shard 0000 failed: worker process died (BrokenProcessPool: killed by "
                      f"the OS, e.g. out of memory, or a renderer crash), {MAX_SHARD_ATTEMPTS} "
                      "attempts"], res.stderr
    assert _retries(res.stdout) >= MAX_SHARD_ATTEMPTS - 1, res.stdout
    assert "Traceback" not in res.stderr


@pytest.mark.attack
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed")
def test_killing_a_ray_worker_never_changes_the_bytes(tmp_path, undisturbed):
    """A local Ray (2 CPUs): the worker running a shard task is killed at a random moment."""
    rng = np.random.default_rng(27)
    out = tmp_path / "ds"
    proc = cli(out, "--executor", "ray", "--workers", "2", renderer="pyrender", wait=False)
    kills, deadline = 0, time.monotonic() + 240
    while proc.poll() is None and kills < MAX_SHARD_ATTEMPTS - 1 and time.monotonic() < deadline:
        busy = [p for p, c in descendants(proc.pid).items() if c.startswith(b"ray::_ray_task")]
        if not busy:
            time.sleep(0.05)
            continue
        time.sleep(float(rng.uniform(0.0, 0.5)))
        if proc.poll() is None:
            try:
                os.kill(int(rng.choice(busy)), signal.SIGKILL)
                kills += 1
            except ProcessLookupError:
                pass
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-2000:]
    assert kills >= 1
    assert dataset_digest(out) == undisturbed, "a killed Ray worker changed the output"
    assert _retries(stdout) >= 1, stdout
