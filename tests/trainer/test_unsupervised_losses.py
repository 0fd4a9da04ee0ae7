"""Tests of trainer.methods.photometric (SSIM, photometric loss, smoothness) and the pose
errors of trainer.metrics."""

from __future__ import annotations

import math

import torch

from trainer import geometry as G
from trainer.methods.photometric import (
    edge_aware_disparity_smoothness,
    gaussian_window,
    laplacian_smoothness,
    photometric_loss,
    ssim,
)
from trainer.metrics import pose_errors, rotation_error, translation_direction_error


def _imgs(seed=0, B=2, C=3, H=16, W=20):
    return torch.rand(B, C, H, W, generator=torch.Generator().manual_seed(seed))


def test_gaussian_window_is_3x3_normalised_and_symmetric():
    w = gaussian_window(3, 1.5, dtype=torch.float64)
    assert w.shape == (3, 3)
    assert math.isclose(float(w.sum()), 1.0, rel_tol=1e-12)
    assert torch.allclose(w, w.T) and w[1, 1] == w.max()


def test_ssim_of_identical_images_is_one_and_lower_otherwise():
    x = _imgs()
    assert torch.allclose(ssim(x, x), torch.ones_like(x), atol=1e-5)
    y = _imgs(seed=1)  # independent content
    s = ssim(x, y)
    assert s.max() <= 1 + 1e-6 and s.mean() < 0.5
    assert ssim(x, (x + 0.1 * (y - 0.5)).clamp(0, 1)).mean() > s.mean()  # closer = higher
    assert torch.allclose(ssim(x, y), ssim(y, x), atol=1e-6)  # symmetric


def test_photometric_loss_identical_is_minus_alpha_and_respects_mask():
    x = _imgs()
    valid = torch.ones(2, 1, 16, 20, dtype=torch.bool)
    assert torch.isclose(photometric_loss(x, x, valid, alpha=0.075), torch.tensor(-0.075),
                         atol=1e-5)
    y = x.clone()
    y[..., :, :10] = 0.0  # corrupt the left half only
    mask = valid.clone()
    mask[..., :, :12] = False  # exclude it (with a margin for the SSIM window)
    assert torch.isclose(photometric_loss(y, x, mask, alpha=0.075), torch.tensor(-0.075),
                         atol=1e-5)
    assert photometric_loss(y, x, valid, alpha=0.075) > 0.1
    # per-sample form and the empty mask
    per = photometric_loss(y, x, valid, per_sample=True)
    assert per.shape == (2,)
    none = torch.zeros_like(valid)
    assert photometric_loss(y, x, none) == 0


def test_laplacian_smoothness_zero_on_planes_scale_free_and_edge_aware():
    H, W = 16, 16
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64),
                          torch.arange(W, dtype=torch.float64), indexing="ij")
    flat_img = torch.full((1, 3, H, W), 0.5, dtype=torch.float64)
    plane = (5 + 0.1 * u + 0.05 * v)[None, None]
    assert laplacian_smoothness(plane, flat_img) < 1e-10  # an affine depth has no Laplacian
    step = torch.where(u < 8, 2.0, 6.0)[None, None].double()
    l_flat = laplacian_smoothness(step, flat_img)
    assert l_flat > 0
    assert torch.isclose(laplacian_smoothness(3 * step, flat_img), l_flat)  # scale-free
    edge_img = torch.where(u < 8, 0.1, 0.9)[None, None].expand(1, 3, H, W).double()
    assert laplacian_smoothness(step, edge_img) < 0.8 * l_flat  # an image edge discounts it
    # any size, down to the 1x1 coarsest DepthNet scale (too small for a Laplacian: 0)
    assert laplacian_smoothness(torch.ones(1, 1, 1, 1), flat_img.float()) == 0


def test_edge_aware_disparity_smoothness_variant():
    H, W = 12, 12
    u = torch.arange(W, dtype=torch.float64).expand(H, W)
    flat_img = torch.full((1, 3, H, W), 0.5, dtype=torch.float64)
    const = torch.full((1, 1, H, W), 4.0, dtype=torch.float64)
    assert edge_aware_disparity_smoothness(const, flat_img) == 0
    bumpy = (2 + torch.sin(u))[None, None]
    assert edge_aware_disparity_smoothness(bumpy, flat_img) > 0
    assert edge_aware_disparity_smoothness(torch.ones(1, 1, 2, 2), flat_img.float()) == 0


def test_smoothness_gradients_finite():
    d = (torch.rand(2, 1, 8, 8) + 1).requires_grad_()
    img = _imgs(H=32, W=32)
    (laplacian_smoothness(d, img) + edge_aware_disparity_smoothness(d, img)).backward()
    assert torch.isfinite(d.grad).all() and d.grad.abs().sum() > 0


def test_pose_errors_known_answers():
    R = G.so3_exp(torch.tensor([[0.0, 0.0, 0.1]], dtype=torch.float64))
    I = torch.eye(3, dtype=torch.float64)[None]
    assert torch.allclose(rotation_error(R, I), torch.tensor([0.1], dtype=torch.float64))
    t1 = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    t2 = torch.tensor([[2.0, 2.0, 0.0]], dtype=torch.float64)
    assert torch.allclose(translation_direction_error(t1, t2),
                          torch.tensor([math.pi / 4], dtype=torch.float64))
    assert torch.isnan(translation_direction_error(t1, torch.zeros_like(t1))).all()
    e = pose_errors(G.make_transform(R, 3 * t1), G.make_transform(I, t1))
    assert torch.allclose(e["trans_ratio"], torch.tensor([3.0], dtype=torch.float64))
    assert torch.allclose(e["trans_dir_err"], torch.zeros(1, dtype=torch.float64))


def test_default_loss_weights_prefer_true_depth_over_smooth_or_constant_maps(tiny_root):
    """With GT poses on generated frames, the training loss under the default options is
    lowest at the GT depth: not at a blurred, constant, halved, doubled or far map (with the
    old gamma = 1 edge weight a constant map won, so the network collapsed to one)."""
    from trainer.data.pairs import eval_loader
    from trainer.data.sequences import StillboxSequences
    from trainer.methods.loss_landscape import depth_candidates, gt_nominal_depth, loss_at_depth
    from trainer.methods.unsupervised import UnsupervisedOptions

    # frame gap 2: 0.2 m between frames (tiny preset: 0.1 m per frame)
    ds = StillboxSequences(tiny_root, "train", 3, 2, with_depth=True)
    batch = next(iter(eval_loader(ds, 32, 0)))
    o = UnsupervisedOptions(frame_gap=2)
    totals = {k: loss_at_depth(batch, d, o, 0.3)["total"]
              for k, d in depth_candidates(gt_nominal_depth(batch, 0.3)).items()}
    assert min(totals, key=totals.get) == "gt", totals
    flat = UnsupervisedOptions(frame_gap=2, smooth_edge_scale=1.0)
    assert loss_at_depth(batch, depth_candidates(gt_nominal_depth(batch, 0.3))["constant"],
                         flat, 0.3)["total"] < loss_at_depth(
        batch, gt_nominal_depth(batch, 0.3), flat, 0.3)["total"]
