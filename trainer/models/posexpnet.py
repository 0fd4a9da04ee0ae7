"""PoseExpNet (Zhou et al. 2017, as the public SfmLearner-Pytorch reimplementation builds it):
the poses of the source frames relative to the target, and optional explainability masks.

Input ``tgt: (B, 3, H, W)`` and ``srcs: (B, J, 3, H, W)`` float RGB in ``[0, 1]`` (normalised
inside the model to ``(x - 0.5) / 0.5``), concatenated on channels as ``[tgt, src_0, ...]``.
Output of :meth:`PoseExpNet.forward`: ``(masks, vec)`` with

- ``vec: (B, J, 6)`` pose vectors ``[t, rotvec]`` (:func:`trainer.geometry.pose_vec_to_mat`)
  of ``T_j_t``, target-frame points into source j (the project's convention,
  docs/unsupervised.md; the original uses Euler angles: any 3-parameter rotation works for
  small motions), translation in units the photometric loss fixes (no metric scale), × 0.01;
- ``masks``: None, or 4 explainability maps, finest first, ``(B, J, H/2^s, W/2^s)``, s = 0..3,
  in ``(0, 1)`` (sigmoid): per-pixel weights of the photometric error of each source.

Encoder: 7 stride-2 convs 16→32→64→128→256→256→256 (kernels 7, 5, then 3; the layers of
:class:`trainer.models.posenet.PoseNet`, without BatchNorm), a 1x1 conv to ``6 J``, global
average pooling. Mask decoder (``exp=True``): 5 stride-2 transposed convs 256→128→64→32→16
(4x4) from the 5th encoder level, cropped to the encoder's sizes, a 3x3 conv + sigmoid to J
maps at the 4 finest levels. Xavier init, zero biases (as the original).
"""

from __future__ import annotations

import torch
import torch.nn as nn

from .posenet import PoseNet, _conv

_UP_PLANES = (256, 128, 64, 32, 16)


def _upconv(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.ConvTranspose2d(cin, cout, 4, 2, 1), nn.ReLU(inplace=True))


class PoseExpNet(nn.Module):
    """See the module docstring; ``seq_length`` N frames, J = N - 1 sources."""

    def __init__(self, seq_length: int = 3, exp: bool = False, input_std: float = 0.5):
        super().__init__()
        if seq_length < 2:
            raise ValueError(f"PoseExpNet needs seq_length >= 2, got {seq_length}")
        self.seq_length, self.exp, self.input_std = int(seq_length), bool(exp), float(input_std)
        J = self.seq_length - 1
        cin, enc = 3 * self.seq_length, []
        for cout, k in zip(PoseNet.PLANES, PoseNet.KERNELS, strict=True):
            enc.append(_conv(cin, cout, k, bn=False))
            cin = cout
        self.encoder = nn.ModuleList(enc)
        self.pose_pred = nn.Conv2d(cin, 6 * J, 1)
        if self.exp:
            ins = (PoseNet.PLANES[4],) + _UP_PLANES[:-1]
            self.upconvs = nn.ModuleList(_upconv(i, o) for i, o in zip(ins, _UP_PLANES,
                                                                      strict=True))
            self.mask_heads = nn.ModuleList(nn.Conv2d(c, J, 3, 1, 1) for c in _UP_PLANES[1:])
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, tgt: torch.Tensor, srcs: torch.Tensor):
        """``(B, 3, H, W)``, ``(B, J, 3, H, W)`` -> ``(masks | None, vec (B, J, 6))``."""
        B, J = srcs.shape[:2]
        if J != self.seq_length - 1 or tgt.shape[1] != 3 or srcs.shape[2] != 3:
            raise ValueError(f"PoseExpNet({self.seq_length}) expects (B, 3, H, W) and "
                             f"(B, {self.seq_length - 1}, 3, H, W), got {tuple(tgt.shape)}, "
                             f"{tuple(srcs.shape)}")
        x = (torch.cat([tgt, srcs.flatten(1, 2)], dim=1) - 0.5) / self.input_std
        feats, h = [], x
        for layer in self.encoder:
            h = layer(h)
            feats.append(h)
        vec = 0.01 * self.pose_pred(h).mean(dim=(2, 3)).view(B, J, 6)
        if not self.exp:
            return None, vec
        sizes = [f.shape[-2:] for f in feats[3::-1]] + [x.shape[-2:]]  # conv4 .. conv1, input
        u, masks = feats[4], []
        for lvl, (up, size) in enumerate(zip(self.upconvs, sizes, strict=True)):
            u = up(u)[..., : size[0], : size[1]]
            if lvl >= 1:
                masks.append(torch.sigmoid(self.mask_heads[lvl - 1](u)))
        return masks[::-1], vec
