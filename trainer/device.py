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
    (``"cpu"``, ``"cuda:1"``)."""
    if name == "auto":
        return torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and local_rank:
        return torch.device(f"cuda:{local_rank}")
    return torch.device(name)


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
