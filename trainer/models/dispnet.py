"""DispNetS (Zhou et al. 2017, "Unsupervised learning of depth and ego-motion from video", as
the public SfmLearner-Pytorch reimplementation builds it): depth of ONE frame, up to scale.

Input ``x: (B, 3, H, W) float32`` RGB in ``[0, 1]`` (normalised inside the model to
``(x - 0.5) / 0.5``). Output of :meth:`DispNet.forward`: a list of 4 disparity maps, finest
first, ``(B, 1, H, W), (B, 1, H/2, W/2), (B, 1, H/4, W/4), (B, 1, H/8, W/8)`` float32, bounded:
``disp = alpha * sigmoid(.) + beta`` (alpha = 10, beta = 0.01, so ``disp`` in
``(0.01, 10.01)`` and ``depth = 1 / disp`` in ``(0.0999, 100)``). The depth has no metric
scale (a monocular network): scale it by the ground truth's median, or by the ratio of the
real displacement to its pose network's (:mod:`trainer.methods.sfmlearner`).
:meth:`DispNet.predict` gives the depth of the finest map, ``(B, H, W)``.

Architecture: 7 encoder levels, each a stride-2 conv then a stride-1 conv (ReLU), planes
32, 64, 128, 256, 512, 512, 512, kernels 7, 5, then 3; 7 decoder levels of a stride-2
transposed conv (3x3) and a 3x3 conv over the concatenation with the encoder's skip (and the
upsampled coarser disparity at the 4 finest levels); Xavier init, zero biases. Sizes need not
be multiples of 128 (decoder maps are cropped to the skips'); at 64 px the deepest levels are
1x1.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

_PLANES = (32, 64, 128, 256, 512, 512, 512)
_KERNELS = (7, 5, 3, 3, 3, 3, 3)
_UP_PLANES = (512, 512, 256, 128, 64, 32, 16)


def _down(cin: int, cout: int, k: int) -> nn.Sequential:
    p = (k - 1) // 2
    return nn.Sequential(nn.Conv2d(cin, cout, k, 2, p), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, k, 1, p), nn.ReLU(inplace=True))


def _conv(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, 1, 1), nn.ReLU(inplace=True))


def _up(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.ConvTranspose2d(cin, cout, 3, 2, 1, output_padding=1),
                         nn.ReLU(inplace=True))


def _crop(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return x[..., : like.shape[-2], : like.shape[-1]]


class DispNet(nn.Module):
    """Single-frame disparity network (see the module docstring); ~33 M parameters."""

    def __init__(self, alpha: float = 10.0, beta: float = 0.01, input_std: float = 0.5):
        super().__init__()
        self.alpha, self.beta, self.input_std = float(alpha), float(beta), float(input_std)
        cins = (3,) + _PLANES[:-1]
        self.encoder = nn.ModuleList(_down(i, o, k) for i, o, k in zip(cins, _PLANES, _KERNELS,
                                                                       strict=True))
        ups, iconvs = [], []
        cin = _PLANES[-1]
        skips = _PLANES[-2::-1] + (0,)  # conv6 .. conv1, then the input level (no skip)
        for lvl, (cout, skip) in enumerate(zip(_UP_PLANES, skips, strict=True)):
            ups.append(_up(cin, cout))
            with_disp = lvl >= 4  # the 3 finest levels also take the upsampled disparity
            iconvs.append(_conv(cout + skip + int(with_disp), cout))
            cin = cout
        self.upconvs, self.iconvs = nn.ModuleList(ups), nn.ModuleList(iconvs)
        self.heads = nn.ModuleList(nn.Conv2d(c, 1, 3, 1, 1) for c in _UP_PLANES[3:])
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """``(B, 3, H, W)`` in [0, 1] -> 4 disparities ``(B, 1, H/2^s, W/2^s)``, s = 0..3,
        finest first."""
        if x.dim() != 4 or x.shape[1] != 3:
            raise ValueError(f"DispNet expects (B, 3, H, W), got {tuple(x.shape)}")
        h = (x - 0.5) / self.input_std
        feats = []
        for enc in self.encoder:
            h = enc(h)
            feats.append(h)
        skips = feats[-2::-1] + [x]  # the input only sets the finest level's size
        disps: list[torch.Tensor] = []
        for lvl, (up, iconv, skip) in enumerate(zip(self.upconvs, self.iconvs, skips,
                                                    strict=True)):
            u = _crop(up(h), skip)
            parts = [u] if lvl == 6 else [u, skip]
            if disps:
                prev = F.interpolate(disps[-1], scale_factor=2, mode="bilinear",
                                     align_corners=False)
                parts.append(_crop(prev, skip))
            h = iconv(torch.cat(parts, dim=1))
            if lvl >= 3:
                disps.append(self.alpha * torch.sigmoid(self.heads[lvl - 3](h)) + self.beta)
        return disps[::-1]

    @torch.no_grad()
    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """Depth ``1 / disp`` of the finest map: ``(B, H, W)`` float32, no metric scale. Does
        not change train/eval mode."""
        return 1.0 / self.forward(x)[0][:, 0].float()
