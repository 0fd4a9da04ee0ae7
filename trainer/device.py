"""Which torch device a command runs on. Whether a run uses bf16 there (the fast path) is
decided in :mod:`trainer.precision`."""

from __future__ import annotations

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
