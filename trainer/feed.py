"""How many DataLoader workers keep the trainer fed: ``fit --workers auto`` (the default).

Resolved ONCE, when a new run starts (:func:`trainer.loop.fit`), into an integer that is saved
in ``RUN/config.json``: ``--resume`` and ``fit --config RUN/config.json`` reuse that number,
so a stream's batch order (which depends on the worker count, :mod:`trainer.data.stream`)
stays reproducible. An explicit ``--workers N`` is used as given.

- A folder on disk: :data:`DISK_WORKERS` (2, the former fixed default; loading a sample from
  disk costs ~10 % of a training step, docs/training.md).
- A stream (``--data stream:PRESET``): a calibration of a few seconds, then
  :func:`choose_workers`. The calibration measures

  ``r``: CPU seconds to make one streamed training sample (render, JPEG round trip, pair or
  window making), in a worker process like the real ones (``time.process_time``, so the
  renderer's own threads count), over :data:`PROBE_SCENES` scenes after a warm-up (GL
  context, every texture of the bank, one scene: costs the first scenes of a worker pay once);
  ``s``: wall seconds per sample of the run's training step (:func:`trainer.step.train_step`,
  the loop's own) on the run's device, batch size, precision and threads, on a real streamed
  batch and on copies of the models and optimiser (the run itself is untouched, RNG included),
  after :data:`STEP_WARMUP` untimed steps;
  ``u``: cores the step keeps busy (its process CPU time over its wall time: about the torch
  threads on a CPU, about one for the Python process that drives a GPU);
  ``N``: usable cores (``os.sched_getaffinity``, divided among the ranks of this machine).

The rule (:func:`choose_workers`): the trainer consumes at most ``1/s`` samples/s, and
rendering plus training cannot together exceed ``N / (r + u s)`` samples/s on ``N`` cores;
the workers must supply the smaller of the two rates, which takes ``r * rate`` cores:
``workers = ceil(MARGIN * r * rate)``, clamped to ``[1, N - 1]`` (the training process keeps
a core). With cores to spare this is ``ceil(1.25 r / s)`` (e.g. a GPU step); where training
already fills the cores (a CPU run using every core) it is the render share of the CPU work.
:data:`MARGIN` (1.25) covers what the probe does not see: batch hand-over between processes,
the variance of scene costs and the bursts of chunked rendering.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from itertools import islice

import torch
from torch.utils.data import DataLoader, IterableDataset, default_collate

from .checkpoint import unwrap
from .data.pairs import batch_to
from .data.restarting import RestartingPasses
from .data.streaming import is_stream
from .errors import ConfigError
from .step import FiniteGuard, train_step

#: Workers for a dataset on disk (``--workers auto`` on a folder): the fixed default before.
DISK_WORKERS = 2
#: Headroom over the measured need (module docstring).
MARGIN = 1.25
#: Scenes timed by the render probe (after one untimed warm-up scene).
PROBE_SCENES = 3
#: Training steps of the calibration: untimed, then timed.
STEP_WARMUP, STEP_TIMED = 1, 2


@dataclass(frozen=True)
class FeedCosts:
    """What :func:`choose_workers` decides from (seconds per training sample, cores)."""

    render_s: float  # CPU s to make one streamed sample, in one worker process
    step_s: float  # wall s per sample of a training step
    step_cores: float  # cores the training step keeps busy (CPU time / wall time)
    cores: int  # usable cores for this training process and its workers


def choose_workers(c: FeedCosts, margin: float = MARGIN) -> int:
    """Workers that supply what the trainer can consume (module docstring), in ``[1, N-1]``
    (1 on a single core). ValueError for costs that are not positive."""
    if not (c.render_s > 0 and c.step_s > 0 and c.step_cores >= 0 and c.cores >= 1):
        raise ValueError(f"costs must be positive and cores >= 1: {c}")
    rate = min(1.0 / c.step_s, c.cores / (c.render_s + c.step_cores * c.step_s))
    want = math.ceil(margin * c.render_s * rate - 1e-9)  # 2.0000000001 is 2
    return max(1, min(want, c.cores - 1))


def explain(c: FeedCosts, workers: int, device: torch.device, margin: float = MARGIN,
            took_s: float | None = None) -> str:
    """The one line ``fit`` prints about the choice (the measured figures and the rule)."""
    need = c.render_s / c.step_s
    took = f"; measured in {took_s:.1f} s" if took_s is not None else ""
    return (f"fit: --workers auto = {workers}: a streamed sample costs "
            f"{1e3 * c.render_s:.2f} ms CPU to render, a training step "
            f"{1e3 * c.step_s:.2f} ms per sample on {device} ({c.step_cores:.1f} cores busy), "
            f"so the trainer needs {need:.2f} render cores; x{margin:g} margin, limited by "
            f"{c.cores} usable cores{took} (kept in config.json; --workers N to override)")


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity), divided among the ranks that
    torchrun started on this machine (``LOCAL_WORLD_SIZE``)."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        n = os.cpu_count() or 1
    return max(1, n // max(1, int(os.environ.get("LOCAL_WORLD_SIZE", "1"))))


# ----------------------------------------------------------------------------- measuring


class _RenderProbe(IterableDataset):
    """Runs in a worker process: yields once ``(cpu_s, timed_samples, samples)`` of a stream
    over ``1 + PROBE_SCENES`` scenes, one per chunk (see :func:`probe_render`)."""

    def __init__(self, stream, per_scene: int):
        super().__init__()
        self.stream, self.per_scene = stream, per_scene

    def __iter__(self):
        self.stream.warm_up()  # GL context, every texture of the bank
        it = iter(self.stream)
        first = list(islice(it, self.per_scene))  # warm-up scene: first draw, uploads
        t0 = time.process_time()
        timed = list(islice(it, self.per_scene * PROBE_SCENES))
        cpu = time.process_time() - t0
        self.stream.close()
        yield cpu, len(timed), first + timed


def _identity(x):
    return x


def probe_render(train) -> tuple[float, list]:
    """``(CPU s per sample, samples)`` of the training stream ``train`` (a
    :class:`trainer.data.stream.SceneStream`): its first scenes with its own transform,
    rendered in a short-lived worker process (this process never loads GL)."""
    from stillbox_gen.stream import worker_context

    from .data.stream import SceneStream

    count = getattr(train.transform, "count", None)
    per = int(count([train.cfg.trajectory.num_frames])) if count else 1
    if per < 1:
        raise ConfigError("the stream yields no training samples per scene (too few frames "
                          "for the method's window?)")
    probe = SceneStream(train.cfg, train.resolution, first_scene=train.first_scene,
                        num_scenes=1 + PROBE_SCENES, chunk_scenes=1, transform=train.transform,
                        renderer=train.renderer_kind, codec=train.codec, rank=0, world=1)
    loader = DataLoader(_RenderProbe(probe, per), batch_size=None, num_workers=1,
                        collate_fn=_identity,
                        multiprocessing_context=worker_context(train.renderer_kind))
    # one item; the worker exits with it. A probe worker that dies is replaced (said on
    # stderr); one that keeps dying fails the run in one line (trainer.data.restarting)
    ((cpu, n, samples),) = list(RestartingPasses(loader, "workers probe"))
    return cpu / n, samples


def time_step(step: Callable[[], None], device: torch.device, warmup: int = STEP_WARMUP,
              timed: int = STEP_TIMED) -> tuple[float, float]:
    """``(wall s per call, cores busy)`` of ``step`` after ``warmup`` untimed calls (CUDA is
    synchronised around the timed calls)."""
    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    for _ in range(warmup):
        step()
    sync()
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(timed):
        step()
    sync()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return wall / timed, cpu / max(wall, 1e-9)


def measure_costs(method, models: dict, cfg, train, device: torch.device,
                  make_optimizer: Callable[[dict], torch.optim.Optimizer]) -> FeedCosts:
    """:class:`FeedCosts` of a run about to train ``models`` with ``method`` on the stream
    ``train``. The step is timed on copies of the models and a fresh ``make_optimizer(copies)``
    under :func:`torch.random.fork_rng`, so the run's weights, optimiser and RNG are untouched."""
    render_s, samples = probe_render(train)
    b = cfg.train.batch_size
    batch = batch_to(default_collate([samples[i % len(samples)] for i in range(b)]), device)
    copies = {n: copy.deepcopy(unwrap(m)).train() for n, m in models.items()}
    opt = make_optimizer(copies)
    guard = FiniteGuard(copies)

    def step():
        train_step(method, copies, batch, cfg, opt, device, 0, guard)

    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        step_s, cores_busy = time_step(step, device)
    return FeedCosts(render_s, step_s / b, cores_busy, usable_cores())


def resolve_workers(cfg, method, models: dict, train, device: torch.device,
                    make_optimizer: Callable, say: Callable[[str], None] = print,
                    rank: int = 0, world: int = 1):
    """``cfg`` with ``data.workers`` None (auto) replaced by an integer (module docstring);
    an integer is kept. Under DDP rank 0 measures and every rank gets its number (the stream
    partitions itself by ``ranks x workers``: all ranks must agree)."""
    if cfg.data.workers is not None:
        return cfg
    if not is_stream(cfg.data.root):
        workers = DISK_WORKERS
    else:
        workers = None
        if rank == 0:
            t0 = time.perf_counter()
            costs = measure_costs(method, models, cfg, train, device, make_optimizer)
            workers = choose_workers(costs)
            say(explain(costs, workers, device, took_s=time.perf_counter() - t0))
        if world > 1:
            import torch.distributed as dist

            box = [workers]
            dist.broadcast_object_list(box, src=0,
                                       device=device if device.type == "cuda" else None)
            workers = int(box[0])
    return cfg.replace(data=dataclasses.replace(cfg.data, workers=int(workers)))
