"""Photometric and smoothness losses of the photometric methods (unsupervised, SfMLearner;
docs/unsupervised.md, "The method").

Images are ``(B, C, H, W)`` with values in ``[0, 1]`` (the SSIM constants assume a dynamic
range of 1); depth ``(B, 1, h, w)`` positive; masks ``(B, 1, H, W)`` bool; per-pixel weights
(SfMLearner's explainability masks) ``(B, 1, H, W)`` in ``[0, 1]``. All functions are pure,
differentiable and dtype-agnostic; each returns a scalar tensor (or ``(B,)``) for one scale (the
caller applies the multi-scale weights). :func:`warped_photometric` is THE multi-view
reconstruction term: every source frame warped into the target with
:func:`trainer.geometry.inverse_warp`, in one batched call.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from .. import geometry as G
from ..precision import fp32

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


@fp32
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


@fp32
def photometric_loss(warped: torch.Tensor, target: torch.Tensor, valid: torch.Tensor,
                     alpha: float = 0.075, window: int = 3,
                     per_sample: bool = False, weight: torch.Tensor | None = None) -> torch.Tensor:
    """The paper's ``‖Î − I_t‖₁ − α·SSIM(Î, I_t)`` averaged over valid pixels: a scalar, or
    ``(B,)`` with ``per_sample``.

    The L1 term is the channel-mean absolute difference over ``valid``; the SSIM term is taken
    over valid pixels whose whole SSIM window is valid (no zero padding of the warp leaks into
    it). ``weight (B, 1, H, W)`` (e.g. SfMLearner's explainability mask) multiplies both
    per-pixel terms; the mean still divides by the number of valid pixels, so a weight of 0
    removes a pixel's error without raising the others'. With no valid pixel the result is 0
    (still differentiable). Can be negative."""
    err = (warped - target).abs().mean(1, keepdim=True)
    if weight is not None:
        err = err * weight
    l1 = _masked_mean(err, valid, per_sample)
    if alpha == 0:
        return l1
    s = ssim(warped, target, window).mean(1, keepdim=True)
    if weight is not None:
        s = s * weight
    return l1 - alpha * _masked_mean(s, _erode(valid, window), per_sample)


@fp32
def warped_photometric(tgt: torch.Tensor, srcs: torch.Tensor, depth: torch.Tensor,
                       T_src_tgt: torch.Tensor, K: torch.Tensor, alpha: float,
                       upsample_depth: bool = True,
                       weight: torch.Tensor | None = None) -> torch.Tensor:
    """Per-sample ``Σ_j photometric_loss(warp(src_j), I_t)`` at one depth scale: ``(B,)``.

    tgt: ``(B, 3, H, W)`` target image in [0, 1]; srcs: ``(B, J, 3, H, W)`` source frames;
    depth: ``(B, 1, h, w)`` the target's z-depth at this scale (any units consistent with the
    translations); T_src_tgt: ``(B, J, 4, 4)`` target-frame points into source j; K:
    ``(B, 3, 3)`` of the full-size images. ``upsample_depth``: warp at ``(H, W)`` with the depth
    bilinearly upsampled; else area-downsample the images and scale K to ``(h, w)`` (the public
    SfMLearner / 2018 code). weight: ``(B, J, 1, h', w')`` per-source pixel weights (resized
    bilinearly to the working size when needed), or None. The J sources are warped in one
    batched :func:`trainer.geometry.inverse_warp` call."""
    B, J, _, H, W = srcs.shape
    h, w = depth.shape[-2:]
    if upsample_depth:
        d = F.interpolate(depth, (H, W), mode="bilinear", align_corners=False) \
            if (h, w) != (H, W) else depth
        K_s, t, src = K, tgt, srcs.flatten(0, 1)
    else:
        d, K_s = depth, G.scale_intrinsics(K, w / W, h / H)
        t = _resize_image(tgt, (h, w))
        src = _resize_image(srcs.flatten(0, 1), (h, w))
    size = d.shape[-2:]
    src = src.view(B, J, *src.shape[1:]).transpose(0, 1).flatten(0, 1)  # (J*B, ...), j-major
    T = T_src_tgt.transpose(0, 1).flatten(0, 1)
    rep = (J, 1, 1, 1)
    warped, valid = G.inverse_warp(src, d.repeat(rep), T, K_s.repeat(J, 1, 1))
    wt = None
    if weight is not None:
        wt = weight.transpose(0, 1).flatten(0, 1)
        if tuple(wt.shape[-2:]) != tuple(size):
            wt = F.interpolate(wt, size, mode="bilinear", align_corners=False)
    per = photometric_loss(warped, t.repeat(rep), valid, alpha, per_sample=True, weight=wt)
    return per.view(J, B).sum(0)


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


@fp32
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


@fp32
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


@fp32
def second_order_smoothness(x: torch.Tensor) -> torch.Tensor:
    """SfMLearner's smoothness (Zhou et al. 2017): mean absolute second differences of ``x
    (B, 1, h, w)`` (the disparity, or the depth), ``|∂xx| + |∂xy| + |∂yx| + |∂yy|``, each
    averaged over the pixels where it is defined (forward differences; no image weight). A
    scalar; affine maps cost exactly 0; maps under 3 pixels along an axis give 0 on it."""
    def grad(p):
        return p[..., :, 1:] - p[..., :, :-1], p[..., 1:, :] - p[..., :-1, :]

    dx, dy = grad(x)
    dxx, dxy = grad(dx)
    dyx, dyy = grad(dy)
    loss = x.sum() * 0.0  # keeps the graph (and DDP) happy when every term is empty
    for d in (dxx, dxy, dyx, dyy):
        if d.numel():
            loss = loss + d.abs().mean()
    return loss


SMOOTHNESS = {
    "laplacian": laplacian_smoothness,
    "edge_aware_disparity": edge_aware_disparity_smoothness,
}


def scale_weight(s: int) -> float:
    """Multi-scale weight ``2^-s`` of scale index ``s`` (0 = finest)."""
    return math.ldexp(1.0, -s)
