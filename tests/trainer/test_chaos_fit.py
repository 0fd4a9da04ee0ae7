"""Chaos in the trainer's DataLoader workers: a worker killed mid-run is replaced and the run
sees the same batches (bit-identical weights); workers that keep dying fail it in one line.

The ``kill -9`` of a real streamed ``fit`` runs under ``make test-attack`` (marker
``attack``); the restart logic itself is checked here fast, on a scripted loader.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from trainer.checkpoint import load_checkpoint
from trainer.data.restarting import MAX_RESTARTS, RestartingLoader, WorkerDied, is_worker_death

REPO = Path(__file__).resolve().parents[2]
DEATH = "DataLoader worker (pid 4242) is killed by signal: Killed. "


def scripted(deaths: set[int], always: bool = False):
    """A loader factory: batch k is k; batch indices in ``deaths`` kill a worker the first
    time they are reached (every time with ``always``)."""
    hit: set[int] = set()

    def make(start: int):
        def gen():
            k = start
            while True:
                if k in deaths and (always or k not in hit):
                    hit.add(k)
                    raise RuntimeError(DEATH)
                yield k
                k += 1
        return gen()
    return make


def test_a_dead_worker_is_replaced_and_the_same_batches_follow():
    said = []
    it = RestartingLoader(scripted({2, 5}), start=0, say=said.append)
    assert [next(it) for _ in range(8)] == list(range(8))
    assert it.restarts == 2 and len(said) == 2 and "batch 3" in said[0] and "\n" not in said[0]
    resumed = RestartingLoader(scripted({7}), start=6, say=said.append)  # after a --resume
    assert [next(resumed) for _ in range(3)] == [6, 7, 8]


def test_workers_that_keep_dying_fail_in_one_line_and_data_errors_pass_through():
    it = RestartingLoader(scripted({1}, always=True), say=lambda line: None)
    assert next(it) == 0
    with pytest.raises(WorkerDied) as e:
        next(it)
    assert f"{MAX_RESTARTS + 1} times in a row" in str(e.value) and "\n" not in str(e.value)
    assert not is_worker_death(RuntimeError("Caught OSError in DataLoader worker process 0"))

    def bad(start):
        raise ValueError("a corrupt file")
        yield  # makes bad() a generator

    with pytest.raises(ValueError, match="corrupt"):
        next(RestartingLoader(bad))


def _children(pid: int) -> list[int]:
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return []
    out = []
    for k in map(int, kids):
        try:
            if b"resource_tracker" not in Path(f"/proc/{k}/cmdline").read_bytes():
                out.append(k)
        except OSError:
            pass
    return out


def _fit(out: Path) -> list[str]:
    spec = ("stream:tiny:resolution=64,val_scenes=2,chunk_scenes=2,renderer=fake,"
            "trajectory.num_frames=4")
    return [sys.executable, "-m", "trainer", "fit", "--data", spec, "--out", str(out),
            "--workers", "2", "--threads", "1", "--batch-size", "2", "--max-steps", "40",
            "--val-every", "1000", "--ckpt-every", "1000", "--no-batch-norm", "--fp32"]


@pytest.mark.attack
def test_killing_a_dataloader_worker_of_a_streamed_fit_keeps_the_weights(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    calm = subprocess.run(_fit(tmp_path / "calm"), env=env, capture_output=True, text=True,
                          timeout=600)
    assert calm.returncode == 0, calm.stderr
    rng = np.random.default_rng(27)
    proc = subprocess.Popen(_fit(tmp_path / "chaos"), env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    killed, deadline = 0, time.monotonic() + 300
    while proc.poll() is None and killed < 2 and time.monotonic() < deadline:
        kids = _children(proc.pid)
        if len(kids) < 2:
            time.sleep(0.05)
            continue
        time.sleep(float(rng.uniform(0.2, 1.5)))
        kids = _children(proc.pid)
        if kids and proc.poll() is None:
            try:
                os.kill(int(rng.choice(kids)), signal.SIGKILL)
                killed += 1
            except ProcessLookupError:
                pass
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert killed >= 1
    restarts = [ln for ln in err.splitlines() if "restarting the data loader" in ln]
    assert 1 <= len(restarts) <= killed, err
    a = load_checkpoint(tmp_path / "calm" / "last.pt")["models"]
    b = load_checkpoint(tmp_path / "chaos" / "last.pt")["models"]
    for net in a:
        for k in a[net]:
            assert torch.equal(a[net][k], b[net][k]), f"{net}.{k} differs after the kill"
