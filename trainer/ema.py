"""Weight EMA (``--ema-decay D``): an exponential moving average of every model's weights, the
weights that validation, ``best.pt``, ``last.pt``'s ``models``, ``eval`` and ``infer`` use.

After each optimiser step ``k`` (1-based), every floating-point parameter and buffer (BatchNorm
running statistics included) becomes ``ema = d_k ema + (1 - d_k) w`` with the warm-up decay
``d_k = min(D, (1 + k) / (10 + k))``, so the average does not drag the random init along for
thousands of steps; integer buffers (``num_batches_tracked``) are copied. The averaged models
are copies of the bare (unwrapped) models, on the same device, kept in eval mode.

Checkpoints (trainer.checkpoint): with EMA on, ``models`` holds the EMA weights (what every
reader of a checkpoint uses, with no EMA knowledge needed) and ``last.pt``'s
``extra["raw_models"]`` the weights being trained, for ``--resume``.
"""

from __future__ import annotations

import copy

import torch
import torch.nn as nn

from .checkpoint import unwrap


class WeightEMA:
    """EMA copies of ``models`` (``{name: nn.Module}``, possibly DDP-wrapped) with decay
    ``decay`` in (0, 1)."""

    def __init__(self, models: dict[str, nn.Module], decay: float):
        if not 0.0 < decay < 1.0:
            raise ValueError(f"EMA decay {decay!r} must be in (0, 1)")
        self.decay = float(decay)
        self.models = {n: copy.deepcopy(unwrap(m)).eval().requires_grad_(False)
                       for n, m in models.items()}
        self._pairs: tuple[list, list, list, list] | None = None

    def decay_at(self, step: int) -> float:
        """The decay used after optimiser step ``step`` (1-based): the warm-up rule."""
        return min(self.decay, (1.0 + step) / (10.0 + step))

    @torch.no_grad()
    def update(self, models: dict[str, nn.Module], step: int) -> None:
        """Average the current weights of ``models`` into the EMA (after optimiser step
        ``step``)."""
        if self._pairs is None:  # tensor lists built once: the update is one fused lerp
            self._pairs = ([], [], [], [])
            for name, model in models.items():
                src, dst = unwrap(model).state_dict(), self.models[name].state_dict()
                for k, v in dst.items():
                    i = 0 if v.is_floating_point() else 2
                    self._pairs[i].append(v)
                    self._pairs[i + 1].append(src[k])
        ema_f, raw_f, ema_i, raw_i = self._pairs
        if ema_f:
            torch._foreach_lerp_(ema_f, raw_f, 1.0 - self.decay_at(step))
        for e, r in zip(ema_i, raw_i, strict=True):
            e.copy_(r)

    def load_state_dicts(self, state: dict[str, dict[str, torch.Tensor]]) -> None:
        """Set the EMA weights from ``{name: state_dict}`` (a checkpoint's ``models``)."""
        for name, sd in state.items():
            if name in self.models:
                self.models[name].load_state_dict(sd, strict=True)
