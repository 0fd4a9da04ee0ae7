"""GL-free datasets for tests, in the on-disk format of docs/format.md, written through
:mod:`stillbox_gen.dataset.index`'s schema helpers (so the files are what the reader expects):

- :func:`write_plane_root`: every scene looks at a fronto-parallel wall ``z = wall`` (world
  frame) through random-texture JPEG frames; constant velocity (optionally rotating), so each
  frame's planar depth is exact (:func:`plane_depth`);
- :func:`write_box_root`: a camera inside an axis-aligned box whose six walls carry smooth
  procedural textures, ray-cast by :func:`render_box_view` (PNG frames, image and depth exact
  and mutually consistent: the unsupervised method's tests); :func:`write_footage_folder`
  copies a root into the SfMLearner footage layout.

Import them from :mod:`fixtures` (which re-exports them) or from here.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from stillbox_gen.dataset import index
from stillbox_gen.dataset.index import (
    depth_name,
    image_name,
    scene_entry,
    shard_metadata,
    shard_name,
    split_list_text,
)
from stillbox_gen.world.geometry import (
    intrinsics_from_fov,
    make_transform,
    quat_from_matrix,
    so3_exp,
)

# ----------------------------------------------------------------------------- plane roots


def plane_depth(K: np.ndarray, T_world_cam: np.ndarray, wall: float, size: int) -> np.ndarray:
    """``(H, W) float32`` z-depth of the plane ``z_world = wall`` seen from ``T_world_cam``."""
    u, v = np.meshgrid(np.arange(size, dtype=np.float64), np.arange(size, dtype=np.float64))
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])  # z = 1
    R, c = T_world_cam[:3, :3], T_world_cam[:3, 3]
    rz_world = (R @ rays)[2]  # world z-component of each ray (per unit camera z)
    z = (wall - c[2]) / rz_world
    return z.reshape(size, size).astype(np.float32)


def write_plane_root(root: Path, *, shards: tuple[int, int, int] = (2, 1, 1),
                     scenes_per_shard: int = 2, frames: int = 6, size: int = 64,
                     displacements: tuple[float, ...] = (0.1,), angular_speed: float = 0.0,
                     time_step: float = 0.1, wall: float = 20.0, seed: int = 0) -> Path:
    """Write a resolution root with ``shards = (train, val, test)`` shard counts. Scene ``i``
    moves ``displacements[i % len]`` metres per frame mostly along +z; with ``angular_speed``
    (rad/s) > 0 it also rotates about a fixed axis. Returns ``root``."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    K = intrinsics_from_fov(size, size, 90.0)
    names: list[list[str]] = [[], [], []]
    scene_index = 0
    shard_index = 0
    for split, count in enumerate(shards):
        for _ in range(count):
            sname = shard_name(shard_index)
            shard_index += 1
            d = root / sname
            d.mkdir()
            entries = []
            for pos in range(scenes_per_shard):
                disp = displacements[scene_index % len(displacements)]
                direction = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
                velocity = direction * disp / time_step
                axis = np.array([0.0, 1.0, 0.0])
                w = axis * angular_speed
                poses = np.stack([make_transform(so3_exp(k * time_step * w),
                                                 velocity * time_step * k)
                                  for k in range(frames)])
                quats = np.stack([quat_from_matrix(T[:3, :3]) for T in poses])
                for k in range(frames):
                    img = rng.integers(0, 256, size=(size, size, 3), dtype=np.uint8)
                    Image.fromarray(img).save(d / image_name(pos, k, "jpg"), quality=95)
                    np.save(d / depth_name(pos, k, "npy"), plane_depth(K, poses[k], wall, size))
                entries.append(scene_entry(
                    scene_pos=pos, num_frames=frames, image_ext="jpg", depth_ext="npy",
                    velocity=velocity, angular_velocity=w, time_step=time_step, poses=poses,
                    quaternions=quats, intrinsics=K, scene_index=scene_index, seed=seed,
                    scene={}))
                scene_index += 1
            meta = shard_metadata(hfov_deg=90.0, resolution=size, scenes=entries, extra_args={})
            (d / "metadata.json").write_text(json.dumps(meta))
            names[split].append(sname)
    for split, lst in zip(("train", "val", "test"), names, strict=True):
        (root / f"{split}.txt").write_text(split_list_text(lst))
    return root


# ----------------------------------------------------------------------------- box roots


HALF = 3.0  # box half-size, metres


def _texture(face: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smooth RGB pattern in [0, 1] on a wall, from in-plane coordinates (metres)."""
    rng = np.random.default_rng(100 + face)
    out = np.zeros(a.shape + (3,))
    for c in range(3):
        acc = np.full(a.shape, 0.5)
        for _ in range(3):
            fa, fb = rng.uniform(-1.2, 1.2, size=2)
            acc += rng.uniform(0.05, 0.15) * np.sin(2 * np.pi * (fa * a + fb * b)
                                                    + rng.uniform(0, 2 * np.pi))
        out[..., c] = acc
    return out.clip(0, 1)


def render_box_view(T_world_cam: np.ndarray, K: np.ndarray, W: int, H: int):
    """``(H, W, 3) uint8`` RGB and ``(H, W) float32`` z-depth of the box seen from a camera
    at ``T_world_cam`` (camera inside the box)."""
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    rays_cam = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T  # z = 1
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d = rays_cam @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axes = np.where(d > 0, (HALF - o) / d, (-HALF - o) / d)  # exit distance per axis
    t_axes[d == 0] = np.inf
    axis = np.argmin(t_axes, -1)
    t = np.take_along_axis(t_axes, axis[..., None], -1)[..., 0]
    p = o + t[..., None] * d
    rgb = np.zeros((H, W, 3))
    for ax in range(3):
        for sign in (0, 1):
            m = (axis == ax) & ((d[..., ax] > 0) == bool(sign))
            a, b = [p[..., k][m] for k in range(3) if k != ax]
            rgb[m] = _texture(2 * ax + sign, a, b)
    return (rgb * 255).round().astype(np.uint8), t.astype(np.float32)  # z-depth = t (z=1 rays)


def scene_poses(n: int, speed: float, w: np.ndarray, dt: float, rng: np.random.Generator):
    v = rng.normal(size=3)
    v = v / np.linalg.norm(v) * speed
    return np.stack([make_transform(so3_exp(w * k * dt), v * k * dt) for k in range(n)]), v


def write_box_root(out: Path, n_scenes: int = 4, n_frames: int = 5, size: int = 64,
                    seed: int = 0, rotation: float = 0.3) -> Path:
    """A resolution root: shards of one scene each; shard 0..n-2 train, the last val."""
    out = Path(out)
    K = intrinsics_from_fov(size, size, 90.0)
    shards = []
    for s in range(n_scenes):
        rng = np.random.default_rng([seed, s])
        w = rng.normal(size=3)
        w = w / np.linalg.norm(w) * rotation
        poses, v = scene_poses(n_frames, 1.0, w, 0.1, rng)
        name = index.shard_name(s)
        d = out / name
        d.mkdir(parents=True)
        for k, T in enumerate(poses):
            rgb, depth = render_box_view(T, K, size, size)
            Image.fromarray(rgb).save(d / index.image_name(0, k, "png"))
            np.save(d / index.depth_name(0, k, "npy"), depth)
        entry = index.scene_entry(
            scene_pos=0, num_frames=n_frames, image_ext="png", depth_ext="npy", velocity=v,
            angular_velocity=w, time_step=0.1, poses=poses,
            quaternions=np.stack([quat_from_matrix(T[:3, :3]) for T in poses]), intrinsics=K,
            scene_index=s, seed=seed, scene={"kind": "test-box"})
        meta = index.shard_metadata(hfov_deg=90.0, resolution=size, scenes=[entry], extra_args={})
        (d / index.METADATA_FILE).write_text(index.dumps(meta))
        shards.append(name)
    (out / "train.txt").write_text(index.split_list_text(shards[:-1]))
    (out / "val.txt").write_text(index.split_list_text(shards[-1:]))
    return out


def write_footage_folder(out: Path, root: Path, with_orientation: bool = True) -> Path:
    """Copy a resolution root's scenes into the SfMLearner layout (same frames, K, orientations)."""
    out = Path(out)
    rr = index.open_resolution_root(root)
    for split in ("train", "val"):
        names = []
        for q in rr.sequences(split):
            name = f"scene_{q.shard}"
            d = out / name
            d.mkdir(parents=True)
            for k in range(q.length):
                Image.fromarray(q.load_image(k)).save(d / f"{k:06d}.png")
            np.savetxt(d / "cam.txt", q.intrinsics)
            if with_orientation:
                np.savetxt(d / "orientation.txt",
                           np.stack([quat_from_matrix(T[:3, :3]) for T in q.poses]))
            names.append(name)
        (out / f"{split}.txt").write_text("".join(f"{n}\n" for n in names))
    return out
