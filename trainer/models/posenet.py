"""PoseNet (Zhou et al. 2017, as used by Pinard et al. 2018): ego-motion of an N-frame sequence.

Input ``imgs: (B, N, 3, H, W)`` float, RGB in ``[0, 1]`` (normalised inside the model to
``(x - 0.5) / input_std``), frames in temporal order. Output ``(B, N, 6)`` pose vectors
``[t, rotvec]`` (see :func:`trainer.geometry.pose_vec_to_mat`), one per frame, with the LAST
frame the anchor ``a`` whose vector is exactly zero (identity). Convention (docs/unsupervised.md):
``pose_vec_to_mat(out[:, i]) = T_i_a``, the transform mapping anchor-frame points into frame i;
relative to a target t, ``T_i_t = T_i_a @ inv(T_t_a)`` (:func:`relative_to_target`).

With ``rotation=False`` the net predicts translations only (orientation supervision: the
rotation comes from ground truth / an IMU); the rotation part of the output is then zero.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from .. import geometry as G
from ..precision import fp32


def _conv(cin: int, cout: int, k: int, bn: bool) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, k, stride=2, padding=(k - 1) // 2,
                                         bias=not bn)]
    if bn:
        layers.append(nn.BatchNorm2d(cout))
    layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class PoseNet(nn.Module):
    """7 stride-2 convs 16→32→64→128→256→256→256 (kernels 7, 5, then 3), a 1x1 conv to
    ``6 (N-1)`` (or ``3 (N-1)`` without rotation), global average pooling, ×0.1."""

    PLANES = (16, 32, 64, 128, 256, 256, 256)
    KERNELS = (7, 5, 3, 3, 3, 3, 3)

    def __init__(self, seq_length: int = 3, *, rotation: bool = True, batch_norm: bool = False,
                 input_std: float = 0.5):
        super().__init__()
        if seq_length < 2:
            raise ValueError(f"PoseNet needs seq_length >= 2, got {seq_length}")
        self.seq_length = int(seq_length)
        self.rotation = bool(rotation)
        self.input_std = float(input_std)
        layers, cin = [], 3 * self.seq_length
        for cout, k in zip(self.PLANES, self.KERNELS, strict=True):
            layers.append(_conv(cin, cout, k, batch_norm))
            cin = cout
        self.encoder = nn.Sequential(*layers)
        self.dof = 6 if self.rotation else 3
        self.pose_pred = nn.Conv2d(cin, self.dof * (self.seq_length - 1), 1)
        # He init keeps ReLU activations O(1) through the 7 layers (Xavier shrank them ~70x
        # at 64 px, which left the pose head nearly frozen); the head itself stays Xavier.
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                if m is self.pose_pred:
                    nn.init.xavier_uniform_(m.weight)
                else:
                    nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def forward(self, imgs: torch.Tensor) -> torch.Tensor:
        """``(B, N, 3, H, W)`` in [0, 1] -> ``(B, N, 6)``; ``out[:, -1] == 0`` (the anchor)."""
        B, N, C, H, W = imgs.shape
        if N != self.seq_length or C != 3:
            raise ValueError(f"PoseNet({self.seq_length}) expects (B, {self.seq_length}, 3, H, W),"
                             f" got {tuple(imgs.shape)}")
        x = (imgs.reshape(B, N * C, H, W) - 0.5) / self.input_std
        p = self.pose_pred(self.encoder(x)).mean(dim=(2, 3))  # (B, dof*(N-1))
        p = 0.1 * p.reshape(B, N - 1, self.dof)
        if not self.rotation:
            p = torch.cat([p, torch.zeros_like(p)], dim=-1)
        return torch.cat([p, torch.zeros_like(p[:, :1])], dim=1)


@fp32
def relative_to_target(T_i_a: torch.Tensor, tgt: torch.Tensor) -> torch.Tensor:
    """Compensate anchor-relative poses to the target: ``T_i_a (B, N, 4, 4)``, ``tgt (B,)`` long
    -> ``T_i_t = T_i_a @ inv(T_t_a)`` ``(B, N, 4, 4)`` (identity at ``i = t``)."""
    b = torch.arange(T_i_a.shape[0], device=T_i_a.device)
    T_t_a = T_i_a[b, tgt]  # (B, 4, 4)
    return T_i_a @ G.invert_transform(T_t_a)[:, None]


@fp32
def pose_matrices(vec: torch.Tensor) -> torch.Tensor:
    """``(B, N, 6)`` pose vectors -> ``(B, N, 4, 4)`` (:func:`geometry.pose_vec_to_mat`)."""
    B, N, _ = vec.shape
    return G.pose_vec_to_mat(vec.reshape(B * N, 6)).reshape(B, N, 4, 4)
