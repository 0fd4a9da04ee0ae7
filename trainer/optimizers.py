"""The optimisers ``fit --optimizer`` names (docs/speedrun.md).

``adam`` / ``adamw`` (torch's, fused where this torch supports it) and ``sgd`` (momentum,
dampening, Nesterov) come from torch. Two candidates of the speed-run screen are kept here,
because torch has no Lion and its ``torch.optim.Muon`` takes 2-D parameters only:

- :class:`Lion` (Chen et al. 2023, "Symbolic Discovery of Optimization Algorithms"): the sign
  of an interpolation of momentum and gradient, decoupled weight decay.
- :class:`ConvMuon`: Muon (Jordan et al. 2024) for every weight with 2 or more dimensions,
  a conv kernel ``(out, in, kh, kw)`` seen as the matrix ``(out, in * kh * kw)``: Nesterov
  momentum, then the update orthogonalised by a Newton-Schulz iteration, scaled so that its
  RMS matches AdamW's (Moonshot's rule, ``0.2 * sqrt(max(rows, cols))``, torch's
  ``adjust_lr_fn="match_rms_adamw"``) so that one learning rate serves both kinds. Biases and
  BatchNorm parameters (1-D) take AdamW steps. On a 2-D weight the update is torch's Muon's
  (tested against ``torch.optim.Muon``).

Every parameter tensor is float32 (the trainer keeps master weights in fp32).
"""

from __future__ import annotations

import math

import torch

# Keller Jordan's quintic Newton-Schulz coefficients (torch.optim.Muon's defaults).
NS_COEFFICIENTS = (3.4445, -4.7750, 2.0315)
NS_STEPS = 5
NS_EPS = 1e-7


def build_optimizer(params, cfg, device: torch.device) -> torch.optim.Optimizer:
    """The optimiser ``cfg.optimizer`` names (a :class:`trainer.config.OptimConfig`).

    ``params``: parameters, or param groups (:func:`trainer.finetune.param_groups`); frozen
    parameters are left out. Adam / AdamW are fused where this torch supports it (1.6x
    faster on CPU at 64 px)."""
    params = [p for p in params if isinstance(p, dict) or p.requires_grad]
    if cfg.optimizer == "sgd":
        return torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum,
                               dampening=cfg.dampening, nesterov=cfg.nesterov,
                               weight_decay=cfg.weight_decay)
    if cfg.optimizer == "lion":
        return Lion(params, lr=cfg.lr, betas=tuple(cfg.betas), weight_decay=cfg.weight_decay)
    if cfg.optimizer == "muon":
        return ConvMuon(params, lr=cfg.lr, momentum=cfg.momentum, betas=tuple(cfg.betas),
                        weight_decay=cfg.weight_decay)
    kind = torch.optim.AdamW if cfg.optimizer == "adamw" else torch.optim.Adam
    kw = dict(lr=cfg.lr, betas=tuple(cfg.betas), weight_decay=cfg.weight_decay)
    try:
        return kind(params, fused=True, **kw)
    except (RuntimeError, TypeError, ValueError):
        return kind(params, **kw)


class Lion(torch.optim.Optimizer):
    """Lion: ``u = sign(b1 m + (1 - b1) g)``; ``p <- p - lr (u + wd p)``;
    ``m <- b2 m + (1 - b2) g``. Its steps have unit size per element, so its learning rate is
    3-10x below AdamW's (the paper's advice)."""

    def __init__(self, params, lr: float = 1e-4, betas=(0.9, 0.99), weight_decay: float = 0.0):
        super().__init__(params, dict(lr=lr, betas=tuple(betas), weight_decay=weight_decay))

    @torch.no_grad()
    def step(self, closure=None):
        loss = None if closure is None else closure()
        for group in self.param_groups:
            b1, b2 = group["betas"]
            params = [p for p in group["params"] if p.grad is not None]
            if not params:
                continue
            grads = [p.grad for p in params]
            moms = [self.state[p].setdefault("exp_avg", torch.zeros_like(p)) for p in params]
            # foreach ops, one call per operation over all tensors: with a loop of per-tensor
            # ops a whole training step cost 1.18x Adam's, with these 0.93x (one run each,
            # bench/speedrun_cost.py, 64 px, batch 32)
            if group["weight_decay"]:
                torch._foreach_mul_(params, 1 - group["lr"] * group["weight_decay"])
            updates = torch._foreach_mul(moms, b1)
            torch._foreach_add_(updates, grads, alpha=1 - b1)
            torch._foreach_sign_(updates)
            torch._foreach_add_(params, updates, alpha=-group["lr"])
            torch._foreach_mul_(moms, b2)
            torch._foreach_add_(moms, grads, alpha=1 - b2)
        return loss


def orthogonalize(g: torch.Tensor, steps: int = NS_STEPS, eps: float = NS_EPS) -> torch.Tensor:
    """The Newton-Schulz approximation of ``U V^T`` for ``g = U S V^T``: ``(rows, cols)``
    float32 in, same shape out (singular values pushed towards ~1, not exactly 1)."""
    a, b, c = NS_COEFFICIENTS
    x = g.float()
    transposed = x.size(0) > x.size(1)
    if transposed:  # iterate on the wide orientation: the Gram matrix is the smaller one
        x = x.T
    x = x / x.norm().clamp(min=eps)
    for _ in range(steps):
        gram = x @ x.T
        x = a * x + (b * gram + c * gram @ gram) @ x
    return x.T if transposed else x


class ConvMuon(torch.optim.Optimizer):
    """Muon on every parameter with ``ndim >= 2`` (flattened to ``(shape[0], -1)``), AdamW
    (bias-corrected, decoupled weight decay) on the others; one learning rate for both."""

    def __init__(self, params, lr: float = 1e-3, momentum: float = 0.95, betas=(0.9, 0.999),
                 weight_decay: float = 0.0, eps: float = 1e-8):
        super().__init__(params, dict(lr=lr, momentum=momentum, betas=tuple(betas),
                                      weight_decay=weight_decay, eps=eps))

    @torch.no_grad()
    def step(self, closure=None):
        loss = None if closure is None else closure()
        for group in self.param_groups:
            lr, wd = group["lr"], group["weight_decay"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                if wd:
                    p.mul_(1 - lr * wd)
                if p.ndim >= 2:
                    self._muon(p, lr, group["momentum"])
                else:
                    self._adamw(p, lr, group["betas"], group["eps"])
        return loss

    def _muon(self, p: torch.Tensor, lr: float, momentum: float) -> None:
        buf = self.state[p].setdefault("momentum_buffer", torch.zeros_like(p))
        buf.lerp_(p.grad, 1 - momentum)
        nesterov = p.grad.lerp(buf, momentum)
        matrix = nesterov.reshape(p.shape[0], -1)
        rows, cols = matrix.shape
        scale = 0.2 * math.sqrt(max(rows, cols))
        p.add_(orthogonalize(matrix).reshape(p.shape), alpha=-lr * scale)

    def _adamw(self, p: torch.Tensor, lr: float, betas, eps: float) -> None:
        state = self.state[p]
        if not state:
            state.update(step=0, exp_avg=torch.zeros_like(p), exp_avg_sq=torch.zeros_like(p))
        state["step"] += 1
        b1, b2 = betas
        state["exp_avg"].lerp_(p.grad, 1 - b1)
        state["exp_avg_sq"].mul_(b2).addcmul_(p.grad, p.grad, value=1 - b2)
        k = state["step"]
        denom = (state["exp_avg_sq"] / (1 - b2 ** k)).sqrt_().add_(eps)
        p.addcdiv_(state["exp_avg"], denom, value=-lr / (1 - b1 ** k))
