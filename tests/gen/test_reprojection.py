"""Frames k and k+1 of a textured scene moving with the motion model are consistent with the
rendered depth, K and the relative pose: warping frame k+1 into frame k explains frame k far
better than no warp (photometric check of the whole camera/pose/depth convention chain)."""

from __future__ import annotations

import numpy as np
import pytest

from stillbox_gen.core.config import TrajectoryConfig
from stillbox_gen.gl.fake import pattern_textures, synthetic_meshes
from stillbox_gen.gl.renderer import GLRenderer
from stillbox_gen.world.geometry import intrinsics_from_fov, invert_transform
from stillbox_gen.world.trajectory import sample_motion


def bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample ``img (H, W, C)`` at float pixel coordinates (integer = pixel centre)."""
    H, W = img.shape[:2]
    valid = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    u, v = np.clip(u, 0, W - 1.001), np.clip(v, 0, H - 1.001)
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = (u - u0)[..., None], (v - v0)[..., None]
    f = img.astype(np.float64)
    out = ((1 - a) * (1 - b) * f[v0, u0] + a * (1 - b) * f[v0, u0 + 1]
           + (1 - a) * b * f[v0 + 1, u0] + a * b * f[v0 + 1, u0 + 1])
    return out, valid


def warp(src, depth_tgt, T_src_tgt, K, depth_src=None):
    """Inverse-warp ``src`` into the target view: for each target pixel, back-project with its
    depth, move to the source frame, project, sample. Returns (image, valid mask); with
    ``depth_src``, pixels occluded in the source view (depth disagrees by > 2 %) are invalid."""
    H, W = depth_tgt.shape
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    pix = np.stack([u, v, np.ones_like(u)], -1)
    p_tgt = (pix @ np.linalg.inv(K).T) * depth_tgt[..., None]
    p_src = p_tgt @ T_src_tgt[:3, :3].T + T_src_tgt[:3, 3]
    z = p_src[..., 2]
    proj = p_src @ K.T
    us, vs = proj[..., 0] / z, proj[..., 1] / z
    img, valid = bilinear(src, us, vs)
    valid &= (depth_tgt > 0) & (z > 0)
    if depth_src is not None:
        zs, _ = bilinear(depth_src[..., None], us, vs)
        valid &= np.abs(zs[..., 0] - z) < 0.02 * z
    return img, valid


@pytest.mark.parametrize("rotation", ["off", "fixed"])
def test_warp_explains_next_frame(rotation):
    rng = np.random.default_rng(11)
    meshes = synthetic_meshes(rng, num_primitives=10)
    cfg = TrajectoryConfig(num_frames=3, time_step=0.1, displacement_range=(0.3, 0.3),
                           rotation=rotation, angular_speed=0.8)
    motion = sample_motion(np.random.default_rng(2), cfg)
    poses = motion.poses()
    W = 128
    K = intrinsics_from_fov(W, W, 90.0)
    with GLRenderer(pattern_textures(32)) as r:  # smooth when magnified
        rgb, depth = r.render_sequence(meshes, poses, K, W, W)
    k = 1
    T_k1_k = invert_transform(poses[k + 1]) @ poses[k]  # frame k -> frame k+1 coordinates
    warped, valid = warp(rgb[k + 1], depth[k], T_k1_k, K, depth_src=depth[k + 1])
    assert valid.mean() > 0.8
    target = rgb[k].astype(np.float64)
    err_warp = np.abs(warped - target).mean(-1)[valid].mean()
    err_none = np.abs(rgb[k + 1].astype(np.float64) - target).mean(-1)[valid].mean()
    assert err_none > 5.0, "the frames must actually differ"
    assert err_warp < 0.3 * err_none, (err_warp, err_none)
    # A pose error of a few percent must be visible: the check is sensitive.
    wrong = T_k1_k.copy()
    wrong[:3, 3] *= -1
    warped_bad, valid_bad = warp(rgb[k + 1], depth[k], wrong, K)
    m = valid & valid_bad
    assert np.abs(warped_bad - target).mean(-1)[m].mean() > 2 * err_warp
