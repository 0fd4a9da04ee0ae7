"""The unsupervised loss evaluated at chosen depth maps with ground-truth poses.

A diagnostic for the loss weights (λ, γ, α) and the frame spacing: for the method to learn
depth, the loss with GT pose must be lowest at the GT depth, not at a blurred, constant, scaled
or infinitely far one. :func:`depth_candidates` builds those maps, :func:`loss_at_depth`
evaluates the training loss of :mod:`trainer.methods.unsupervised` on them
(``bench/unsup_landscape.py`` prints the table; docs/unsupervised.md has the measured one).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..data.pairs import images_to_float
from ..data.sequences import SequenceBatch
from .unsupervised import (
    Forward,
    UnsupervisedOptions,
    gt_relative_poses,
    normalize_translations,
    other_positions,
    reconstruction_losses,
)


def gt_nominal_depth(batch: SequenceBatch, D0: float) -> torch.Tensor:
    """``(B, H, W)`` float32: the target's GT depth in nominal-displacement units
    (``depth · D0 / |t_ref_tgt|``), i.e. what DepthNet should output for this sample."""
    b = torch.arange(len(batch.tgt))
    T = gt_relative_poses(batch.poses.float(), batch.tgt)
    disp = T[b, batch.ref, :3, 3].norm(dim=-1)
    return batch.depth[b, batch.tgt, 0].float() * (D0 / disp)[:, None, None]


def depth_candidates(gt: torch.Tensor, far: float = 100.0) -> dict[str, torch.Tensor]:
    """Named ``(B, H, W)`` maps built from ``gt (B, H, W)``: itself, 8x8-block blurred, each
    image's median everywhere, halved, doubled, and ``far`` everywhere."""
    blur = F.interpolate(F.avg_pool2d(gt[:, None], 8), gt.shape[-2:], mode="bilinear",
                         align_corners=False)[:, 0]
    med = gt.flatten(1).median(dim=1).values[:, None, None].expand_as(gt)
    return {"gt": gt, "blur8": blur, "constant": med, "gt_x0.5": gt * 0.5, "gt_x2": gt * 2.0,
            "far": torch.full_like(gt, far)}


@torch.no_grad()
def loss_at_depth(batch: SequenceBatch, depth: torch.Tensor, o: UnsupervisedOptions,
                  D0: float) -> dict[str, float]:
    """The training loss ``Σ_s 2^-s (L_p + λ L_g)`` (no rotation term) for DepthNet output
    ``depth (B, H, W)`` (nominal units), GT poses (translations normalised as in training) and
    the batch's target / reference. The DepthNet scales are area-downsampled from ``depth`` at
    1/4 … 1/64 as the network's would be. Returns ``total``, ``photo`` and ``smooth`` (finest
    scale) as floats."""
    imgs = images_to_float(batch.imgs)
    B, N, _, H, W = imgs.shape
    b = torch.arange(B)
    T = gt_relative_poses(batch.poses.float(), batch.tgt)
    depths = [F.adaptive_avg_pool2d(depth[:, None].float(), (max(1, H // 2 ** (s + 2)),
                                                             max(1, W // 2 ** (s + 2))))
              for s in range(5)]
    f = Forward(T, normalize_translations(T, batch.ref, D0, o.norm_eps), depths,
                imgs[b, batch.ref], imgs[b, batch.tgt], other_positions(batch.tgt, N),
                imgs.new_zeros(()), imgs.new_zeros(()))
    total, photos, smooths = reconstruction_losses(f, imgs, batch.K.float(), o)
    return {"total": float(total), "photo": float(photos[0]), "smooth": float(smooths[0])}
