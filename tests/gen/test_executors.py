"""Executors: retry then report (raised errors, dead workers, a full disk), thread pinning in
spawned workers, the free-space preflight, and Ray writing the same bytes as the local pool."""

from __future__ import annotations

import errno
import importlib.util
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest
from test_resume import cli, dataset_digest

from stillbox_gen import executors


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[str, str]:
    out = tmp_path_factory.mktemp("ref") / "ds"
    assert cli(out, "--workers", "1").returncode == 0
    return dataset_digest(out)


def _shards(out: Path) -> list[str]:
    return (
        sorted(p.name for p in (out / "64").iterdir() if p.is_dir())
        if (out / "64").is_dir()
        else []
    )


def _env_probe(_):
    return {k: os.environ.get(k) for k in executors.THREAD_VARS}


def test_spawned_workers_run_one_thread_each(monkeypatch):
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")  # a value the user exported wins
    env = executors.worker_env(1)
    assert env["LP_NUM_THREADS"] == "1" and env["OMP_NUM_THREADS"] == "3"
    with ProcessPoolExecutor(
        1,
        mp_context=mp.get_context("spawn"),
        initializer=executors._init_worker,
        initargs=(env, os.getpid()),
    ) as pool:
        got = pool.submit(_env_probe, 0).result(timeout=60)
    assert got["LP_NUM_THREADS"] == "1" and got["OPENBLAS_NUM_THREADS"] == "1"
    assert got["OMP_NUM_THREADS"] == "3"
    assert executors.default_workers() == len(os.sched_getaffinity(0))


def test_failing_shards_are_retried_then_reported(tmp_path, reference):
    out = tmp_path / "ds"
    res = cli(out, "--workers", "1", env={"STILLBOX_FAIL_SHARDS": "1,2"})
    assert res.returncode == 1
    err = res.stderr
    assert "shard 0001 failed: RuntimeError: injected failure in shard 1" in err
    assert "shard 0002 failed" in err and "shard 0000" not in err and "shard 0003" not in err
    assert "rerun the same command" in err and "Traceback" not in err
    assert "2 failed" in res.stdout  # the summary line
    assert _shards(out) == ["0000", "0003"]  # the rest completed
    assert not (out / "dataset.json").exists() and not (out / "64" / "train.txt").exists()
    assert not (out / ".stillbox" / "partial" / "64" / "0001").exists()  # staging freed
    res = cli(out, "--workers", "1")  # without the injection: resumes and completes
    assert res.returncode == 0 and "2 shards generated, 2 already complete" in res.stdout
    assert dataset_digest(out) == reference


def test_a_transient_failure_is_retried_in_process(tmp_path, reference):
    out = tmp_path / "ds"
    res = cli(
        out, "--workers", "1", env={"STILLBOX_FAIL_SHARDS": "2", "STILLBOX_FAIL_MODE": "once"}
    )
    assert res.returncode == 0, res.stderr
    assert (out / ".stillbox" / "injected-2").is_file()  # it did fail once
    assert dataset_digest(out) == reference


def test_dead_worker_is_isolated_retried_and_reported(tmp_path, reference):
    """A worker that dies (as if OOM-killed) breaks the pool: the pool is rebuilt, the shards
    in flight are rerun alone, and only the culprit is reported."""
    out = tmp_path / "ds"
    res = cli(
        out, "--workers", "2", env={"STILLBOX_FAIL_SHARDS": "1", "STILLBOX_FAIL_MODE": "crash"}
    )
    assert res.returncode == 1, res.stderr
    assert "shard 0001 failed: worker process died" in res.stderr
    assert "1 failed" in res.stdout
    assert _shards(out) == ["0000", "0002", "0003"]
    assert cli(out, "--workers", "2").returncode == 0
    assert dataset_digest(out) == reference


def test_worker_crash_once_recovers(tmp_path, reference):
    out = tmp_path / "ds"
    res = cli(
        out, "--workers", "2", env={"STILLBOX_FAIL_SHARDS": "0", "STILLBOX_FAIL_MODE": "crash,once"}
    )
    assert res.returncode == 0, res.stderr
    assert dataset_digest(out) == reference


def test_disk_full_stops_the_run_and_loses_only_the_shard_in_flight(tmp_path, reference):
    out = tmp_path / "ds"
    res = cli(
        out, "--workers", "1", env={"STILLBOX_FAIL_SHARDS": "1", "STILLBOX_FAIL_MODE": "enospc"}
    )
    assert res.returncode == 1
    assert "shard 0001 failed: OSError: [Errno 28]" in res.stderr
    assert "run stopped: disk full" in res.stderr
    assert "2 not started" in res.stdout
    assert _shards(out) == ["0000"]  # published before the disk filled up: kept
    assert not (out / ".stillbox" / "partial" / "64" / "0001").exists()
    assert cli(out, "--workers", "1").returncode == 0
    assert dataset_digest(out) == reference


def test_not_enough_space_is_refused_before_writing(tmp_path, monkeypatch, capsys):
    import shutil

    from stillbox_gen.cli import main

    monkeypatch.setattr(
        shutil, "disk_usage", lambda p: shutil._ntuple_diskusage(10**9, 10**9, 1000)
    )
    out = tmp_path / "ds"
    rc = main(["generate", "--out", str(out), "--renderer", "fake", "--quiet", "--scenes", "10"])
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        rc == 2 and len(err) == 1 and "not enough space" in err[0] and "--no-space-check" in err[0]
    )
    assert not out.exists()
    # the bound is exact for npy depth: 10 scenes x 6 frames x (4*64*64 + 128) bytes
    from stillbox_gen.core.presets import preset_config
    from stillbox_gen.pipeline import all_shards
    from stillbox_gen.preflight import min_bytes_needed

    cfg = preset_config("tiny").override({"num_scenes": 10})
    assert min_bytes_needed(cfg, all_shards(cfg)) == 10 * 6 * (4 * 64 * 64 + 128)


def test_errors_are_reported_as_values_and_classified(tmp_path, monkeypatch):
    from stillbox_gen.core.presets import preset_config

    cfg = preset_config("tiny").override({"num_scenes": 2, "trajectory.num_frames": 2})
    job = executors.ShardJob(cfg.to_json(), str(tmp_path), "fake")
    (tmp_path / ".stillbox").mkdir()
    monkeypatch.setenv("STILLBOX_FAIL_SHARDS", "0")
    for mode, full in (("enospc", True), ("raise", False)):
        monkeypatch.setenv("STILLBOX_FAIL_MODE", mode)
        rep = executors.run_shard_task(job, 0, (64,), in_process=True)
        assert rep.result is None and rep.disk_full is full and rep.pid == os.getpid()
        assert ("Errno 28" in rep.error) is full
    monkeypatch.delenv("STILLBOX_FAIL_SHARDS")
    rep = executors.run_shard_task(job, 0, (64,), in_process=True)
    assert rep.error is None and rep.result.frames == 4 and rep.peak_rss_kb >= rep.rss_kb > 0
    executors.release_worker_state()
    assert errno.ENOSPC in executors.DISK_FULL_ERRNOS


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed")
def test_ray_executor_writes_the_same_bytes_as_local(tmp_path):
    """Real renderer; a local Ray with 2 CPUs; one worker crash is retried by our loop."""
    local = tmp_path / "local"
    assert cli(local, "--workers", "1", renderer="pyrender").returncode == 0
    out = tmp_path / "ray"
    res = cli(
        out,
        "--executor",
        "ray",
        "--workers",
        "2",
        renderer="pyrender",
        env={"STILLBOX_FAIL_SHARDS": "3", "STILLBOX_FAIL_MODE": "crash,once"},
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert (out / ".stillbox" / "injected-3").is_file()
    assert "4 shards generated" in res.stdout
    assert dataset_digest(out) == dataset_digest(local)


def test_gpus_require_ray_and_ray_address_implies_ray(tmp_path):
    res = cli(tmp_path / "a", "--gpus-per-task", "1")
    assert res.returncode == 2 and "--gpus-per-task needs --executor ray" in res.stderr
    assert not (tmp_path / "a").exists()
    res = cli(tmp_path / "b", "--gpus-per-task", "-1", "--executor", "ray")
    assert res.returncode == 2 and "--gpus-per-task" in res.stderr


def test_egl_device_mapping(monkeypatch):
    monkeypatch.delenv("STILLBOX_EGL_DEVICES", raising=False)
    assert executors.egl_device_for_gpu("2") == 2
    monkeypatch.setenv("STILLBOX_EGL_DEVICES", "1,2,3")
    assert executors.egl_device_for_gpu(0) == 1 and executors.egl_device_for_gpu(2) == 3


def test_a_pool_broken_at_submit_is_rebuilt_not_a_crash(monkeypatch):
    """A worker can die between ``wait()`` and the next ``submit``: the pool then refuses the
    submit with BrokenProcessPool. That shard never started (no attempt charged): it goes back
    to the front of the queue, the pool is rebuilt, and every shard is done exactly once."""
    import concurrent.futures as cf
    from concurrent.futures import Future
    from concurrent.futures.process import BrokenProcessPool

    pools = []

    class PoolThatBreaksOnItsThirdSubmit:
        def __init__(self, max_workers, mp_context=None, initializer=None, initargs=()):
            self.index, self.submits = len(pools), 0
            pools.append(self)

        def submit(self, fn, *args):
            self.submits += 1
            if self.index == 0 and self.submits == 3:
                raise BrokenProcessPool("A child process terminated abruptly")
            fut = Future()
            fut.set_result(fn(*args))
            return fut

        def shutdown(self, wait=True, cancel_futures=False):
            pass

    class Sink:
        aborted = None

        def __init__(self):
            self.done, self.failed, self.retried = [], [], []

        def shard_done(self, report):
            self.done.append(report.shard)

        def shard_failed(self, shard, why, disk_full=False):
            self.failed.append((shard, why))

        def shard_retried(self, shard, why):
            self.retried.append(shard)

    monkeypatch.setattr(cf, "ProcessPoolExecutor", PoolThatBreaksOnItsThirdSubmit)
    monkeypatch.setattr(executors, "run_shard_task",
                        lambda job, shard, scenes: executors.TaskReport(shard=shard))
    sink = Sink()
    executors.run_pool(None, [(s, [s]) for s in range(5)], sink, workers=2)
    assert sorted(sink.done) == [0, 1, 2, 3, 4] and len(sink.done) == 5
    assert sink.failed == [] and sink.retried == []
    assert len(pools) == 2  # the broken pool was replaced once
