"""What a run may ask of this machine, checked before anything starts (one line, exit 2).

- ``train.threads`` (torch intra-op threads): at most the cores this process may use
  (:func:`trainer.feed.usable_cores`). More threads than cores only slow torch down, and an
  absurd count makes OpenMP try to allocate per-thread memory for each one (a config with
  ``"threads": 1000000000`` had libgomp ask for 216 GB).
- ``data.workers`` (DataLoader worker processes): at most :data:`WORKERS_PER_CORE` per usable
  core. Workers that wait on disk can usefully exceed the cores a little; 100 000 of them
  only hang the run while they spawn. The count is refused, not clamped, because a stream's
  batch order depends on it (a clamp would silently change the run).

A run saved on a larger machine and resumed on a smaller one gets the same line, naming the
flag that overrides the saved value (``--threads`` does; ``--workers`` does not for a stream,
whose batch order depends on it).
"""

from __future__ import annotations

from pathlib import Path

from .errors import ConfigError

WORKERS_PER_CORE = 4


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity), divided among local DDP ranks."""
    from .feed import usable_cores as cores

    return cores()


def check_resources(cfg, cores: int | None = None) -> None:
    """ConfigError naming the field when ``cfg`` asks for more than this machine has."""
    n = usable_cores() if cores is None else int(cores)
    t = cfg.train.threads
    if t < 0:
        raise ConfigError(f"train.threads={t!r} must be >= 0 (0 = torch's default: one per core)")
    if t > n:
        raise ConfigError(f"train.threads={t!r}: this process may use {n} core(s); give "
                          f"--threads {n} or fewer")
    w = cfg.data.workers
    if w is not None and w > WORKERS_PER_CORE * n:
        raise ConfigError(f"data.workers={w!r}: at most {WORKERS_PER_CORE} DataLoader workers "
                          f"per core, {WORKERS_PER_CORE * n} on the {n} core(s) here")


def check_writable(path: str | Path, flag: str = "--out") -> None:
    """ConfigError when the folder ``path`` cannot be created or written (a read-only
    filesystem included), before any work is done."""
    from stillbox_gen.dataset.writer import output_dir_problem

    problem = output_dir_problem(Path(path))  # access() answers EROFS on a read-only mount
    if problem:
        raise ConfigError(f"{flag}: {problem}")
