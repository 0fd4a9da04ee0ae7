"""A generation run: preflight checks, resume, execution, and the final index.

Order of effects (crash-safe, resumable):
1. every check that can fail on bad input (config, output directory, free space, another run
   holding the directory, a foreign file in the way: :mod:`ownership`) runs before anything is
   written; ``overwrite`` deletes only what :func:`ownership.overwrite_plan` proves is ours;
2. ``<out>/.stillbox/config.json`` records the resolved config (a rerun with another config
   is refused unless ``overwrite``); ``<out>/.stillbox/lock`` (``flock``) keeps a second run out;
3. shards are rendered into ``<out>/.stillbox/partial/`` and published atomically (see
   :mod:`writer`) by the chosen executor (:mod:`executors`: in-process, local pool, Ray);
4. the split lists and ``dataset.json`` are written atomically, then the dataset card
   ``README.md`` (:mod:`card`), last.
Rerunning the same command after a crash or ``kill -9`` at any moment keeps complete shards and
redoes the rest (leftover staging and temp files are removed first); the result is
byte-identical to an uninterrupted run (only ``dataset.json`` carries run facts:
``created``, ``last_run``). A disk that fills up loses only the shards in flight: the run stops
submitting, reports, and a rerun after freeing space resumes.

Test hook: ``STILLBOX_KILL_AT="scene:3"`` (after the 3rd scene, in-process runs),
``"published:1"`` (after the 1st shard is published) or ``"finalize:2"`` (after the 2nd file
of the final index) makes the driver ``SIGKILL`` itself there (resume tests).
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from . import provenance
from .card import write_card
from .core.config import GeneratorConfig
from .core.progress import DEFAULT_INTERVAL, Progress
from .dataset import index, ownership
from .dataset.writer import STATE_DIR, atomic_write_text
from .executors import MAX_SHARD_ATTEMPTS, ShardJob, TaskReport, default_workers, execute
from .factories import make_bank
from .pipeline import (
    pending_shards,
    plan_counts,
    scene_counts,
    scene_splits,
    shard_count,
    shards_at,
)
from .preflight import RunError, preflight

__all__ = ["MAX_SHARD_ATTEMPTS", "RunError", "RunSummary", "finalize", "run_generation"]

# Spawning a worker (imports, GL context) costs ~1.5 s of a core, i.e. a few hundred 64 px
# frames: below this many frames a default (`workers=None`) local run stays in-process.
SMALL_RUN_FRAMES = 600


@dataclass
class RunSummary:
    """What a run did. ``failed``: shard index -> reason; ``aborted``: why the run stopped
    submitting shards (disk full), ``not_started``: shards left for the rerun by that stop;
    ``worker_memory``: worker pid -> ``[(rss_kb, peak_rss_kb)]`` after each of its shards;
    ``shard_seconds``: the shards' own generation time, summed over workers (no start-up)."""

    frames: int = 0
    seconds: float = 0.0
    bytes_written: int = 0
    shards_done: int = 0
    shards_skipped: int = 0
    failed: dict[int, str] = field(default_factory=dict)
    aborted: str | None = None
    not_started: int = 0
    worker_memory: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    shard_seconds: float = 0.0
    retries: int = 0  # attempts repeated after a failure or a dead worker (output unchanged)
    workers_died: int = 0  # of those, attempts whose worker process died (kill -9, OOM)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    @property
    def complete(self) -> bool:
        return not self.failed and self.aborted is None

    def line(self) -> str:
        return (
            f"{self.frames} frames in {self.seconds:.1f} s ({self.fps:.1f} frames/s), "
            f"{self.bytes_written / 1e6:.1f} MB written, {self.shards_done} shards generated, "
            f"{self.shards_skipped} already complete, {len(self.failed)} failed"
            + (f", {self.not_started} not started ({self.aborted})" if self.aborted else "")
            + (f", {self.retries} retried ({self.workers_died} after a worker died)"
               if self.retries else "")
        )


def _acquire_lock(out: Path):
    """Exclusive ``flock`` on ``<out>/.stillbox/lock`` (released by the OS even on kill -9)."""
    import fcntl

    path = out / STATE_DIR / "lock"
    try:
        f = open(path, "a+")  # noqa: SIM115 - kept open (held) for the whole run
    except OSError as e:
        raise RunError(f"cannot open the lock file {path} ({e.strerror}); remove it if it is "
                       "not a file") from None
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.seek(0)
        holder = f.read().strip() or "?"
        f.close()
        raise RunError(f"another stillbox-gen run (pid {holder}) is writing {out}; wait for it "
                       "or stop it") from None
    f.seek(0)
    f.truncate()
    f.write(str(os.getpid()))
    f.flush()
    return f


def _clean_leftovers(cfg: GeneratorConfig, out: Path) -> None:
    """Remove what a killed run can leave: staging folders and temp files of atomic writes."""
    shutil.rmtree(out / STATE_DIR / "partial", ignore_errors=True)
    for d in [out, out / STATE_DIR] + [out / str(r) for r in cfg.render.resolutions]:
        if d.is_dir():
            for p in d.glob(".*.tmp-*"):
                p.unlink(missing_ok=True)


# ----------------------------------------------------------------------------- the run


def _kill_hook(point: str, count: int) -> None:
    """Test hook STILLBOX_KILL_AT="<point>:<count>" (see the module docstring)."""
    if os.environ.get("STILLBOX_KILL_AT") == f"{point}:{count}":
        os.kill(os.getpid(), signal.SIGKILL)


class _RunSink:
    """Bookkeeping of one run: summary, progress bar, staging cleanup, kill hooks."""

    def __init__(self, cfg: GeneratorConfig, out: Path, summary: RunSummary, bar: Progress):
        self.cfg, self.out, self.summary, self.bar = cfg, out, summary, bar
        self.aborted: str | None = None
        self._scenes = 0
        self._frames_counted = 0  # frames of the shard in progress already shown (in-process)

    def scene_done(self, frames: int) -> None:
        self._scenes += 1
        self._frames_counted += frames
        self.bar.frames(frames)
        _kill_hook("scene", self._scenes)

    def shard_done(self, report: TaskReport) -> None:
        res, s = report.result, self.summary
        s.frames += res.frames
        s.bytes_written += res.bytes_written
        s.shards_done += 1
        s.shard_seconds += res.seconds
        if getattr(res, "renderer", None):
            provenance.save_renderer(self.out, res.renderer)
        if report.pid:
            s.worker_memory.setdefault(report.pid, []).append((report.rss_kb, report.peak_rss_kb))
        self.bar.shard(res.frames - self._frames_counted)
        self._frames_counted = 0
        _kill_hook("published", s.shards_done)

    def shard_retried(self, shard: int, why: str) -> None:
        self.summary.retries += 1
        self.summary.workers_died += why.startswith("worker process died")

    def shard_failed(self, shard: int, why: str, disk_full: bool = False) -> None:
        self.summary.failed[shard] = why
        self._frames_counted = 0
        self.bar.shard(failed=True)
        # free what the failed attempt staged (matters most when the disk is full)
        for r in self.cfg.render.resolutions:
            shutil.rmtree(self.out / STATE_DIR / "partial" / str(r) / index.shard_name(shard),
                          ignore_errors=True)
        if disk_full and self.aborted is None:
            self.aborted = f"disk full: {why}"


def run_generation(
    cfg: GeneratorConfig,
    out: str | Path,
    *,
    workers: int | None = None,
    overwrite: bool = False,
    quiet: bool = False,
    renderer_kind: str = "gl",
    executor: str = "local",
    ray_address: str | None = None,
    gpus_per_task: float = 0.0,
    space_check: bool = True,
    progress_every: float = DEFAULT_INTERVAL,
    command: str | None = None,
    ray_timeout: float = 30.0,
) -> RunSummary:
    """Generate (or resume) the dataset of ``cfg`` into ``out``. See the module docstring.

    workers: processes (local) or local Ray CPUs; None = every core, except that a small local
    run (< ``SMALL_RUN_FRAMES`` frames) stays in this process, where starting workers would cost
    more than it saves. executor: ``"local"`` or ``"ray"`` (``ray_address`` = an existing
    cluster, joined within ``ray_timeout`` seconds; ``gpus_per_task`` GPUs per shard task).
    progress_every: seconds between plain progress lines on stdout when it is not a terminal.
    command: the command line recorded in the dataset card (``<out>/README.md``, :mod:`card`)."""
    out = Path(out)
    auto_workers = workers is None
    workers = default_workers() if auto_workers else int(workers)
    bank = make_bank(cfg)
    preflight(cfg, out, bank, overwrite, space_check)
    created = [p for p in (out, out / STATE_DIR) if not p.exists()]  # by this run, if any
    (out / STATE_DIR).mkdir(parents=True, exist_ok=True)
    lock = _acquire_lock(out)
    published = False
    try:
        if overwrite:  # planned again under the lock; refused in preflight if foreign
            doomed, foreign = ownership.overwrite_plan(out, cfg.render.resolutions)
            if foreign:
                raise RunError(f"{foreign}: move it away or choose another --out")
            ownership.delete(doomed, out / STATE_DIR / "lock")
        _clean_leftovers(cfg, out)
        atomic_write_text(out / STATE_DIR / "config.json", cfg.to_json())

        # counted, never listed: the shards are drawn from `todo` as workers take them
        plan = plan_counts(cfg, out)
        todo = pending_shards(cfg, out)
        summary = RunSummary(shards_skipped=plan.complete)
        bar = Progress(plan.frames, plan.shards, plan.complete, quiet, progress_every)
        sink = _RunSink(cfg, out, summary, bar)
        t0 = time.perf_counter()
        job = ShardJob(cfg.to_json(), str(out), renderer_kind)
        if auto_workers and executor == "local" and plan.frames < SMALL_RUN_FRAMES:
            workers = 1
        try:
            execute(job, todo, sink, executor=executor, workers=workers, ray_address=ray_address,
                    gpus_per_task=gpus_per_task, ray_timeout=ray_timeout, count=plan.pending)
        finally:
            bar.close()
            published = summary.shards_done > 0
        summary.seconds = time.perf_counter() - t0
        summary.aborted = sink.aborted
        finished = set(summary.failed)
        summary.not_started = (plan.pending - summary.shards_done - len(finished)
                               if sink.aborted else 0)
        if summary.complete:
            try:
                finalize(cfg, out, summary)
                write_card(cfg, out, command)
                shutil.rmtree(out / STATE_DIR / "partial", ignore_errors=True)
            except OSError as e:
                if e.errno not in (errno.ENOSPC, errno.EDQUOT):
                    raise
                summary.aborted = f"disk full while writing the index: {e}"
        published = True
        return summary
    except BaseException:
        lock.close()
        if not published:  # e.g. a Ray cluster that cannot be joined: leave no trace
            _remove_created(created, cfg)
        raise
    finally:
        lock.close()


def _remove_created(created: list[Path], cfg: GeneratorConfig) -> None:
    """Remove what a run that published nothing created: its new run-state folder (all ours),
    then empty resolution roots and the output folder if this run made them."""
    for p in reversed(created):
        if p.name == STATE_DIR and p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        elif p.is_dir():
            for r in cfg.render.resolutions:
                try:
                    (p / str(r)).rmdir()  # only if empty: nothing of anyone's is deleted
                except OSError:
                    pass
            try:
                p.rmdir()
            except OSError:
                pass


def finalize(cfg: GeneratorConfig, out: Path, summary: RunSummary | None = None) -> None:
    """Write the split lists, then ``dataset.json`` (each atomically; dataset.json last)."""
    counts, split_lists = {}, {}
    written = 0
    for r in cfg.render.resolutions:
        at = shards_at(cfg, r)
        lists = {s: [index.shard_name(i) for i in at[s]] for s in index.SPLITS}
        for s, names in lists.items():
            atomic_write_text(out / str(r) / f"{s}.txt", index.split_list_text(names))
            written += 1
            _kill_hook("finalize", written)
        n_scenes = scene_counts(cfg)[r]
        counts[str(r)] = {
            "scenes": n_scenes,
            "shards": shard_count(cfg, r),
            "frames": n_scenes * cfg.trajectory.num_frames,
            "split_scenes": scene_splits(cfg).counts(n_scenes),
        }
        split_lists[str(r)] = lists
    info = index.dataset_info(
        config=cfg.to_dict(), counts=counts, splits=split_lists,
        environment=provenance.environment(out),
        created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
        last_run=None if summary is None
        else {"frames": summary.frames, "seconds": round(summary.seconds, 3)})
    atomic_write_text(out / index.DATASET_FILE, json.dumps(info, indent=2, sort_keys=True) + "\n")
