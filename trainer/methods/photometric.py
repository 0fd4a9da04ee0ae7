"""Photometric and smoothness losses of the unsupervised method (DESIGN §5).

Images are ``(B, C, H, W)`` with values in ``[0, 1]`` (the SSIM constants assume a dynamic
range of 1); depth ``(B, 1, h, w)`` positive; masks ``(B, 1, H, W)`` bool. All functions are
pure, differentiable and dtype-agnostic; each returns a scalar tensor for one scale (the caller
applies the multi-scale weights ``2^-s``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

_C1 = 0.01**2
_C2 = 0.03**2


def gaussian_window(size: int = 3, sigma: float = 1.5, *, dtype=torch.float32,
                    device=None) -> torch.Tensor:
    """Normalised 2-D Gaussian ``(size, size)`` (separable, sums to 1)."""
    x = torch.arange(size, dtype=dtype, device=device) - (size - 1) / 2
    g = torch.exp(-(x * x) / (2 * sigma * sigma))
    g = g / g.sum()
    return g[:, None] * g[None, :]


def _filter(x: torch.Tensor, win: torch.Tensor) -> torch.Tensor:
    C = x.shape[1]
    k = win.shape[-1]
    w = win.to(x.dtype).expand(C, 1, k, k)
    return F.conv2d(F.pad(x, [k // 2] * 4, mode="replicate"), w, groups=C)


def ssim(x: torch.Tensor, y: torch.Tensor, window: int = 3, sigma: float = 1.5) -> torch.Tensor:
    """Per-pixel SSIM map ``(B, C, H, W)`` of images in ``[0, 1]`` with ``window x window``
    Gaussian windows (replicate padding, so the map has the input size). ``ssim(x, x) == 1``."""
    win = gaussian_window(window, sigma, dtype=x.dtype, device=x.device)
    mx, my = _filter(x, win), _filter(y, win)
    sxx = _filter(x * x, win) - mx * mx
    syy = _filter(y * y, win) - my * my
    sxy = _filter(x * y, win) - mx * my
    num = (2 * mx * my + _C1) * (2 * sxy + _C2)
    den = (mx * mx + my * my + _C1) * (sxx + syy + _C2)
    return num / den


def _erode(mask: torch.Tensor, k: int) -> torch.Tensor:
    """A pixel stays valid only if its whole ``k x k`` neighbourhood is (for SSIM windows)."""
    if k <= 1:
        return mask
    m = (~mask).to(torch.float32)
    return F.max_pool2d(F.pad(m, [k // 2] * 4, value=1.0), k, stride=1) < 0.5


def _masked_mean(x: torch.Tensor, mask: torch.Tensor, per_sample: bool = False) -> torch.Tensor:
    m = mask.to(x.dtype)
    dims = (1, 2, 3) if per_sample else (0, 1, 2, 3)
    return (x * m).sum(dims) / m.sum(dims).clamp(min=1.0)


def photometric_loss(warped: torch.Tensor, target: torch.Tensor, valid: torch.Tensor,
                     alpha: float = 0.075, window: int = 3,
                     per_sample: bool = False) -> torch.Tensor:
    """The paper's ``‖Î − I_t‖₁ − α·SSIM(Î, I_t)`` averaged over valid pixels: a scalar, or
    ``(B,)`` with ``per_sample``.

    The L1 term is the channel-mean absolute difference over ``valid``; the SSIM term is taken
    over valid pixels whose whole SSIM window is valid (no zero padding of the warp leaks into
    it). With no valid pixel the result is 0 (still differentiable). Can be negative."""
    l1 = _masked_mean((warped - target).abs().mean(1, keepdim=True), valid, per_sample)
    if alpha == 0:
        return l1
    s = ssim(warped, target, window).mean(1, keepdim=True)
    return l1 - alpha * _masked_mean(s, _erode(valid, window), per_sample)


# ----------------------------------------------------------------------------- smoothness

_LAPLACIAN = torch.tensor([[-1.0, -2.0, -1.0], [-2.0, 12.0, -2.0], [-1.0, -2.0, -1.0]],
                          dtype=torch.float64) / 12.0


def _image_gradient(img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Central differences ``(B, 1, H, W)`` in x and y of the channel-mean image."""
    g = F.pad(img.mean(1, keepdim=True), [1, 1, 1, 1], mode="replicate")
    gx = 0.5 * (g[:, :, 1:-1, 2:] - g[:, :, 1:-1, :-2])
    gy = 0.5 * (g[:, :, 2:, 1:-1] - g[:, :, :-2, 1:-1])
    return gx, gy


def _resize_image(img: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    if tuple(img.shape[-2:]) == tuple(size):
        return img
    return F.interpolate(img, size=size, mode="area")


def laplacian_smoothness(depth: torch.Tensor, img: torch.Tensor,
                         edge_scale: float = 1.0) -> torch.Tensor:
    """The paper's geometric smoothness: ``mean_p |Δζ(p)| · exp(−|∇I(p)| / γ) / mean(ζ)``.

    ``depth (B, 1, h, w)``; ``img (B, C, H, W)`` in [0, 1], area-resized to ``(h, w)``;
    ``γ = edge_scale`` (image-gradient units per pixel). Δ is the 3x3 isotropic Laplacian
    on interior pixels (so affine depth costs exactly 0; maps under 3x3 give 0); the weight
    lowers the penalty where the image has gradients ("inverse image gradient",
    ``|∇I| = |∂x I| + |∂y I|`` of the channel mean); dividing by each sample's mean depth
    makes the term scale-free, so it cannot be lowered by shrinking the depth."""
    h, w = depth.shape[-2:]
    if h < 3 or w < 3:
        return depth.sum() * 0.0  # keeps the graph (and DDP) happy
    im = _resize_image(img, (h, w))
    lap = F.conv2d(depth, _LAPLACIAN.to(depth)[None, None])  # (B, 1, h-2, w-2)
    gx, gy = _image_gradient(im)
    weight = torch.exp(-(gx.abs() + gy.abs())[..., 1:-1, 1:-1] / edge_scale)
    mean_depth = depth.mean(dim=(1, 2, 3), keepdim=True).clamp(min=1e-6)
    return (lap.abs() * weight / mean_depth).mean()


def edge_aware_disparity_smoothness(depth: torch.Tensor, img: torch.Tensor,
                                    kappa: float = 1.0) -> torch.Tensor:
    """The public code's variant: second-order differences of the disparity ``1/ζ``, squared,
    weighted by ``exp(−(|∂²-span I| / κ)²)`` of the channel-L1 image (one value per scale).

    ``depth (B, 1, h, w)``; ``img (B, C, H, W)`` in [0, 1], area-resized to ``(h, w)``.
    Maps smaller than 3 pixels along an axis contribute 0 on that axis."""
    disp = 1.0 / depth.clamp(min=1e-6)
    h, w = depth.shape[-2:]
    im = _resize_image(img, (h, w)).abs().sum(1, keepdim=True)
    loss = depth.new_zeros(())
    if h >= 3:
        d2 = disp[:, :, 2:] - 2 * disp[:, :, 1:-1] + disp[:, :, :-2]
        g = torch.exp(-((im[:, :, 2:] - im[:, :, :-2]).abs() / kappa) ** 2)
        loss = loss + (d2 * g).pow(2).mean()
    if w >= 3:
        d2 = disp[..., 2:] - 2 * disp[..., 1:-1] + disp[..., :-2]
        g = torch.exp(-((im[..., 2:] - im[..., :-2]).abs() / kappa) ** 2)
        loss = loss + (d2 * g).pow(2).mean()
    return loss


SMOOTHNESS = {
    "laplacian": laplacian_smoothness,
    "edge_aware_disparity": edge_aware_disparity_smoothness,
}


def scale_weight(s: int) -> float:
    """Multi-scale weight ``2^-s`` of scale index ``s`` (0 = finest)."""
    return math.ldexp(1.0, -s)
