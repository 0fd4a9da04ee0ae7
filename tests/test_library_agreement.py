"""The project's own geometry against the libraries users trust: SO(3) (both packages) against
``scipy.spatial.transform.Rotation``, the inverse warp against ``kornia``'s
``warp_frame_depth``, SSIM against ``kornia.metrics.ssim`` and ``pytorch_msssim.ssim``.
All in float64; the tolerances are a few hundred ulps of what was measured (SO(3) ~1e-15,
warp ~1e-14, SSIM ~1e-10 / ~1e-9: kornia adds eps=1e-12 to the denominator, pytorch-msssim
builds its window in float32), far below what a wrong convention (axis order, transposed
rotation, half-pixel shift, window sigma) would give."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from stillbox_gen.world import geometry as NG

# rotation vectors: random, tiny (Taylor branches), near pi (the log's symmetric branch)
_rng = np.random.default_rng(7)
_axes = _rng.normal(size=(40, 3))
_axes /= np.linalg.norm(_axes, axis=1, keepdims=True)
ANGLES = np.concatenate([_rng.uniform(0, np.pi * 0.95, 30), [1e-9, 1e-7, 1e-4, 3e-3],
                         [np.pi - 1e-3, np.pi - 0.05, np.pi - 0.1, 2.9, 3.0, 3.1]])
ROTVECS = _axes * ANGLES[:, None]


def test_generator_so3_matches_scipy():
    for r in ROTVECS:
        ref = Rotation.from_rotvec(r)
        R = NG.so3_exp(r)
        np.testing.assert_allclose(R, ref.as_matrix(), rtol=0, atol=1e-14)
        np.testing.assert_allclose(NG.so3_log(R), ref.as_rotvec(), rtol=0, atol=1e-12)
        x, y, z, w = ref.as_quat()  # scipy: scalar last
        q = np.array([w, x, y, z]) * (1.0 if w >= 0 else -1.0)
        np.testing.assert_allclose(NG.quat_from_matrix(R), q, rtol=0, atol=1e-14)
        np.testing.assert_allclose(NG.matrix_from_quat(q), ref.as_matrix(), rtol=0, atol=1e-14)


def test_trainer_so3_matches_scipy():
    import torch

    from trainer import geometry as G

    r = torch.from_numpy(ROTVECS)
    R = G.so3_exp(r)
    ref = Rotation.from_rotvec(ROTVECS)
    np.testing.assert_allclose(R.numpy(), ref.as_matrix(), rtol=0, atol=1e-14)
    log = G.so3_log(torch.from_numpy(ref.as_matrix())).numpy()
    np.testing.assert_allclose(log, ref.as_rotvec(), rtol=0, atol=1e-9)
    # pose vectors [t, rotvec]: p' = R p + t
    vec = torch.cat([torch.ones(len(r), 3, dtype=torch.float64), r], 1)
    T = G.pose_vec_to_mat(vec).numpy()
    p = np.array([0.3, -1.2, 4.0])
    np.testing.assert_allclose(T[:, :3, :3] @ p + T[:, :3, 3], ref.apply(p) + 1.0, atol=1e-13)


def _warp_inputs():
    import torch

    from trainer import geometry as G

    g = torch.Generator().manual_seed(0)
    B, H, W = 2, 24, 32
    img = torch.rand(B, 3, H, W, generator=g, dtype=torch.float64)
    depth = 2 + 3 * torch.rand(B, 1, H, W, generator=g, dtype=torch.float64)
    K = torch.tensor([[20.0, 0, 16], [0, 20, 12], [0, 0, 1]], dtype=torch.float64)
    vec = torch.tensor([[0.1, -0.05, 0.2, 0.02, -0.03, 0.01],
                        [-0.2, 0.1, -0.1, -0.01, 0.04, 0.02]], dtype=torch.float64)
    return img, depth, G.pose_vec_to_mat(vec), K.expand(B, 3, 3).clone()


def test_inverse_warp_matches_kornia():
    from kornia.geometry.depth import warp_frame_depth

    from trainer import geometry as G

    img, depth, T_src_tgt, K = _warp_inputs()
    ours, valid = G.inverse_warp(img, depth, T_src_tgt, K)
    theirs = warp_frame_depth(img, depth, T_src_tgt, K)
    assert valid.float().mean() > 0.8  # the comparison covers most of the image
    diff = (ours - theirs).abs()[valid.expand_as(ours)]
    assert diff.max().item() < 1e-12
    # and a half-pixel or transposed-pose mistake would be caught
    wrong, _ = G.inverse_warp(img, depth, G.invert_transform(T_src_tgt), K)
    assert (wrong - theirs).abs()[valid.expand_as(ours)].max().item() > 0.1


def _ssim_inputs():
    import torch

    g = torch.Generator().manual_seed(1)
    x = torch.rand(2, 3, 20, 28, generator=g, dtype=torch.float64)
    y = (x + 0.2 * torch.rand(2, 3, 20, 28, generator=g, dtype=torch.float64)).clamp(0, 1)
    return x, y


def test_ssim_matches_kornia_and_pytorch_msssim():
    import kornia  # make setup installs kornia and pytorch-msssim (--no-deps, after torch)
    import pytorch_msssim

    from trainer.methods.photometric import ssim

    x, y = _ssim_inputs()
    ours = ssim(x, y, window=3, sigma=1.5)  # replicate padding: the interior is the valid map
    inner = ours[..., 1:-1, 1:-1]
    k = kornia.metrics.ssim(x, y, 3, max_val=1.0, padding="valid")
    assert k.shape == inner.shape and (inner - k).abs().max().item() < 1e-8
    m = pytorch_msssim.ssim(x, y, data_range=1.0, size_average=False, win_size=3,
                            win_sigma=1.5)
    assert (inner.mean((1, 2, 3)) - m).abs().max().item() < 1e-8
    assert (inner.mean() - 1.0).abs().item() > 1e-2  # the images differ: SSIM is informative
