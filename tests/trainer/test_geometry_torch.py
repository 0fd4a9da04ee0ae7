"""Tests of trainer.geometry: known answers, round trips, warps, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from stillbox_gen.world import geometry as npgeo
from trainer import geometry as G


def _K(W: int, H: int, hfov_deg: float = 90.0, dtype=torch.float64) -> torch.Tensor:
    return torch.as_tensor(npgeo.intrinsics_from_fov(W, H, hfov_deg), dtype=dtype)[None]


def _smooth_image(B: int, C: int, H: int, W: int, seed: int, dtype=torch.float64) -> torch.Tensor:
    """Band-limited random image (sum of sinusoids) so bilinear sampling is accurate."""
    rng = np.random.default_rng(seed)
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    out = np.zeros((B, C, H, W))
    for b in range(B):
        for c in range(C):
            for _ in range(4):
                fu, fv = rng.uniform(-0.06, 0.06, size=2)
                out[b, c] += rng.uniform(0.2, 1.0) * np.sin(2 * np.pi * (fu * u + fv * v)
                                                            + rng.uniform(0, 2 * np.pi))
    return torch.as_tensor(out, dtype=dtype)


def test_pixel_grid_is_integer_pixel_centres():
    g = G.pixel_grid(3, 4)
    assert g.shape == (3, 3, 4)
    assert g[0, 2, 3] == 3 and g[1, 2, 3] == 2 and torch.all(g[2] == 1)
    assert g[0, 0, 0] == 0 and g[1, 0, 0] == 0


def test_project_known_answer_and_backproject_roundtrip():
    W = H = 64
    K = _K(W, H)  # f = 32, c = (32, 32)
    pts = torch.tensor([[1.0, -0.5, 2.0]], dtype=torch.float64).reshape(1, 3, 1, 1)
    uv = G.project(pts, K)
    assert torch.allclose(uv.flatten(), torch.tensor([32 + 16.0, 32 - 8.0], dtype=torch.float64))
    # principal point -> optical axis
    depth = torch.rand(2, 1, H, W, dtype=torch.float64) * 10 + 0.5
    P = G.backproject(depth, torch.linalg.inv(K).expand(2, 3, 3))
    assert torch.allclose(P[:, 2:3], depth)
    assert torch.allclose(P[:, :2, 32, 32], torch.zeros(2, 2, dtype=torch.float64))
    uv2 = G.project(P, K.expand(2, 3, 3))
    assert torch.allclose(uv2, G.pixel_grid(H, W, dtype=torch.float64)[:2].expand(2, 2, H, W))


def test_so3_exp_log_match_numpy_and_roundtrip():
    rng = np.random.default_rng(0)
    vecs = [npgeo.random_unit_vector(rng) * a for a in (1e-9, 1e-4, 0.3, 1.5, 3.0)]
    vecs.append(np.array([0.0, 0.0, math.pi - 1e-7]))
    vecs.append(np.array([1.0, 2.0, -2.0]) / 3.0 * (math.pi - 1e-3))
    r = torch.as_tensor(np.stack(vecs))
    R = G.so3_exp(r)
    for i, v in enumerate(vecs):
        np.testing.assert_allclose(R[i].numpy(), npgeo.so3_exp(v), atol=1e-12)
    r2 = G.so3_log(R)
    assert torch.allclose(r2, r, atol=1e-6)
    assert torch.allclose(G.rotation_angle(R), r.norm(dim=-1), atol=1e-6)
    # float32 works too and stays close
    R32 = G.so3_exp(r.float())
    assert R32.dtype == torch.float32 and torch.allclose(R32.double(), R, atol=1e-5)


def test_pose_vec_roundtrip_and_convention():
    vec = torch.tensor([[0.1, -0.2, 0.3, 0.05, -0.02, 0.4]], dtype=torch.float64)
    T = G.pose_vec_to_mat(vec)
    assert torch.allclose(T[0, :3, 3], vec[0, :3])  # translation first
    np.testing.assert_allclose(T[0, :3, :3].numpy(), npgeo.so3_exp(vec[0, 3:].numpy()), atol=1e-12)
    assert torch.allclose(G.mat_to_pose_vec(T), vec, atol=1e-12)
    Ti = G.invert_transform(T)
    assert torch.allclose(Ti @ T, torch.eye(4, dtype=torch.float64)[None], atol=1e-12)


def test_inverse_warp_identity_is_exact_and_all_valid():
    H, W = 12, 16
    img = _smooth_image(2, 3, H, W, seed=1)
    depth = torch.rand(2, 1, H, W, dtype=torch.float64) + 1
    T = torch.eye(4, dtype=torch.float64).expand(2, 4, 4)
    warped, valid = G.inverse_warp(img, depth, T, _K(W, H).expand(2, 3, 3))
    assert valid.all()
    assert torch.allclose(warped, img, atol=1e-9)


def test_integer_pixel_shift_is_exact_and_border_invalid():
    """A translation parallel to the image plane that moves a fronto-parallel plane by exactly
    one pixel must shift the image by one pixel (tests the pixel-centre / align_corners choice)."""
    H, W = 8, 10
    K = _K(W, H)
    f = K[0, 0, 0].item()
    z = 4.0
    img = torch.rand(1, 1, H, W, dtype=torch.float64)
    depth = torch.full((1, 1, H, W), z, dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)[None].clone()
    T[0, 0, 3] = z / f  # source point = target point + 1 px in u
    warped, valid = G.inverse_warp(img, depth, T, K)
    assert torch.allclose(warped[..., :-1], img[..., 1:], atol=1e-9)
    assert valid[..., :-1].all() and not valid[..., -1].any()


def test_rotation_warp_equals_inverse_warp_under_pure_rotation():
    H, W, B = 20, 24, 3
    gen = torch.Generator().manual_seed(0)
    img = _smooth_image(B, 3, H, W, seed=2)
    R = G.so3_exp(torch.randn(B, 3, generator=gen, dtype=torch.float64) * 0.1)
    T = G.make_transform(R, torch.zeros(B, 3, dtype=torch.float64))
    K = _K(W, H).expand(B, 3, 3)
    w_rot, v_rot = G.rotation_warp(img, R, K)
    for _ in range(2):  # any depth
        depth = torch.rand(B, 1, H, W, generator=gen, dtype=torch.float64) * 50 + 0.1
        w_inv, v_inv = G.inverse_warp(img, depth, T, K)
        assert torch.equal(v_rot, v_inv)
        assert v_rot.float().mean() > 0.5
        assert torch.allclose(w_rot * v_rot, w_inv * v_inv, atol=1e-9)


def test_rotation_warp_undoes_a_rotation():
    """Rotating the target by R, then rotation-warping back, gives the original where valid."""
    H, W = 32, 32
    img = _smooth_image(1, 1, H, W, seed=3)
    K = _K(W, H)
    R = G.so3_exp(torch.tensor([[0.0, 0.05, 0.02]], dtype=torch.float64))
    src, v1 = G.rotation_warp(img, R.transpose(1, 2), K)  # src = img seen rotated by R
    back, v2 = G.rotation_warp(src, R, K)
    m = v2 & G.rotation_warp(v1.double(), R, K)[0].ge(1 - 1e-9)
    assert m.float().mean() > 0.6
    err = ((back - img).abs() * m).sum() / m.sum()
    assert err < 0.02  # bilinear resampling twice of a band-limited image


def test_inverse_warp_gradcheck_float64():
    H, W = 5, 6
    gen = torch.Generator().manual_seed(1)
    img = torch.rand(1, 2, H, W, generator=gen, dtype=torch.float64, requires_grad=True)
    depth = (torch.rand(1, 1, H, W, generator=gen, dtype=torch.float64) + 2).requires_grad_()
    pose = torch.tensor([[0.03, -0.02, 0.05, 0.01, -0.02, 0.015]], dtype=torch.float64,
                        requires_grad=True)
    K = _K(W, H)

    def f(img, depth, pose):
        return G.inverse_warp(img, depth, G.pose_vec_to_mat(pose), K)[0]

    assert torch.autograd.gradcheck(f, (img, depth, pose), eps=1e-6, atol=1e-5)


def test_rotation_warp_gradcheck_float64():
    H, W = 5, 6
    img = torch.rand(1, 1, H, W, dtype=torch.float64, requires_grad=True)
    r = torch.tensor([[0.02, -0.03, 0.01]], dtype=torch.float64, requires_grad=True)
    K = _K(W, H)
    assert torch.autograd.gradcheck(lambda i, r: G.rotation_warp(i, G.so3_exp(r), K)[0],
                                    (img, r), eps=1e-6, atol=1e-5)


def test_so3_exp_gradient_finite_at_identity():
    r = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    G.so3_exp(r).sum().backward()
    assert torch.isfinite(r.grad).all()
    assert torch.autograd.gradcheck(G.so3_exp, (torch.full((2, 3), 1e-5, dtype=torch.float64,
                                                           requires_grad=True),))


def test_scale_intrinsics_matches_numpy():
    K = npgeo.intrinsics_from_fov(64, 48, 90.0)
    out = G.scale_intrinsics(torch.as_tensor(K)[None], 0.25, 0.5)[0].numpy()
    np.testing.assert_allclose(out, npgeo.scale_intrinsics(K, 0.25, 0.5))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtype_follows_inputs(dtype):
    img = torch.rand(1, 3, 6, 8, dtype=dtype)
    depth = torch.ones(1, 1, 6, 8, dtype=dtype)
    T = torch.eye(4, dtype=dtype)[None]
    K = _K(8, 6, dtype=dtype)
    w, v = G.inverse_warp(img, depth, T, K)
    assert w.dtype == dtype and v.dtype == torch.bool
    w2, _ = G.rotation_warp(img, T[:, :3, :3], K)
    assert w2.dtype == dtype
