"""Non-finite values: one fused check over named tensors, and the names of the bad ones.

A NaN or an infinity in a weight is never repaired by training (Adam turns a non-finite
gradient into a non-finite weight, and every later step keeps it), so the run stops at the
first one and no checkpoint ever holds one (docs/safety.md):

- :class:`trainer.step.FiniteGuard`: after every optimiser step, the gradients and the
  weights of every model in ONE fused reduction (``torch._foreach_norm``: one kernel launch
  per dtype and device, one host sync per step, no Python loop with a sync per tensor; ~7 ms
  for DepthNet's 10.3 M weights + gradients on one CPU thread, ~2 % of a 64 px step of batch
  32). On a non-finite value: :class:`trainer.errors.NonFiniteError` naming the step and the tensor.
- :func:`first_non_finite`: the same check over named tensors (a state dict, an optimiser
  state), used by :func:`trainer.checkpoint.save_checkpoint` (refuses to write) and
  :func:`trainer.checkpoint.load_checkpoint` (refuses to read).

Why a 2-norm and not a max: ``_foreach_norm`` with ``ord=inf`` measured 10x slower on the CPU.
A 2-norm can overflow to inf for a finite tensor with values above ~1e19; such a tensor is
rechecked element-wise (the slow path runs only then), so it is never reported as non-finite.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch

from .errors import NonFiniteError

__all__ = ["NonFiniteError", "all_finite", "first_non_finite"]


def _norms(tensors: Sequence[torch.Tensor]) -> torch.Tensor:
    """``(len(tensors),)`` float32 2-norms, fused (floating-point tensors only)."""
    return torch.stack([n.float() for n in torch._foreach_norm(list(tensors))])


def first_non_finite(named: Iterable[tuple[str, torch.Tensor]]) -> str | None:
    """The name of the first floating-point tensor of ``named`` that holds a NaN or an
    infinity, else None. One fused reduction when every tensor is finite (the usual case);
    integer tensors (BatchNorm's step counters) are skipped."""
    named = [(n, t.detach()) for n, t in named
             if isinstance(t, torch.Tensor) and t.is_floating_point() and t.numel()]
    if not named:
        return None
    by_device: dict[torch.device, list[tuple[str, torch.Tensor]]] = {}
    for n, t in named:
        by_device.setdefault(t.device, []).append((n, t))
    for group in by_device.values():
        norms = _norms([t for _, t in group])
        if bool(norms.isfinite().all()):
            continue
        for (n, t), ok in zip(group, norms.isfinite().tolist(), strict=True):
            if not ok and not bool(torch.isfinite(t).all()):  # not an overflow of the norm
                return n
    return None


def all_finite(tensors: Iterable[torch.Tensor]) -> bool:
    """Whether every floating-point tensor of ``tensors`` is finite (one fused check, see
    :func:`first_non_finite`)."""
    return first_non_finite((str(i), t) for i, t in enumerate(tensors)) is None
