"""What evaluation gets from a checkpoint whose depth network is a DepthNet (the supervised and
unsupervised methods): the window predictor and the pair callable of
:class:`trainer.methods.EvalModels`, written once for both.

Windows are :class:`trainer.data.sequences.SequenceBatch` on the device; ``ref (B,) int64``
the reference positions; the target is ``batch.tgt``. DepthNet's output is depth for the
nominal displacement D0 between its two inputs (``output_displacement = D0``).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn as nn

from .. import geometry as G
from ..data.pairs import images_to_float
from ..geometry import gt_relative_poses
from . import DepthPrediction

#: the modes :func:`depthnet_predictor` answers without a pose network
DEPTHNET_MODES = ("unstabilized", "gt_stabilized")


def depthnet_predictor(depthnet: nn.Module, nominal: float,
                       posenet_depth: Callable[..., DepthPrediction] | None = None):
    """``predict(batch, ref, mode) -> DepthPrediction`` for a DepthNet:

    - ``unstabilized``: ``DepthNet(I_r, I_t)``;
    - ``gt_stabilized``: ``DepthNet(I_r(K R_r_t K^-1 p), I_t)`` with the GT rotation
      ``R_r_t`` of ``inv(T_w_r) T_w_t`` (:func:`trainer.geometry.rotation_warp`);
    - ``posenet_stabilized``: ``posenet_depth(batch, ref)`` (the method's own pose network
      stabilising the reference), when given.

    ``nominal``: D0 in metres (the output's ``output_displacement``)."""

    @torch.no_grad()
    def predict(batch, ref: torch.Tensor, mode: str) -> DepthPrediction:
        if mode == "posenet_stabilized" and posenet_depth is not None:
            return posenet_depth(batch, ref)
        if mode not in DEPTHNET_MODES:
            have = DEPTHNET_MODES + (("posenet_stabilized",) if posenet_depth else ())
            raise ValueError(f"mode {mode!r}: this checkpoint answers {have}")
        imgs = images_to_float(batch.imgs)
        b = torch.arange(imgs.shape[0], device=imgs.device)
        src = imgs[b, ref]
        if mode == "gt_stabilized":
            T_gt = gt_relative_poses(batch.poses.double(), batch.tgt)  # (B, N, 4, 4) T_i_t
            src, _ = G.rotation_warp(src, T_gt[b, ref, :3, :3].float(), batch.K.float())
        out = depthnet.predict(torch.cat([src, imgs[b, batch.tgt]], dim=1)).float()
        return DepthPrediction(out, float(nominal))

    return predict
