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
from processes import child_pids

from trainer.checkpoint import load_checkpoint
from trainer.data.restarting import (
    MAX_RESTARTS,
    RestartingLoader,
    RestartingPasses,
    WorkerDied,
    is_worker_death,
)
from trainer.methods import run_config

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
    """The run's DataLoader / renderer workers (not multiprocessing's resource tracker)."""
    return child_pids(pid, skip=b"resource_tracker")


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


class _Finite:
    """A finite loader of ``n`` batches (batch k is k) whose pass dies at batch ``at`` the
    first ``times`` times it is reached."""

    def __init__(self, n: int, at: int, times: int = 1):
        self.n, self.at, self.left = n, at, times

    def __iter__(self):
        for k in range(self.n):
            if k == self.at and self.left:
                self.left -= 1
                raise RuntimeError(DEATH)
            yield k

    def __len__(self):
        return self.n


def test_a_worker_killed_while_handing_over_a_batch_is_a_death_too():
    ns: dict = {}  # raised from inside multiprocessing, as fetching a tensor's fd does
    exec(compile("def recv():\n    raise ConnectionResetError(104, 'Connection reset by peer')",
                 "/usr/lib/python3.11/multiprocessing/connection.py", "exec"), ns)

    reset = [True]

    def make(start: int):
        def gen():
            for k in range(start, 5):
                if k == 2 and reset:  # the first time batch 2 is handed over
                    reset.clear()
                    ns["recv"]()
                yield k
        return gen()

    said = []
    it = RestartingLoader(make, say=said.append)
    assert list(it) == [0, 1, 2, 3, 4] and it.restarts == 1
    assert "handing over a batch (ConnectionResetError" in said[0]
    own = ConnectionResetError("Caught ConnectionResetError in DataLoader worker process 0.")
    assert not is_worker_death(own) and not is_worker_death(ConnectionResetError(104, "x"))


def test_a_validation_pass_survives_a_dead_worker_with_the_same_batches():
    said = []
    passes = RestartingPasses(_Finite(5, at=3), "validation loader", say=said.append)
    assert list(passes) == [0, 1, 2, 3, 4]  # batches 0-2 read again, dropped, then 3, 4
    assert list(passes) == [0, 1, 2, 3, 4] and passes.restarts == 1
    assert len(said) == 1 and "restarting the validation loader at batch 4" in said[0]


def test_a_validation_worker_that_keeps_dying_fails_in_one_line():
    passes = RestartingPasses(_Finite(5, at=2, times=100), "validation loader",
                              say=lambda line: None)
    with pytest.raises(WorkerDied) as e:
        list(passes)
    assert f"{MAX_RESTARTS + 1} times in a row" in str(e.value) and "\n" not in str(e.value)
    assert "at batch 3" in str(e.value)


def test_validate_and_the_probe_read_through_restarting_passes(monkeypatch):
    """The loop's validation and the ``--workers auto`` probe use the restarting passes."""
    import trainer.feed as feed
    from trainer.loop import validate

    class Mean:
        def validation_step(self, models, batch, cfg):
            return {"x": torch.tensor([float(batch)])}

    said = []
    passes = RestartingPasses(_Finite(4, at=1), "validation loader", say=said.append)
    res, _ = validate(Mean(), {}, passes, run_config(), torch.device("cpu"))
    assert res == {"x": 1.5} and passes.restarts == 1  # the mean of 0..3, each once

    made = []

    class ProbeLoader(_Finite):  # stands in for the probe's one-worker DataLoader
        def __init__(self, dataset, **kw):
            super().__init__(1, at=0)
            made.append(self)

        def __iter__(self):
            for k in super().__iter__():
                yield (0.5, 2, [k])

    monkeypatch.setattr(feed, "DataLoader", ProbeLoader)
    monkeypatch.setattr("trainer.data.stream.SceneStream", lambda *a, **kw: None)
    train = type("T", (), {"transform": None, "cfg": None, "resolution": 64, "first_scene": 0,
                           "renderer_kind": "fake", "codec": None})()
    assert feed.probe_render(train) == (0.25, [0]) and made[0].left == 0  # it died once


def _kill_a_new_worker(proc, known: set[int], rng, deadline: float) -> int:
    """Kill -9 the first child of ``proc`` not in ``known`` (a worker started after them),
    within 0.05 s of its appearance; returns its pid (0 if the run ended first)."""
    while proc.poll() is None and time.monotonic() < deadline:
        new = [k for k in _children(proc.pid) if k not in known]
        if new:
            time.sleep(float(rng.uniform(0.0, 0.05)))
            try:
                os.kill(new[0], signal.SIGKILL)
                return new[0]
            except ProcessLookupError:
                known.add(new[0])  # it ended on its own: wait for the next one
                continue
        time.sleep(0.005)
    return 0


def _val_rows(run_dir: Path) -> list[str]:
    return [ln.rsplit(",", 1)[0] for ln in (run_dir / "metrics.csv").read_text().splitlines()
            if ",val/" in ln]  # step, tag, value (not the wall time)


@pytest.mark.attack
def test_killing_a_validation_worker_keeps_the_results_and_the_weights(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}

    def argv(out: Path) -> list[str]:  # 16 validation scenes: a pass of ~100 batches, and a
        # worker killed early in it still has batches to hand over (so its death is seen)
        cmd = [*_fit(out), "--val-every", "10", "--max-steps", "30"]
        cmd[cmd.index("--data") + 1] = cmd[cmd.index("--data") + 1].replace("val_scenes=2",
                                                                           "val_scenes=16")
        return cmd

    calm = subprocess.run(argv(tmp_path / "calm"), env=env, capture_output=True, text=True,
                          timeout=600)
    assert calm.returncode == 0, calm.stderr
    proc = subprocess.Popen(argv(tmp_path / "chaos"), env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while len(_children(proc.pid)) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)  # the training loader's two workers, alive for the whole run
    training = set(_children(proc.pid))
    killed = _kill_a_new_worker(proc, training, np.random.default_rng(27), deadline)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert killed, "no validation worker was seen"
    assert "restarting the validation loader" in err, err
    assert _val_rows(tmp_path / "chaos") == _val_rows(tmp_path / "calm")
    a = load_checkpoint(tmp_path / "calm" / "last.pt")["models"]
    b = load_checkpoint(tmp_path / "chaos" / "last.pt")["models"]
    assert all(torch.equal(a[n][k], b[n][k]) for n in a for k in a[n])


def _next_worker(proc, known: set[int], deadline: float) -> int:
    """Wait for a child of ``proc`` not in ``known``; add it there and return it (0: none)."""
    while proc.poll() is None and time.monotonic() < deadline:
        new = [k for k in _children(proc.pid) if k not in known]
        if new:
            known.add(new[0])
            return new[0]
        time.sleep(0.002)
    return 0


def _gone(proc, pid: int, deadline: float) -> None:
    while pid in _children(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.002)


@pytest.mark.attack
def test_killing_the_stream_start_up_workers_is_survived(tmp_path):
    """A stream's ``fit --workers auto`` starts two short-lived workers, one after the other:
    the one that renders the validation scenes, then the ``--workers auto`` probe. Each is
    killed once: its replacement finishes the work and the run trains."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    argv = _fit(tmp_path / "run")
    argv[argv.index("--workers") + 1] = "auto"
    proc = subprocess.Popen([*argv, "--max-steps", "4"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    known: set[int] = set()
    deadline = time.monotonic() + 300
    try:
        renderer = _next_worker(proc, known, deadline)
        os.kill(renderer, signal.SIGKILL)
        again = _next_worker(proc, known, deadline)  # its replacement renders them all
        _gone(proc, again, deadline)
        probe = _next_worker(proc, known, deadline)
        time.sleep(0.05)
        os.kill(probe, signal.SIGKILL)
    except ProcessLookupError:
        pass  # a worker ended before its kill: the lines below say which
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert "restarting the validation scene renderer at batch 1" in err, err
    assert "restarting the workers probe at batch 1" in err, err
    assert "--workers auto =" in out
