"""Rendered z-depth against an independent ray caster (trimesh + embree) on the same meshes.

The camera model is rebuilt here from first principles (K from the FOV, rays through integer
pixel coordinates = pixel centres, OpenCV axes), so a half-pixel shift, a flipped axis, MSAA
edge depths or a precision loss in the renderer all show up as depth mismatches.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import trimesh  # noqa: E402
from trimesh.ray.ray_pyembree import RayMeshIntersector  # noqa: E402

from stillbox_gen.gl.fake import pattern_textures, synthetic_meshes  # noqa: E402
from stillbox_gen.gl.renderer import GLRenderer  # noqa: E402


def _rodrigues(rotvec) -> np.ndarray:
    rotvec = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(rotvec)
    k = rotvec / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(theta) * Kx + (1 - math.cos(theta)) * Kx @ Kx


def raycast_depth(meshes: dict, T_world_cam: np.ndarray, f: float, W: int, H: int) -> np.ndarray:
    """z-depth ``(H, W) float64`` of the first hit of the ray through each pixel centre."""
    parts = [trimesh.Trimesh(m.positions, m.faces, process=False) for m in meshes.values()]
    mesh = trimesh.util.concatenate(parts)
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    # principal point (W/2, H/2) with integer coordinates at pixel centres (conventions)
    d_cam = np.stack([(u - W / 2) / f, (v - H / 2) / f, np.ones_like(u)], -1).reshape(-1, 3)
    R, c = T_world_cam[:3, :3], T_world_cam[:3, 3]
    dirs = d_cam @ R.T
    origins = np.repeat(c[None], len(dirs), axis=0)
    locs, ray_idx, _ = RayMeshIntersector(mesh).intersects_location(
        origins, dirs, multiple_hits=False
    )
    depth = np.zeros(W * H)
    depth[ray_idx] = (locs - c) @ R[:, 2]  # z in the camera frame
    return depth.reshape(H, W)


def check_depth(rendered: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    assert rendered.dtype == np.float32 and rendered.shape == reference.shape
    hit = reference > 0
    assert hit.mean() > 0.999, "the box is closed: every ray must hit something"
    assert np.all(rendered[~hit] == 0)
    rel = np.abs(rendered.astype(np.float64) - reference) / np.maximum(reference, 1e-9)
    rel[~hit] = np.where(rendered[~hit] == 0, 0.0, np.inf)
    median, within = float(np.median(rel)), float(np.mean(rel <= 1e-3))
    assert median <= 1e-4, f"median relative depth error {median:.2e}"
    assert within >= 0.99, f"only {within:.2%} of pixels within 1e-3 relative"
    return median, within


@pytest.fixture(scope="module")
def renderer():
    r = GLRenderer(pattern_textures(64), shading="flat", z_near=0.05, z_far=500.0)
    yield r
    r.close()


@pytest.fixture(scope="module")
def synthetic():
    return synthetic_meshes(np.random.default_rng(7), num_primitives=12)


def _off_axis_pose() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _rodrigues([0.25, -0.4, 0.15])  # ~28 degrees about a skew axis
    T[:3, 3] = [0.3, -0.2, 0.1]
    return T


@pytest.mark.parametrize("W", [64, 128])
def test_depth_matches_raycast_synthetic(renderer, synthetic, W):
    f = W / (2 * math.tan(math.radians(90) / 2))
    K = np.array([[f, 0, W / 2], [0, f, W / 2], [0, 0, 1.0]])
    T = _off_axis_pose()
    _, depth = renderer.render(synthetic, T, K, W, W)
    ref = raycast_depth(synthetic, T, f, W, W)
    check_depth(depth, ref)
    # The scene really has depth edges (primitives in front of walls), so edges were tested.
    assert np.sum(np.abs(np.diff(ref, axis=1)) > 0.5) > W // 2


def test_depth_matches_raycast_non_square(renderer, synthetic):
    W, H = 96, 64
    f = W / 2  # 90 degrees horizontal
    K = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    T = _off_axis_pose()
    _, depth = renderer.render(synthetic, T, K, W, H)
    check_depth(depth, raycast_depth(synthetic, T, f, W, H))


def test_depth_matches_raycast_sampled_scene(renderer):
    """A real scene from the generator's own sampler and mesh builder."""
    from stillbox_gen.core.config import SceneConfig, TrajectoryConfig
    from stillbox_gen.world.meshes import scene_meshes
    from stillbox_gen.world.scene import sample_scene
    from stillbox_gen.world.seeding import scene_rngs
    from stillbox_gen.world.textures import procedural_ids
    from stillbox_gen.world.trajectory import sample_motion

    rngs = scene_rngs(3, 5)
    motion = sample_motion(rngs.motion, TrajectoryConfig(rotation="fixed", angular_speed=1.0))
    scene = sample_scene(rngs.scene, SceneConfig(), motion.path_end(), procedural_ids(6),
                         texture_rng=rngs.texture)
    meshes = scene_meshes(scene)
    W = 128
    f = W / 2
    K = np.array([[f, 0, W / 2], [0, f, W / 2], [0, 0, 1.0]])
    T = motion.poses()[-1]  # translated and rotated
    assert not np.allclose(T[:3, :3], np.eye(3))
    _, depth = renderer.render(meshes, T, K, W, W)
    check_depth(depth, raycast_depth(meshes, T, f, W, W))


def test_sampled_scene_windings_agree_with_normals():
    """Back-face culling (the renderer's default) relies on MeshData faces being CCW seen from
    the front; check that contract on several sampled scenes of every primitive kind."""
    from stillbox_gen.core.config import SceneConfig
    from stillbox_gen.world.meshes import scene_meshes
    from stillbox_gen.world.scene import sample_scene
    from stillbox_gen.world.seeding import scene_rngs
    from stillbox_gen.world.textures import procedural_ids

    cfg = SceneConfig(primitive_kinds=("cube", "sphere", "cone", "torus", "cylinder"))
    for i in range(4):
        rngs = scene_rngs(0, i)
        scene = sample_scene(rngs.scene, cfg, np.array([0.0, 0.0, 0.9]), procedural_ids(4))
        for m in scene_meshes(scene).values():
            p = m.positions.astype(np.float64)
            a, b, c = (p[m.faces[:, j]] for j in range(3))
            geo = np.cross(b - a, c - a)
            decl = m.normals[m.faces].sum(axis=1)
            assert np.all(np.einsum("ij,ij->i", geo, decl) > 0)
