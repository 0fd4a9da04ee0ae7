"""One record per primitive kind (stillbox_gen.world.primitives): the registry is the one place
the generator asks about a kind. A toy kind (a regular octahedron) registered in ONE place,
``KINDS``, is sampled into scenes, meshed, carried through the per-scene pipeline into the
metadata, rendered by the GL renderer (depth checked against an analytic ray caster that knows
nothing of meshes) and by the fake renderer, and appears in the fake module's synthetic scenes
(depth checked against the embree ray caster)."""

from __future__ import annotations

import ast
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from test_depth_raycast import check_depth, raycast_depth

from stillbox_gen.core.config import PRIMITIVE_KINDS, SceneConfig
from stillbox_gen.core.presets import preset_config
from stillbox_gen.dataset.index import scene_entry
from stillbox_gen.factories import make_renderer
from stillbox_gen.gl.fake import FakeRenderer, pattern_textures, synthetic_meshes
from stillbox_gen.gl.renderer import GLRenderer
from stillbox_gen.pipeline import render_frames
from stillbox_gen.world import primitives
from stillbox_gen.world.meshes import MeshData, primitive_mesh, scene_meshes
from stillbox_gen.world.scene import Primitive, Scene, SceneError, min_clearance, sample_scene
from stillbox_gen.world.seeding import scene_rngs
from stillbox_gen.world.textures import TextureBank, procedural_ids

HERE = Path(__file__).resolve().parent
SIGNS = np.array([[sx, sy, sz] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0)
                  for sz in (-1.0, 1.0)])  # (8, 3): the octahedron's face normals, unnormalised


# ----------------------------------------------------------------------------- the toy kind


def _octahedron_mesh(params: dict, segments: tuple[int, ...]) -> MeshData:
    """Regular octahedron ``|x| + |y| + |z| <= r``: 8 flat faces, 3 own vertices each (flat
    normals), counter-clockwise seen from outside; UV planar on each face along (t1, t2) with
    t1 x t2 = normal (never mirrored), one repeat per radius."""
    r = float(params["radius"])
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"octahedron radius must be positive, got {r!r}")
    tri = np.stack([SIGNS * e for e in np.eye(3)], 1) * r  # (8, 3 corners, 3)
    n = SIGNS / math.sqrt(3.0)
    wrong = np.einsum("fi,fi->f", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), n) < 0
    tri[wrong] = tri[wrong][:, [0, 2, 1]]
    t1 = np.cross([0.0, 0.0, 1.0], n)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    uv = np.stack([np.einsum("fvi,fi->fv", tri, t1), np.einsum("fvi,fi->fv", tri, t2)], -1) / r
    return MeshData(tri.reshape(-1, 3).astype(np.float32), uv.reshape(-1, 2).astype(np.float32),
                    np.arange(24, dtype=np.uint32).reshape(8, 3),
                    np.repeat(n, 3, axis=0).astype(np.float32))


def _fake_octahedron(size: float, rng: np.random.Generator):
    import trimesh

    FAKE_CALLS.append(size)
    pts = np.concatenate([np.eye(3), -np.eye(3)]) * (size / 2)
    return trimesh.convex.convex_hull(pts)  # outward-wound, built by trimesh alone


FAKE_CALLS: list[float] = []
OCTAHEDRON = primitives.PrimitiveKind(
    name="octahedron", params=("radius",), config_keys=(), n_segments=0,
    shape=lambda size, aspect: (0.5 * size, 0.0, 0.5 * size),
    params_of=lambda a, b: {"radius": a},
    support=lambda a, b, n: a * np.abs(n).max(-1),  # the L1 ball's support is r |n|_inf
    bounding_radius=lambda p: p["radius"],
    mesh=_octahedron_mesh,
    fake_shape=_fake_octahedron,
)


@pytest.fixture
def octahedron(monkeypatch):
    """The toy kind, registered in the one place a kind is registered."""
    monkeypatch.setitem(primitives.KINDS, "octahedron", OCTAHEDRON)
    FAKE_CALLS.clear()
    return OCTAHEDRON


# ----------------------------------------------------------------------------- oracle


def _analytic_depth(scene: Scene, T_world_cam: np.ndarray, K: np.ndarray, W: int, H: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """z-depth ``(H, W) float64`` through each pixel centre of a scene of box walls and
    octahedra, from their parameters alone (slabs for the box, 8 half-spaces per octahedron),
    and the mask of pixels that see an octahedron."""
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    R, c = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d = d_cam.reshape(-1, 3) @ R.T  # z-depth = t: d_cam has unit z
    Tb = scene.box.T_world_box
    o_b, d_b = (c - Tb[:3, 3]) @ Tb[:3, :3], d @ Tb[:3, :3]
    half = 0.5 * scene.box.extents
    with np.errstate(divide="ignore"):
        t_wall = np.where(d_b > 0, (half - o_b) / d_b, (-half - o_b) / d_b).min(1)
    best, on_prim = t_wall, np.zeros(len(d), bool)
    for p in scene.primitives:
        T = p.T_world_obj
        o, dd = (c - T[:3, 3]) @ T[:3, :3], d @ T[:3, :3]
        num, den = p.params["radius"] - SIGNS @ o, dd @ SIGNS.T  # (8,), (P, 8)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num / den
        t_in = np.where(den < 0, t, -np.inf).max(1)
        t_out = np.where(den > 0, t, np.inf).min(1)
        hit = (t_in <= t_out) & (t_in > 0) & (t_in < best)
        best, on_prim = np.where(hit, t_in, best), on_prim | hit
    return best.reshape(H, W), on_prim.reshape(H, W)


def _toy_config():
    # Not validated: the config's names (core.config.PRIMITIVE_KINDS) list the built-in kinds;
    # everything below the config reads the registry only.
    return preset_config("tiny").override({"scene.primitive_kinds": ("octahedron",),
                                           "scene.num_primitives_range": (10, 14)})


# ----------------------------------------------------------------------------- tests


def test_registry_names_are_the_configs_and_every_record_is_complete():
    assert tuple(primitives.KINDS) == PRIMITIVE_KINDS == primitives.kind_names()
    fields = {f.name for f in dataclasses.fields(SceneConfig)}
    for name, rec in primitives.KINDS.items():
        assert rec.name == name and rec.params and set(rec.config_keys) <= fields
        assert len(rec.segments_of(SceneConfig())) == rec.n_segments
    assert set(SceneConfig().primitive_kinds) <= set(PRIMITIVE_KINDS)
    with pytest.raises(ValueError, match="unknown primitive kind 'octahedron'"):
        primitives.get_kind("octahedron")


def test_frozen_references_import_nothing_live():
    for name in ("meshes_reference.py", "scene_reference.py"):
        tree = ast.parse((HERE / name).read_text(encoding="utf-8"))
        mods = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        mods += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        assert not [m for m in mods if m.split(".")[0] == "stillbox_gen"], name


def test_toy_kind_is_known_only_while_registered(octahedron):
    mesh = primitive_mesh("octahedron", {"radius": 2.0})
    assert mesh.num_faces == 8 and np.allclose(np.abs(mesh.positions).sum(1), 2.0)
    prim = Primitive("octahedron", {"radius": 2.0}, (), np.eye(4), "t")
    assert primitives.bounding_radius(prim) == 2.0
    with pytest.raises(SceneError, match="octahedron params must be"):
        Primitive("octahedron", {"radius": 1.0, "height": 1.0}, (), np.eye(4), "t")
    primitives.KINDS.pop("octahedron")  # what the fixture's teardown does
    with pytest.raises(SceneError, match="unknown primitive kind 'octahedron'"):
        Primitive("octahedron", {"radius": 2.0}, (), np.eye(4), "t")
    with pytest.raises(ValueError, match="unknown primitive kind"):
        primitive_mesh("octahedron", {"radius": 2.0})


def test_toy_kind_sampled_placed_and_meshed(octahedron):
    cfg = SceneConfig(primitive_kinds=("octahedron",), num_primitives_range=(12, 16))
    (a_lo, a_hi), path_end = cfg.primitive_angular_size_range, np.array([0.3, -0.2, 1.0])
    for i in range(6):
        scene = sample_scene(scene_rngs(1, i).scene, cfg, path_end, procedural_ids(4))
        assert scene.primitives and {p.kind for p in scene.primitives} == {"octahedron"}
        Tb, half = scene.box.T_world_box, 0.5 * scene.box.extents
        for p in scene.primitives:
            r, T = p.params["radius"], p.T_world_obj
            assert p.segments == ()
            dist = float(np.linalg.norm(T[:3, 3]))  # centre distance from the camera's start
            assert a_lo - 1e-9 <= 2 * r / dist <= a_hi + 1e-9  # the kind's shape numbers
            corners = np.concatenate([np.eye(3), -np.eye(3)]) * r @ T[:3, :3].T + T[:3, 3]
            in_box = (corners - Tb[:3, 3]) @ Tb[:3, :3]  # exact support: the vertices fit
            assert np.all(np.abs(in_box) <= half + 1e-6)
        assert min_clearance(scene, path_end) >= cfg.camera_margin - 1e-9
        again = Scene.from_dict(json.loads(json.dumps(scene.to_dict())))
        assert again == scene
        meshes = scene_meshes(scene)
        assert sum(m.num_faces for m in meshes.values()) == 12 + 8 * len(scene.primitives)


def test_toy_kind_through_the_pipeline_gl_depth_is_analytic_and_fake_renders(octahedron):
    cfg, bank = _toy_config(), TextureBank.bundled()
    renderer = make_renderer("gl", cfg, bank)
    try:
        seen = 0
        for i in range(2):
            frames = next(render_frames(cfg, i, bank, renderer, (64,)))
            for k in (0, len(frames.poses) - 1):  # the start and the moved, turned end
                ref, on_prim = _analytic_depth(frames.spec.scene, frames.poses[k], frames.K,
                                               64, 64)
                check_depth(frames.depth[k], ref)
                seen += int(on_prim.sum())
        assert seen > 200, "the octahedra must be in view for their depth to be tested"
    finally:
        renderer.close()
    fake = FakeRenderer()
    frames = next(render_frames(cfg, 0, bank, fake, (64,)))
    assert fake.calls == len(frames.poses) and frames.depth.shape == (len(frames.poses), 64, 64)
    m = frames.spec.motion
    entry = scene_entry(scene_pos=0, num_frames=len(frames.poses), image_ext="jpg",
                        depth_ext="npy", velocity=m.velocity, angular_velocity=m.angular_velocity,
                        time_step=cfg.trajectory.time_step, poses=frames.poses,
                        quaternions=np.zeros((len(frames.poses), 4)), intrinsics=frames.K,
                        scene_index=0, seed=cfg.seed, scene=frames.spec.scene.to_dict())
    stored = json.loads(json.dumps(entry))["scene"]
    assert {p["kind"] for p in stored["primitives"]} == {"octahedron"}
    assert Scene.from_dict(stored) == frames.spec.scene


def test_toy_kind_in_the_synthetic_scenes_gl_depth_matches_raycast(octahedron):
    meshes = synthetic_meshes(np.random.default_rng(3), num_primitives=15)
    assert len(FAKE_CALLS) == 3  # every 5th primitive: the kinds with a fake shape, in turn
    W, f = 64, 32.0
    K = np.array([[f, 0, W / 2], [0, f, W / 2], [0, 0, 1.0]])
    with GLRenderer(pattern_textures(32), shading="flat", z_near=0.05, z_far=500.0) as r:
        for T in (np.eye(4), np.diag([-1.0, 1.0, -1.0, 1.0])):  # looking +z, then -z
            _, depth = r.render(meshes, T, K, W, W)
            check_depth(depth, raycast_depth(meshes, T, f, W, W))
