"""Depth supervision for the unsupervised method: the paper's "D" (``--supervise-depth``).

Pretraining on synthetic scenes with exact ground truth (Pinard et al. 2018, the S rows of the
KITTI table: "D+O" = depth and orientation supervision) adds to the photometric objective the
supervised method's multi-scale loss (:func:`trainer.methods.losses.supervised_loss`, the same
code) of DepthNet's maps ζ against the target frame's GT depth expressed for the nominal
displacement: ``gt * D0 / |t_ref_tgt|`` (the real distance between the reference and target
camera centres), clipped to ``max_depth``, NaN where the GT is not finite (left out), exactly
the supervised method's targets (:func:`trainer.data.pairs.normalized_target`).
"""

from __future__ import annotations

import torch

from ..geometry import gt_relative_poses
from ..precision import fp32
from .losses import LOSS_WEIGHTS_2017, supervised_loss


@fp32
def nominal_depth_target(batch, D0: float, max_depth: float) -> torch.Tensor:
    """``(B, H, W) float32`` nominal-displacement depth of each sample's target frame.

    ``batch``: a SequenceBatch with depth loaded (``depth (B, N, 1, H, W)`` metres) and GT
    poses. Same rule as :func:`trainer.data.pairs.normalized_target`, on the device."""
    b = torch.arange(len(batch.tgt), device=batch.tgt.device)
    gt = batch.depth[b, batch.tgt, 0].float()  # (B, H, W) metres
    disp = gt_relative_poses(batch.poses.double(), batch.tgt)[b, batch.ref, :3, 3].norm(dim=-1)
    scale = (D0 / disp.clamp_min(1e-9)).float()[:, None, None]
    out = (gt * scale).clamp(0.0, max_depth)
    out = torch.where((disp > 1e-9)[:, None, None], out, torch.full_like(out, max_depth))
    return torch.where(torch.isfinite(gt), out, torch.full_like(out, float("nan")))


@fp32
def depth_supervision_loss(depths: list[torch.Tensor], batch, D0: float, max_depth: float,
                           loss: str = "log_l1") -> torch.Tensor:
    """Scalar multi-scale ``loss`` (default L1 on log depth, the supervised default) of
    DepthNet's maps ``depths`` (``(B, 1, h_s, w_s)``, finest first, nominal metres) against
    :func:`nominal_depth_target`, weights of the 2017 recipe."""
    if batch.depth.dim() != 5:
        raise ValueError("--supervise-depth needs the training windows' depth (a stillbox "
                         "dataset or stream, not footage)")
    target = nominal_depth_target(batch, D0, max_depth)
    preds = [d[:, 0] for d in depths]
    return supervised_loss(loss, preds, target, LOSS_WEIGHTS_2017[: len(preds)])
