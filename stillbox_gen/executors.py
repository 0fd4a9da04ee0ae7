"""Where shards run: in this process, in a local pool of spawned processes, or on Ray.

All three share one contract, :func:`execute`: run every ``(shard, resolutions)`` of ``todo``
with bounded retries and report each outcome to a :class:`Sink` (the run's bookkeeping and
progress bar). Output does not depend on the executor: a shard's bytes depend only on the
config and the shard index, so the local pool and a Ray cluster write identical files.

Workers:
- one renderer and texture bank per process, created lazily INSIDE the worker (spawned, never
  forked: GL state must not be inherited) and reused for every shard the process runs;
- with several workers per machine each process uses one thread (``LP_NUM_THREADS=1`` for
  Mesa's llvmpipe, ``OMP``/``OPENBLAS``/``MKL_NUM_THREADS``), set by the pool initializer before
  anything imports numpy or OpenGL in that process (so this module imports neither at the top);
  a run inside the driver process renders in the calling thread (``LP_NUM_THREADS=0``); an
  exported value wins in both cases (:data:`WORKER_LP_THREADS`, docs/scaling.md);
- a worker reports errors as values (:class:`TaskReport`), so only a dead process (OOM kill,
  renderer segfault) surfaces as an exception; a local pool broken by a dead worker is rebuilt
  and the shards that were in flight are retried one at a time, so the culprit is identified;
- local pool workers die with the driver (``PR_SET_PDEATHSIG``): a ``kill -9`` of the driver
  leaves no orphan writing into the dataset while the rerun resumes.

Test hooks (environment, read in the worker): ``STILLBOX_FAIL_SHARDS="3,5"`` makes those shards
fail; ``STILLBOX_FAIL_MODE`` (comma-separated) = ``raise`` (default: every attempt raises),
``crash`` (the worker process exits as if OOM-killed; pool/Ray only), ``enospc`` (an ``OSError``
"No space left on device"), plus ``once`` (only the first attempt fails, e.g. ``crash,once``).
"""

from __future__ import annotations

import errno
import os
import signal
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any, Protocol

from .worker_probe import maybe_inject_failure, memory

MAX_SHARD_ATTEMPTS = 3
#: local worker processes per usable core, at most (``generate --workers``): a renderer per
#: process is CPU-bound, so more only costs memory and start-up
MAX_WORKERS_PER_CORE = 4
EXECUTORS = ("local", "ray")
THREAD_VARS = ("LP_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
#: llvmpipe threads: a pool / Ray worker (one per core) gets 1 (2 workers 1.85x one,
#: 1.54x with Mesa's default of one thread per core); a run in the driver process renders in
#: the calling thread (0). An exported LP_NUM_THREADS always wins. docs/scaling.md, "Local
#: parallelism".
WORKER_LP_THREADS, IN_PROCESS_LP_THREADS = "1", "0"


def default_workers() -> int:
    """Cores this process may use (CPU affinity where the OS has it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def worker_env(threads: int = 1) -> dict[str, str]:
    """Thread-count variables for one worker; values the user already exported win."""
    return {k: os.environ.get(k, str(threads)) for k in THREAD_VARS}


@dataclass(frozen=True)
class ShardJob:
    """What every task needs besides the shard index (all plain data: picklable, small)."""

    cfg_json: str
    out: str
    renderer_kind: str = "gl"


@dataclass(frozen=True)
class TaskReport:
    """One attempt's outcome. ``result`` is a ``pipeline.ShardResult`` on success; ``error``
    a one-line reason otherwise. ``rss_kb`` / ``peak_rss_kb``: the worker's resident memory
    after the shard and its high-water mark (kB, Linux ``/proc``; 0 elsewhere)."""

    shard: int
    result: Any = None
    error: str | None = None
    disk_full: bool = False
    pid: int = 0
    rss_kb: int = 0
    peak_rss_kb: int = 0


class Sink(Protocol):
    """The run side of an execution (implemented by ``run._RunSink``)."""

    aborted: str | None  # set (e.g. "disk full") to stop submitting new shards

    def scene_done(self, frames: int) -> None: ...  # in-process only: per-scene progress
    def shard_done(self, report: TaskReport) -> None: ...
    def shard_failed(self, shard: int, why: str, disk_full: bool = False) -> None: ...
    def shard_retried(self, shard: int, why: str) -> None: ...  # another attempt follows


def _retried(sink: Sink, shard: int, why: str) -> None:
    """Tell ``sink`` that ``shard`` gets another attempt (sinks without the hook: ignored)."""
    hook = getattr(sink, "shard_retried", None)
    if hook is not None:
        hook(shard, why)


# ----------------------------------------------------------------------------- worker side

_WORKER: dict = {}


def _init_worker(env: dict[str, str], parent_pid: int) -> None:
    """Pool initializer: runs in the fresh spawned process before any task (and any GL import)."""
    os.environ.update(env)
    try:  # Linux: die with the driver instead of writing on as an orphan after `kill -9`
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent_pid:  # the driver died before prctl took effect
        os._exit(1)


def _worker_state(job: ShardJob, device_index: int | None):
    """Per-process config, texture bank and renderer, created on first use and kept."""
    key = (job.cfg_json, job.renderer_kind, device_index)
    if _WORKER.get("key") != key:
        release_worker_state()
        import json

        from .core.config import GeneratorConfig
        from .dataset.writer import STATE_DIR
        from .factories import make_bank, make_renderer
        from .world.texture_cache import cache_folder

        cfg = GeneratorConfig.from_dict(json.loads(job.cfg_json))
        bank = make_bank(cfg, cache_dir=cache_folder(Path(job.out) / STATE_DIR))
        _WORKER.update(key=key, cfg=cfg, bank=bank,
                       renderer=make_renderer(job.renderer_kind, cfg, bank, device_index))
    return _WORKER["cfg"], _WORKER["bank"], _WORKER["renderer"]


def release_worker_state() -> None:
    """Close this process's renderer (next shard starts a fresh one)."""
    renderer = _WORKER.pop("renderer", None)
    _WORKER.clear()
    if renderer is not None:
        try:
            renderer.close()
        except Exception:  # noqa: BLE001 - a broken renderer is being discarded anyway
            pass


def run_shard_task(job: ShardJob, shard: int, resolutions: tuple[int, ...], *,
                   device_index: int | None = None, in_process: bool = False,
                   on_scene=None) -> TaskReport:
    """Generate one shard in this process; errors come back as a report, never raised."""
    try:
        cfg, bank, renderer = _worker_state(job, device_index)
        maybe_inject_failure(shard, Path(job.out), in_process)
        from .pipeline import generate_shard

        result = generate_shard(cfg, shard, tuple(resolutions), Path(job.out), renderer, bank,
                                on_scene=on_scene)
        return TaskReport(shard, result=result, **memory())
    except Exception as e:  # noqa: BLE001 - reported per shard; the run goes on
        release_worker_state()  # the renderer may be in a bad state: retry with a fresh one
        full = isinstance(e, OSError) and e.errno in DISK_FULL_ERRNOS
        return TaskReport(shard, error=f"{type(e).__name__}: {e}", disk_full=full, **memory())


# ----------------------------------------------------------------------------- driver side


def execute(job: ShardJob, todo: Iterable[tuple[int, tuple[int, ...]]], sink: Sink, *,
            executor: str = "local", workers: int = 1, ray_address: str | None = None,
            gpus_per_task: float = 0.0, ray_timeout: float = 30.0,
            count: int | None = None) -> None:
    """Run ``todo`` on the chosen executor; every shard ends in ``shard_done`` or ``shard_failed``
    (or is left unstarted once ``sink.aborted`` is set). ``todo`` may be lazy (a generator: it
    is drawn as shards start, never listed); ``count``: its length (default ``len(todo)``)."""
    count = len(todo) if count is None else count  # type: ignore[arg-type]
    if executor == "ray":
        run_ray(job, todo, sink, workers=workers, address=ray_address, gpus_per_task=gpus_per_task,
                timeout=ray_timeout)
    elif workers <= 1 or count <= 1:
        run_in_process(job, todo, sink)
    else:
        run_pool(job, todo, sink, workers)


def run_in_process(job: ShardJob, todo, sink: Sink) -> None:
    # llvmpipe renders in the calling thread (no rasteriser threads to hand work to and wait
    # for): the least CPU per frame; measured equal or better than 1, 2 or Mesa's default (one
    # thread per core) here (docs/scaling.md). Read by Mesa when the first context is made, so
    # it only takes effect if this process has not rendered yet; a value exported wins, and
    # ours is removed again afterwards (workers started later by this process get their own).
    ours = "LP_NUM_THREADS" not in os.environ
    if ours:
        os.environ["LP_NUM_THREADS"] = IN_PROCESS_LP_THREADS
    try:
        for shard, res in todo:
            for attempt in range(1, MAX_SHARD_ATTEMPTS + 1):
                if sink.aborted:
                    return
                rep = run_shard_task(job, shard, res, in_process=True, on_scene=sink.scene_done)
                if rep.error is None:
                    sink.shard_done(rep)
                    break
                if rep.disk_full or attempt == MAX_SHARD_ATTEMPTS:
                    sink.shard_failed(shard, rep.error, rep.disk_full)
                    break
                _retried(sink, shard, rep.error)
    finally:
        release_worker_state()
        if ours:
            os.environ.pop("LP_NUM_THREADS", None)


def _died(exc: BaseException) -> str:
    return (f"worker process died ({type(exc).__name__}: killed by the OS, e.g. out of memory, "
            "or a renderer crash)")


def run_pool(job: ShardJob, todo, sink: Sink, workers: int) -> None:
    """Local pool of spawned processes, ``workers`` shards in flight (one per process)."""
    # imported here: ~40 ms of start-up that a run inside this process does not need
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context("spawn")
    queue = _Todo(todo)  # shards not yet started, in order
    suspects: deque = deque()  # in flight when a worker died: rerun alone, one at a time
    attempts: dict[int, int] = {}  # of the shards started and not finished
    while (queue or suspects) and not sink.aborted:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                   initargs=(worker_env(int(WORKER_LP_THREADS)), os.getpid()))
        running: dict = {}
        broken = False
        try:
            while not broken and (queue or suspects or running):
                while not sink.aborted:  # top up: one shard per worker, suspects alone
                    alone = bool(suspects)
                    if alone and running:
                        break
                    if alone:
                        item = suspects.popleft()
                    elif queue and len(running) < workers:
                        item = queue.popleft()
                    else:
                        break
                    try:
                        fut = pool.submit(run_shard_task, job, item[0], item[1])
                    except BrokenProcessPool:  # a worker died since the last wait()
                        # the shard never started: back to the front of its line; the shards
                        # in flight resolve in wait() below (results, or the death, charged)
                        (suspects if alone else queue).appendleft(item)
                        broken = not running  # nothing in flight: rebuild the pool now
                        break
                    attempts[item[0]] = attempts.get(item[0], 0) + 1
                    running[fut] = item
                    if alone:
                        break
                if not running:
                    break
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                # results first: a shard that finished before a worker died is not a suspect
                for fut in sorted(done, key=lambda f: f.exception() is not None):
                    item = running.pop(fut)
                    try:
                        rep = fut.result()
                    except BrokenProcessPool as e:
                        broken = True
                        _charge_dead(item, running, attempts, suspects, sink, e)
                        running.clear()
                        break
                    _handle(rep, item, attempts, queue, sink)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


class _Todo:
    """Shards not yet started, used like a deque's front: retries put back first, then the
    rest of the plan, drawn from its iterator one shard at a time when one starts, so memory
    holds what is in flight, never the plan (which may be 10**10 shards long)."""

    def __init__(self, todo: Iterable):
        self._front, self._rest = deque(), iter(todo)

    def __bool__(self) -> bool:
        if not self._front:
            self._front.extend(islice(self._rest, 1))
        return bool(self._front)

    def popleft(self):
        if not self:
            raise IndexError("no shard left")
        return self._front.popleft()

    def appendleft(self, item) -> None:
        self._front.appendleft(item)


def _charge_dead(item, running: dict, attempts, suspects: deque, sink: Sink, exc) -> None:
    """A worker died: every shard that was in flight is a suspect (each has used an attempt)."""
    for it in [item, *running.values()]:
        if attempts[it[0]] >= MAX_SHARD_ATTEMPTS:
            attempts.pop(it[0])
            sink.shard_failed(it[0], f"{_died(exc)}, {MAX_SHARD_ATTEMPTS} attempts")
        else:
            _retried(sink, it[0], _died(exc))
            suspects.append(it)


def _handle(rep: TaskReport, item, attempts, queue, sink: Sink) -> None:
    if rep.error is None:
        attempts.pop(item[0])
        sink.shard_done(rep)
    elif rep.disk_full or attempts[item[0]] >= MAX_SHARD_ATTEMPTS:
        attempts.pop(item[0])
        sink.shard_failed(item[0], rep.error, rep.disk_full)
    else:
        _retried(sink, item[0], rep.error)
        queue.appendleft(item)  # retry soon, on a fresh renderer


# ----------------------------------------------------------------------------- Ray


class ExecutorError(RuntimeError):
    """The executor cannot run this job (e.g. GPUs requested that the cluster lacks)."""


def egl_device_for_gpu(gpu_id) -> int:
    """EGL device index of the GPU Ray assigned to this task (an entry of ``ray.get_gpu_ids()``).

    Ray numbers GPUs as the NVIDIA driver does (nvidia-smi / PCI bus order) and NVIDIA's EGL
    lists its devices in the same order, so the id is the index. Where a node's EGL order
    differs (Mesa's software device listed first, other vendors), export
    ``STILLBOX_EGL_DEVICES="1,2,3,4"``: the EGL index of GPU 0, 1, ... on that node."""
    i = int(gpu_id)
    mapping = os.environ.get("STILLBOX_EGL_DEVICES", "").strip()
    return int(mapping.split(",")[i]) if mapping else i


def _ray_task(job: ShardJob, shard: int, resolutions: tuple[int, ...]) -> TaskReport:
    import ray

    gpus = ray.get_gpu_ids()
    device = egl_device_for_gpu(gpus[0]) if gpus else None
    return run_shard_task(job, shard, resolutions, device_index=device)


def run_ray(job: ShardJob, todo, sink: Sink, *, workers: int, address: str | None,
            gpus_per_task: float, timeout: float = 30.0) -> None:
    """Shard tasks on Ray: an existing cluster (``address``, e.g. ``"auto"`` or
    ``"ray://head:10001"``, probed for ``timeout`` seconds first), an already initialised Ray,
    or a local one with ``workers`` CPUs.

    Each task asks for 1 CPU and ``gpus_per_task`` GPUs; Ray's own retries are off so that a
    failure is counted and reported exactly as with the local pool."""
    import ray

    from .ray_connect import joining, probe_ray_address

    started = False
    if address and not ray.is_initialized():
        problem = probe_ray_address(address, timeout)
        if problem:
            raise ExecutorError(problem)
        # Something answers; if it is not Ray, ray.init retries once a second: bound that to
        # the timeout (a value the user exported wins).
        os.environ.setdefault("RAY_gcs_server_port_wait_time_s", str(max(1, int(timeout))))
    if not ray.is_initialized():
        kw: dict = dict(include_dashboard=False, log_to_driver=False,
                        runtime_env={"env_vars": worker_env(1)})
        try:
            if address:
                with joining(address, timeout):
                    ray.init(address=address, **kw)
            else:
                ray.init(num_cpus=workers, **kw)
        except Exception as e:  # noqa: BLE001 - unreachable address, bad option: one line
            where = f"the Ray cluster at {address}" if address else "a local Ray"
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise ExecutorError(f"cannot start or join {where}: {msg}") from None
        started = True
    try:
        have = ray.cluster_resources()
        if gpus_per_task > 0 and have.get("GPU", 0) < gpus_per_task:
            raise ExecutorError(f"--gpus-per-task {gpus_per_task} but the Ray cluster has "
                                f"{have.get('GPU', 0):g} GPUs")
        remote = ray.remote(num_cpus=1, num_gpus=gpus_per_task, max_retries=0)(_ray_task)
        window = max(2, 2 * int(have.get("CPU", workers)))
        queue = _Todo(todo)
        attempts: dict[int, int] = {}
        running: dict = {}
        while queue or running:
            while queue and len(running) < window and not sink.aborted:
                item = queue.popleft()
                attempts[item[0]] = attempts.get(item[0], 0) + 1
                running[remote.remote(job, item[0], item[1])] = item
            if not running:
                break
            done, _ = ray.wait(list(running), num_returns=1)
            for ref in done:
                item = running.pop(ref)
                try:
                    rep = ray.get(ref)
                except ray.exceptions.RayError as e:  # the worker died (OOM kill, segfault)
                    if attempts[item[0]] >= MAX_SHARD_ATTEMPTS:
                        attempts.pop(item[0])
                        sink.shard_failed(item[0], f"{_died(e)}, {MAX_SHARD_ATTEMPTS} attempts")
                    else:
                        _retried(sink, item[0], _died(e))
                        queue.appendleft(item)
                    continue
                _handle(rep, item, attempts, queue, sink)
    finally:
        if started:
            ray.shutdown()
