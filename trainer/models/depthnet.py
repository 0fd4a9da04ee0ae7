"""DepthNet (Pinard et al. 2017): depth of the second of two frames, for a nominal displacement.

Input ``x: (B, 6, H, W) float32`` = ``cat([first, second], dim=1)``, RGB values in ``[0, 1]``
(normalised inside the model to ``(x - 0.5) / input_std``, so the normalisation travels with
the weights). Output of :meth:`DepthNet.forward`: a list of 5 depth maps, finest first,
``(B, H/4, W/4), (B, H/8, W/8), ... (B, H/64, W/64)`` float32, positive (``depth_activation``:
ELU + 1 by default, as the 2017 code; ``exp`` makes each head a log depth), in metres
*for the nominal displacement D0* between the two frames (multiply by ``d / D0`` for a real
displacement ``d``). :meth:`DepthNet.predict` gives the finest map bilinearly upsampled to
``(B, H, W)``. H and W should be multiples of 64; other sizes work (decoder maps are cropped to
the encoder's), but at 64 px the bottleneck is 1x1, so BatchNorm then needs batch >= 2.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..config import DEPTH_ACTIVATIONS

# The heads' activations (DEPTH_ACTIVATIONS; the 2017 code takes the activation as an argument
# too). ``elu``: ELU + 1, linear above 1 m, so a log loss's gradient on a head shrinks as
# 1 / depth (far pixels learn slowly); ``exp``: the head is a log depth, a log loss's gradient
# is the same at every depth (docs/speedrun.md measures both).
# exp's head is clamped to [LOG_DEPTH_MIN, LOG_DEPTH_MAX] (~1e-4 m .. ~3000 m): finite
# in float32 and bf16, far outside any nominal depth (max_depth is 100 m).
LOG_DEPTH_MIN, LOG_DEPTH_MAX = -9.0, 8.0


def _conv(cin: int, cout: int, stride: int, bn: bool) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, 3, stride, 1, bias=not bn)]
    if bn:
        layers.append(nn.BatchNorm2d(cout, eps=1e-3))
    layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def _deconv(cin: int, cout: int, bn: bool) -> nn.Sequential:
    layers: list[nn.Module] = [
        nn.ConvTranspose2d(cin, cout, 4, 2, 1, bias=True),
        nn.Conv2d(cout, cout, 3, 1, 1, bias=not bn),
    ]
    if bn:
        layers.append(nn.BatchNorm2d(cout, eps=1e-3))
    layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def _crop_cat(skip: torch.Tensor, *others: torch.Tensor) -> torch.Tensor:
    """Concatenate on channels, cropping upsampled maps to the skip's (h, w)."""
    h, w = skip.shape[-2:]
    return torch.cat([skip, *(o[..., :h, :w] for o in others)], dim=1)


class DepthNet(nn.Module):
    """FlowNetS-like encoder 6→32→64→128(+128)→256(+256)→256(+256)→512(+512), decoder of
    transposed convs with skips and upsampled coarser predictions; ~10.3 M parameters."""

    def __init__(self, batch_norm: bool = True, input_std: float = 0.2,
                 head_init_depth: float = 0.0, depth_activation: str = "elu"):
        super().__init__()
        if depth_activation not in DEPTH_ACTIVATIONS:
            raise ValueError(f"depth_activation={depth_activation!r}: choose from "
                             f"{', '.join(DEPTH_ACTIVATIONS)}")
        self.input_std = float(input_std)
        self.head_init_depth = float(head_init_depth)
        self.depth_activation = depth_activation
        bn = batch_norm
        self.conv1 = _conv(6, 32, 2, bn)
        self.conv2 = _conv(32, 64, 2, bn)
        self.conv3 = _conv(64, 128, 2, bn)
        self.conv3_1 = _conv(128, 128, 1, bn)
        self.conv4 = _conv(128, 256, 2, bn)
        self.conv4_1 = _conv(256, 256, 1, bn)
        self.conv5 = _conv(256, 256, 2, bn)
        self.conv5_1 = _conv(256, 256, 1, bn)
        self.conv6 = _conv(256, 512, 2, bn)
        self.conv6_1 = _conv(512, 512, 1, bn)

        self.deconv5 = _deconv(512, 256, bn)
        self.deconv4 = _deconv(256 + 256 + 1, 128, bn)
        self.deconv3 = _deconv(256 + 128 + 1, 64, bn)
        self.deconv2 = _deconv(128 + 64 + 1, 32, bn)

        self.predict_depth6 = nn.Conv2d(512, 1, 3, 1, 1)
        self.predict_depth5 = nn.Conv2d(256 + 256 + 1, 1, 3, 1, 1)
        self.predict_depth4 = nn.Conv2d(256 + 128 + 1, 1, 3, 1, 1)
        self.predict_depth3 = nn.Conv2d(128 + 64 + 1, 1, 3, 1, 1)
        self.predict_depth2 = nn.Conv2d(64 + 32 + 1, 1, 3, 1, 1)

        self.upsampled_depth6_to_5 = nn.ConvTranspose2d(1, 1, 4, 2, 1, bias=False)
        self.upsampled_depth5_to_4 = nn.ConvTranspose2d(1, 1, 4, 2, 1, bias=False)
        self.upsampled_depth4_to_3 = nn.ConvTranspose2d(1, 1, 4, 2, 1, bias=False)
        self.upsampled_depth3_to_2 = nn.ConvTranspose2d(1, 1, 4, 2, 1, bias=False)
        self._init_weights()

    def _init_weights(self) -> None:
        # He-style init of the 2017 code: N(0, sqrt(2 / (k*k*out))), zero biases. Module
        # names match that code too, so its state dicts load.
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                n = m.kernel_size[0] * m.kernel_size[1] * m.out_channels
                nn.init.normal_(m.weight, 0.0, math.sqrt(2.0 / n))
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        if self.head_init_depth > 0:
            # Start every prediction head near a constant depth, on ELU+1's linear side: the
            # He init gives large pre-activations, and pixels pushed far below 0 saturate at
            # depth ~0 with ~0 gradient. (exp: the head is log depth.)
            if self.depth_activation == "exp":
                bias = math.log(self.head_init_depth)
            else:
                bias = self.head_init_depth - 1.0
            for s in range(2, 7):
                head = getattr(self, f"predict_depth{s}")
                nn.init.normal_(head.weight, 0.0, 1e-3)
                nn.init.constant_(head.bias, bias)

    def _act(self, x: torch.Tensor) -> torch.Tensor:
        """Head ``(B, 1, h, w)`` -> positive depth ``(B, h, w)``, nominal metres."""
        if self.depth_activation == "exp":
            return x[:, 0].clamp(LOG_DEPTH_MIN, LOG_DEPTH_MAX).exp()
        return (F.elu(x) + 1.0)[:, 0]

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """``(B, 6, H, W)`` in [0, 1] -> 5 depth maps ``(B, H/2^s, W/2^s)``, s = 2..6."""
        if x.dim() != 4 or x.shape[1] != 6:
            raise ValueError(f"DepthNet expects (B, 6, H, W), got {tuple(x.shape)}")
        x = (x - 0.5) / self.input_std
        c2 = self.conv2(self.conv1(x))
        c3 = self.conv3_1(self.conv3(c2))
        c4 = self.conv4_1(self.conv4(c3))
        c5 = self.conv5_1(self.conv5(c4))
        c6 = self.conv6_1(self.conv6(c5))

        o6 = self.predict_depth6(c6)
        cat5 = _crop_cat(c5, self.deconv5(c6), self.upsampled_depth6_to_5(o6))
        o5 = self.predict_depth5(cat5)
        cat4 = _crop_cat(c4, self.deconv4(cat5), self.upsampled_depth5_to_4(o5))
        o4 = self.predict_depth4(cat4)
        cat3 = _crop_cat(c3, self.deconv3(cat4), self.upsampled_depth4_to_3(o4))
        o3 = self.predict_depth3(cat3)
        cat2 = _crop_cat(c2, self.deconv2(cat3), self.upsampled_depth3_to_2(o3))
        o2 = self.predict_depth2(cat2)
        return [self._act(o) for o in (o2, o3, o4, o5, o6)]

    @torch.no_grad()
    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """Finest prediction upsampled (bilinear) to the input size: ``(B, H, W)`` float32,
        nominal-displacement metres. Does not change train/eval mode."""
        d = self.forward(x)[0]
        return F.interpolate(d[:, None].float(), size=x.shape[-2:], mode="bilinear",
                             align_corners=False)[:, 0]


def build_depthnet(model_cfg) -> DepthNet:
    """DepthNet from a :class:`trainer.config.ModelConfig`."""
    return DepthNet(batch_norm=model_cfg.batch_norm, input_std=model_cfg.input_std,
                    head_init_depth=model_cfg.head_init_depth,
                    depth_activation=model_cfg.depth_activation)
