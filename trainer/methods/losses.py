"""Supervised DepthNet losses: multi-scale L1 on log depth (default), the same plus a
scale-invariant term, and the 2017 L1 in metres.

Why two: L1 in metres weights a pixel by its depth, so near pixels (where Abs Rel lives) get
almost no say; predicting ~0 for a 0.6 m target costs as much as a 0.6 m slip at 40 m. On our
generated scenes, 3000 steps of L1 cut MAE by 20 % but left Abs Rel where it started
(docs/training.md). L1 on log depth weights every pixel by its *relative* error, and through
ELU+1 (``log(elu(x) + 1) = x`` for ``x < 0``) it keeps a unit gradient where the metre L1 has
almost none.

Invalid ground truth: target pixels that are NaN (the data module turns NaN/inf depth into NaN)
are left out everywhere: area downsampling averages only the valid pixels of each cell (a
cell with none is NaN), and both losses average over valid pixels only. With no invalid pixel
the targets are exactly those of plain area averaging.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from ..precision import fp32

#: Multi-scale L1 weights of the 2017 recipe, finest (1/4) to coarsest (1/64).
LOSS_WEIGHTS_2017 = (0.32, 0.08, 0.02, 0.01, 0.005)
LOG_EPS = 1e-4  # metres: floor under predictions before the log (keeps it finite)


@fp32
def area_downsample(target: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``(B, H, W)`` -> ``(B, h, w)`` by area averaging (adaptive average pooling) of the
    finite pixels; NaN where a cell has none (see the module docstring)."""
    valid = torch.isfinite(target)
    num = F.adaptive_avg_pool2d(torch.where(valid, target, 0.0)[:, None], size)[:, 0]
    den = F.adaptive_avg_pool2d(valid[:, None].to(target.dtype), size)[:, 0]
    return num / den  # den is exactly 1 where every pixel is valid


def _multiscale(preds: Sequence[torch.Tensor], target: torch.Tensor,
                weights: Sequence[float], scale_loss) -> torch.Tensor:
    """``sum_s w_s * scale_loss(pred_s, area_downsample(target))`` in float32."""
    if len(preds) != len(weights):
        raise ValueError(f"{len(preds)} predictions but {len(weights)} weights")
    target = target.float()
    total = target.new_zeros(())
    for p, w in zip(preds, weights, strict=True):
        total = total + w * scale_loss(p.float(), area_downsample(target, tuple(p.shape[-2:])))
    return total


def _l1(p: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    valid = torch.isfinite(t)
    diff = torch.where(valid, p - torch.nan_to_num(t), torch.zeros_like(p)).abs()
    return diff.sum() / valid.sum().clamp_min(1)


def _log_l1(p: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    valid = t > 0
    if not bool(valid.any()):
        return t.new_zeros(())
    return (p.clamp_min(LOG_EPS).log() - t.clamp_min(LOG_EPS).log()).abs()[valid].mean()


@fp32
def multiscale_l1(preds: Sequence[torch.Tensor], target: torch.Tensor,
                  weights: Sequence[float] = LOSS_WEIGHTS_2017) -> torch.Tensor:
    """``sum_s w_s * mean |pred_s - area_downsample(target)|``.

    preds: DepthNet's list, finest first, each ``(B, h_s, w_s)``; target ``(B, H, W)`` float32
    nominal-displacement depth in metres. Computed in float32 even under bf16 autocast.
    Returns a scalar tensor.
    """
    return _multiscale(preds, target, weights, _l1)


@fp32
def multiscale_log_l1(preds: Sequence[torch.Tensor], target: torch.Tensor,
                      weights: Sequence[float] = LOSS_WEIGHTS_2017) -> torch.Tensor:
    """``sum_s w_s * mean |log max(pred_s, eps) - log area_downsample(target)|`` over pixels
    whose downsampled target is > 0.

    Same shapes and units as :func:`multiscale_l1`; targets are area-downsampled in metres
    *before* the log (the same targets as the L1 loss). Float32; returns a scalar tensor.
    """
    return _multiscale(preds, target, weights, _log_l1)


#: weight of the scale-invariant term of ``log_l1_si`` (docs/speedrun.md screens it)
SI_WEIGHT = 0.5


def _log_l1_si(p: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``mean |e| + SI_WEIGHT * mean_b std_b(e)`` with ``e = log p - log t`` over the valid
    pixels (``t > 0``) of each image ``b``: the log L1 plus the spread of each image's log
    error around its own mean, the part of the error that no scale factor can remove
    (Eigen et al. 2014's scale-invariant error, as a standard deviation so it is in the log
    L1's units). Images with fewer than 2 valid pixels add no spread."""
    valid = t > 0
    if not bool(valid.any()):
        return t.new_zeros(())
    e = torch.where(valid, p.clamp_min(LOG_EPS).log() - t.clamp_min(LOG_EPS).log(),
                    torch.zeros_like(p))
    n = valid.flatten(1).sum(1).to(e.dtype)  # (B,) valid pixels per image
    mean = e.flatten(1).sum(1) / n.clamp_min(1)
    var = (torch.where(valid, e - mean[:, None, None], torch.zeros_like(e)) ** 2
           ).flatten(1).sum(1) / (n - 1).clamp_min(1)
    spread = torch.where(n > 1, (var + 1e-12).sqrt(), torch.zeros_like(var))
    return e.abs()[valid].mean() + SI_WEIGHT * spread.mean()


def multiscale_log_l1_si(preds: Sequence[torch.Tensor], target: torch.Tensor,
                         weights: Sequence[float] = LOSS_WEIGHTS_2017) -> torch.Tensor:
    """:func:`multiscale_log_l1` plus, per scale, the scale-invariant term of
    :func:`_log_l1_si`. Same shapes and units; float32; a scalar tensor."""
    return _multiscale(preds, target, weights, _log_l1_si)


_LOSSES = {"l1": multiscale_l1, "log_l1": multiscale_log_l1, "log_l1_si": multiscale_log_l1_si}
SUPERVISED_LOSSES = tuple(_LOSSES)


@fp32
def supervised_loss(name: str, preds: Sequence[torch.Tensor], target: torch.Tensor,
                    weights: Sequence[float] = LOSS_WEIGHTS_2017) -> torch.Tensor:
    """The multi-scale loss called ``name`` (one of :data:`SUPERVISED_LOSSES`)."""
    if name not in _LOSSES:
        raise ValueError(f"unknown loss {name!r}: choose from {', '.join(SUPERVISED_LOSSES)}")
    return _LOSSES[name](preds, target, weights)
