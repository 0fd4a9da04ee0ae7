"""Conventions of docs/conventions.md: known answers, round trips, and the stored data.

Includes a reader that does exactly the field accesses of the original public Still Box
loaders (ClementPinard/DepthNet ``datasets/stillbox.py`` + ``scenelistdataset.py`` and
unsupervised-depthnet ``stillbox_eval/depth_evaluation_utils.py``), re-typed here from their
logic, so that the compatibility claim is tested, not asserted.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from stillbox_gen.core.config import TrajectoryConfig
from stillbox_gen.dataset.index import open_resolution_root
from stillbox_gen.world.geometry import (
    intrinsics_from_fov,
    invert_transform,
    matrix_from_quat,
    quat_from_matrix,
    scale_intrinsics,
    skew,
    so3_exp,
    so3_log,
)
from stillbox_gen.world.trajectory import Motion, sample_motion


def test_so3_exp_known_answer():
    # 90 degrees about +z maps x to y.
    R = so3_exp(np.array([0.0, 0.0, math.pi / 2]))
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(skew([1, 2, 3]) @ [4, 5, 6], np.cross([1, 2, 3], [4, 5, 6]))


@pytest.mark.parametrize("seed", range(20))
def test_rotation_round_trips(seed):
    rng = np.random.default_rng(seed)
    rv = rng.normal(size=3)
    rv *= rng.uniform(0, 3.0) / np.linalg.norm(rv)
    R = so3_exp(rv)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(so3_log(R), rv, atol=1e-9)
    q = quat_from_matrix(R)
    assert q[0] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
    np.testing.assert_allclose(matrix_from_quat(q), R, atol=1e-12)
    # [w, x, y, z]: half-angle cosine first, axis * sin(half angle) after
    angle = np.linalg.norm(rv)
    np.testing.assert_allclose(
        q, np.r_[math.cos(angle / 2), rv / angle * math.sin(angle / 2)], atol=1e-9
    )


def test_intrinsics_match_fov():
    K = intrinsics_from_fov(64, 64, 90.0)
    np.testing.assert_allclose(K, [[32, 0, 32], [0, 32, 32], [0, 0, 1]], atol=1e-12)
    # the image edge (u = -0.5 .. W - 0.5 around pixel centres) spans the FOV about cx
    K = intrinsics_from_fov(128, 96, 60.0)
    assert 2 * math.degrees(math.atan((128 / 2) / K[0, 0])) == pytest.approx(60.0)
    # resizing with pixel centres at integer coordinates: image edges map to image edges
    K2 = scale_intrinsics(K, 0.5, 0.5)
    assert K2[0, 0] == pytest.approx(K[0, 0] / 2)
    assert 0.5 * (-0.5 + 0.5) - 0.5 == pytest.approx(-0.5)  # left edge stays the left edge
    assert K2[0, 2] == pytest.approx(0.5 * (K[0, 2] + 0.5) - 0.5)


def test_motion_model_known_answer():
    m = Motion(np.array([1.0, 0.0, 2.0]), np.array([0.0, 0.3, 0.0]), 0.1, 5)
    T = m.poses()
    np.testing.assert_array_equal(T[0], np.eye(4))
    for k in range(5):
        np.testing.assert_allclose(T[k, :3, 3], k * 0.1 * m.velocity, atol=1e-15)
        np.testing.assert_allclose(T[k, :3, :3], so3_exp(k * 0.1 * m.angular_velocity), atol=1e-15)
    np.testing.assert_allclose(
        [matrix_from_quat(q) for q in m.quaternions()], T[:, :3, :3], atol=1e-12
    )
    assert m.displacement_per_frame == pytest.approx(0.1 * math.sqrt(5))


def test_heading_cap_bounds_the_motion_direction_and_fills_the_cap():
    """``max_heading_deg`` keeps every direction within the cap around +z (frame 0's optical
    axis) and is uniform on it: the mean cosine of a uniform cap of half-angle a is
    (1 + cos a) / 2. 180 degrees keeps the historical draws (old datasets reproduce)."""
    cap = 30.0
    cfg = TrajectoryConfig(max_heading_deg=cap)
    dirs = np.stack([
        sample_motion(np.random.default_rng(s), cfg).velocity for s in range(2000)
    ])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    cos = dirs[:, 2]
    assert cos.min() >= math.cos(math.radians(cap)) - 1e-12
    assert np.mean(cos) == pytest.approx((1 + math.cos(math.radians(cap))) / 2, abs=0.005)
    assert abs(np.mean(dirs[:, 0])) < 0.02 and abs(np.mean(dirs[:, 1])) < 0.02  # no azimuth bias
    rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(3)
    v = rng_b.normal(size=3)
    np.testing.assert_allclose(
        sample_motion(rng_a, TrajectoryConfig()).velocity / 1.0,
        v / np.linalg.norm(v) * 0.1 / 0.1,
    )


def test_rotation_settings_do_not_change_translation():
    """Controlled studies: only the angular speed changes between rotation levels."""
    base = dict(num_frames=10, time_step=0.1, displacement_range=(0.1, 0.1))
    motions = [
        sample_motion(np.random.default_rng(7), TrajectoryConfig(**base, **extra))
        for extra in (
            {"rotation": "off"},
            {"rotation": "fixed", "angular_speed": 0.3},
            {"rotation": "fixed", "angular_speed": 1.0},
        )
    ]
    for m in motions:
        np.testing.assert_array_equal(m.velocity, motions[0].velocity)
    assert motions[0].angular_speed == 0
    assert motions[1].angular_speed == pytest.approx(0.3)
    np.testing.assert_allclose(motions[1].angular_velocity / 0.3, motions[2].angular_velocity / 1.0)


# ----------------------------------------------------------------------------- stored data


def _original_loader_read(root: Path):
    """Field accesses of the original loaders, reproduced (see module docstring)."""
    samples = []
    for split in ("train.txt", "val.txt", "test.txt"):
        text = (root / split).read_text()
        assert text == "" or text.endswith("\n"), f"{split}: last line not newline-terminated"
        for line in text.splitlines(keepends=True):
            assert line.endswith("\n")
            folder = line[:-1]  # DepthNet strips the last character of each line
            assert (root / folder).is_dir()
    for sub_dir in sorted(p for p in root.iterdir() if p.is_dir()):  # path.dirs(): EVERY sub-folder
        metadata = json.loads((sub_dir / "metadata.json").read_text())
        hfov = metadata["args"]["fov"]
        w, h = metadata["args"]["resolution"]
        f = w / (2 * np.tan(np.pi * hfov / 360))
        K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
        for scene_index, scene in enumerate(metadata["scenes"]):
            imgs, depths = scene["imgs"], scene["depth"]
            assert len(imgs) == len(depths) == scene["length"]
            for img in imgs:  # RGB_XXXX_XX.jpg parsed as the eval code does
                _, si, fi = img[:-4].split("_")
                assert int(si) == scene_index
            displacement = np.array(scene["speed"]).astype(np.float32) * 3 * scene["time_step"]
            quats = scene["orientation"]
            n = len(imgs)
            if len(quats) == 0:
                quats = np.array([1, 0, 0, 0]).reshape(1, 4).repeat(n, axis=0)
            R = np.stack([matrix_from_quat(q) for q in np.array(quats)])
            t = np.arange(n).reshape(n, 1) * np.array(scene["speed"]) * scene["time_step"]
            T = np.tile(np.eye(4), (n, 1, 1))
            T[:, :3, :3], T[:, :3, 3] = R, t
            depth = np.load(sub_dir / depths[0])
            samples.append(
                dict(
                    K=K,
                    T=T,
                    depth=depth,
                    displacement=displacement,
                    scene=scene,
                    dir=sub_dir,
                    pos=scene_index,
                )
            )
    return samples


def test_original_loaders_read_generated_data(tiny_root):
    samples = _original_loader_read(tiny_root)
    assert len(samples) == 16
    ours = {(s.shard_dir.name, s.position): s for s in open_resolution_root(tiny_root).sequences()}
    assert len(ours) == 16
    for smp in samples:
        seq = ours[(smp["dir"].name, smp["pos"])]
        assert smp["depth"].dtype == np.float32 and smp["depth"].shape == (64, 64)
        # the original loaders' K and poses agree with what we store
        np.testing.assert_allclose(smp["K"], seq.intrinsics, atol=1e-12)
        np.testing.assert_allclose(smp["T"], seq.poses, atol=1e-9)
        np.testing.assert_allclose(np.asarray(smp["scene"]["poses"]), seq.poses)
        assert np.linalg.norm(smp["displacement"]) == pytest.approx(3 * 0.1, rel=1e-6)


def test_stored_sequences_follow_the_motion_model(tiny_root):
    root = open_resolution_root(tiny_root)
    rotating = 0
    for seq in root.sequences():
        np.testing.assert_array_equal(seq.poses[0], np.eye(4))
        for k in range(seq.length):
            t = k * seq.time_step
            np.testing.assert_allclose(seq.poses[k, :3, 3], t * seq.velocity, atol=1e-12)
            np.testing.assert_allclose(
                seq.poses[k, :3, :3], so3_exp(t * seq.angular_velocity), atol=1e-12
            )
        np.testing.assert_allclose(seq.intrinsics, intrinsics_from_fov(64, 64, 90.0))
        T01 = seq.relative_pose(0, 1)
        np.testing.assert_allclose(T01, invert_transform(seq.poses[0]) @ seq.poses[1])
        assert seq.displacement(0, 1) == pytest.approx(0.1)
        rotating += seq.angular_speed > 0
    assert rotating >= 12  # tiny has rotation on for (almost) every scene
