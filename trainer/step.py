"""One training step, written once: what ``fit`` runs (:mod:`trainer.loop`), what
``--workers auto`` times (:mod:`trainer.feed`) and what the benchmarks measure
(``bench/bench_train.py``, ``bench/bench_vs_original.py``).

A step: forward and loss under the run's precision (:func:`trainer.precision.autocast`: bf16
autocast when ``cfg.train.bf16``; the method keeps its losses and pose maths in fp32 with
:func:`trainer.precision.fp32`), backward, DepthNet's gradients dropped during
``--warmup-posenet``, the global gradient norm clipped with ``--grad-clip``, the optimiser step,
then the non-finite guard (:class:`FiniteGuard`: one fused check of every
gradient and weight; :class:`trainer.errors.NonFiniteError` on a NaN or inf).
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn as nn

from .checkpoint import unwrap
from .errors import NonFiniteError
from .finetune import drop_frozen_grads
from .finite import first_non_finite
from .precision import autocast


def train_step(method, models: dict[str, nn.Module], batch: Any, cfg, optimizer,
               device: torch.device, step: int = 0,
               guard: FiniteGuard | None = None) -> tuple[torch.Tensor, dict[str, Any]]:
    """Take optimiser step number ``step`` (0-based: the steps taken before it) of ``method``
    on ``batch`` (on ``device``). Returns ``(loss, logs)`` as ``method.training_step`` gave
    them (a float32 scalar tensor, scalar tensors: nothing is synchronised here but the
    guard's one check). ``guard``: checked after the step (NonFiniteError names step
    ``step + 1``, the count checkpoints use); None skips the check."""
    with autocast(cfg.train, device):
        loss, logs = method.training_step(models, batch, cfg)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    drop_frozen_grads(models, step, cfg.optim)
    if cfg.optim.grad_clip > 0:
        params = [p for m in models.values() for p in m.parameters()]
        torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip)
    optimizer.step()
    if guard is not None:
        guard.check(step + 1)
    return loss, logs


class FiniteGuard:
    """Checks the gradients and weights of ``models`` (``{name: module}``, wrapped or not)
    after an optimiser step. Names are ``<model>.<parameter>`` (``posenet.encoder.6.0.weight``),
    without DDP / torch.compile prefixes."""

    def __init__(self, models: dict[str, nn.Module]):
        self.named = [(f"{m}.{k}", p) for m, mod in models.items()
                      for k, p in unwrap(mod).named_parameters()]

    def check(self, step: int) -> None:
        """NonFiniteError ``"step N: the gradient of X is nan"`` (or ``"the weight of X"``)
        when a gradient or weight is not finite; ``step``: the 1-based count of optimiser steps
        taken, as checkpoints count them. A gradient is named before a weight: it is where the
        non-finite value came from."""
        grads = [(n, p.grad) for n, p in self.named if p.grad is not None]
        if first_non_finite(grads + self.named) is None:
            return
        bad, what, tensors = first_non_finite(grads), "gradient", dict(grads)
        if bad is None:
            bad, what, tensors = first_non_finite(self.named), "weight", dict(self.named)
        tensor = tensors[bad]
        kind = "nan" if bool(torch.isnan(tensor).any()) else "inf"
        raise NonFiniteError(f"step {step}: the {what} of {bad} is {kind}")
