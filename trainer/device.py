"""Which torch device a command runs on. Whether a run uses bf16 there (the fast path) is
decided in :mod:`trainer.precision`."""

from __future__ import annotations

import torch


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``"auto"`` = CUDA (this rank's GPU, ``cuda:<local_rank>``) when present, else CPU;
    ``"cuda"`` on a rank > 0 = that rank's GPU; anything else as torch names it
    (``"cpu"``, ``"cuda:1"``).
    Raises :class:`trainer.errors.ConfigError` (one line naming ``name``) for a name torch
    does not know (``banana``) or a device this machine lacks (``cuda:99``, ``cuda`` on a CPU
    build), before anything is run on it."""
    from .errors import ConfigError

    if name == "auto":
        return torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and local_rank:
        name = f"cuda:{local_rank}"
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        raise ConfigError(f"device {name!r} is not a device name: choose auto, cpu, cuda or "
                          "cuda:N") from None
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if not count:
            why = "a CPU build" if torch.version.cuda is None else "no GPU visible"
            raise ConfigError(f"device {name!r}: no CUDA device here (torch "
                              f"{torch.__version__}, {why}): use --device cpu or auto")
        if device.index is not None and device.index >= count:
            raise ConfigError(f"device {name!r}: this machine has {count} CUDA device(s), "
                              f"cuda:0..cuda:{count - 1}")
    elif device.type != "cpu":
        backend = getattr(torch.backends, device.type, None)
        if backend is None or not getattr(backend, "is_available", lambda: False)():
            raise ConfigError(f"device {name!r} is not available here: use cpu, cuda or auto")
    return device

