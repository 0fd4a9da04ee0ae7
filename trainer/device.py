"""Which torch device a command runs on, and whether the fast path (bf16 + channels_last) is on.

The fast path is as accurate as fp32 (the learning check, docs/training.md) but only faster
where the hardware computes bf16 natively: measured on this project's 2-core CPU (AVX-512F
without AVX512_BF16; 64 px, batch 32, one thread, interleaved) it ran at 0.53x the fp32 step
(bf16 alone 0.52x, channels_last alone 0.85x), while earlier runs on the project's machines
recorded 1.55x / 2.5x at 64 / 128 px. So "auto" (a ``None`` in the config) decides per
machine: on for a CUDA device that supports bf16 and for a CPU that advertises native bf16
(``avx512_bf16`` or ``amx_bf16`` in /proc/cpuinfo), off elsewhere."""

from __future__ import annotations

import dataclasses
from functools import lru_cache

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


@lru_cache(maxsize=1)
def cpu_has_native_bf16() -> bool:
    """True if /proc/cpuinfo lists ``avx512_bf16`` or ``amx_bf16`` (False where unreadable)."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((ln for ln in f if ln.startswith("flags")), "").split()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


def fast_path_default(device: torch.device) -> bool:
    """Whether bf16 + channels_last is faster than fp32 on ``device`` (module docstring)."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    return device.type == "cpu" and cpu_has_native_bf16()


def resolve_fast_path(train, device: torch.device):
    """``train`` (a ``TrainConfig``) with ``bf16`` / ``channels_last`` left at None (auto)
    replaced by :func:`fast_path_default`; explicit values are kept."""
    auto = fast_path_default(device)
    return dataclasses.replace(train, **{k: auto for k in ("bf16", "channels_last")
                                         if getattr(train, k) is None})
