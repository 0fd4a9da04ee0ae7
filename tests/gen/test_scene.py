"""Scene stage (stillbox_gen.world.scene): determinism, schema round trip, constraints,
distributions."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from stillbox_gen.core.config import PRIMITIVE_KINDS, GeneratorConfig
from stillbox_gen.core.presets import preset_config
from stillbox_gen.world.geometry import (
    intrinsics_from_fov,
    invert_transform,
    make_transform,
    so3_exp,
)
from stillbox_gen.world.scene import (
    HEIGHT_RATIO_RANGE,
    TORUS_RATIO_RANGE,
    Box,
    Primitive,
    Scene,
    SceneError,
    bounding_radius,
    min_clearance,
    sample_scene,
)
from stillbox_gen.world.seeding import scene_rngs
from stillbox_gen.world.trajectory import sample_motion

PALETTE = ("proc:checker:0", "proc:noise:1", "photo:bricks", "user:a.jpg")
CONFIGS = {"default": GeneratorConfig(), "tiny": preset_config("tiny")}
ALL_KINDS = dataclasses.replace(GeneratorConfig().scene, primitive_kinds=PRIMITIVE_KINDS)


def draw(gcfg: GeneratorConfig, i: int, seed: int = 0, scfg=None, palette=PALETTE):
    """Scene i of a run, drawn the way the pipeline does (conventions: "Randomness")."""
    rngs = scene_rngs(seed, i)
    motion = sample_motion(rngs.motion, gcfg.trajectory)
    scene = sample_scene(rngs.scene, scfg or gcfg.scene, motion.path_end(), palette,
                         texture_rng=rngs.texture)
    return scene, motion


def to_box_frame(scene: Scene, p_world: np.ndarray) -> np.ndarray:
    T = invert_transform(scene.box.T_world_box)
    return p_world @ T[:3, :3].T + T[:3, 3]


def char_size(p: Primitive) -> float:
    if p.kind == "cube":
        return p.params["extents"][0]
    if p.kind == "torus":
        return 2 * (p.params["major_radius"] + p.params["minor_radius"])
    return 2 * p.params["radius"]


def surface_points(p: Primitive, n: int = 128) -> np.ndarray:
    """Points on the analytic surface (object frame -> world), independent of scene.py's maths."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a), np.zeros(n)], 1)
    q = p.params
    if p.kind == "cube":
        pts = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * 0.5
        pts = pts * np.array(q["extents"])
    elif p.kind == "sphere":
        g = np.random.default_rng(0).normal(size=(n, 3))
        pts = q["radius"] * np.concatenate([g / np.linalg.norm(g, axis=1, keepdims=True),
                                            ring, ring[:, [2, 0, 1]], ring[:, [1, 2, 0]]])
    elif p.kind in ("cone", "cylinder"):
        h, r = q["height"], q["radius"]
        top = [[0.0, 0.0, h / 2]] if p.kind == "cone" else r * ring + [0, 0, h / 2]
        pts = np.concatenate([np.asarray(top), r * ring - [0, 0, h / 2]])
    else:
        R, r = q["major_radius"], q["minor_radius"]
        u, v = np.meshgrid(a, a[::4])
        pts = np.stack([(R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u),
                        r * np.sin(v)], -1).reshape(-1, 3)
    T = p.T_world_obj
    return pts @ T[:3, :3].T + T[:3, 3]


def test_same_seed_same_scene_and_different_seed_differs():
    s1, _ = draw(CONFIGS["default"], 5, seed=3)
    s2, _ = draw(CONFIGS["default"], 5, seed=3)
    assert s1 == s2 and s1.to_dict() == s2.to_dict()
    assert draw(CONFIGS["default"], 6, seed=3)[0].to_dict() != s1.to_dict()
    assert draw(CONFIGS["default"], 5, seed=4)[0].to_dict() != s1.to_dict()


def test_no_global_rng_use():
    np.random.seed(123)
    state = np.random.get_state()[1].copy()
    draw(CONFIGS["default"], 0)
    assert np.array_equal(np.random.get_state()[1], state)


def test_palette_never_changes_geometry():
    cfg = CONFIGS["default"]
    rngs = scene_rngs(0, 9)
    pe = sample_motion(rngs.motion, cfg.trajectory).path_end()
    a = sample_scene(scene_rngs(0, 9).scene, cfg.scene, pe, PALETTE)  # textures from rng
    b = sample_scene(scene_rngs(0, 9).scene, cfg.scene, pe, ("x",), texture_rng=rngs.texture)
    assert a.box.extents.tolist() == b.box.extents.tolist()
    assert [p.T_world_obj.tolist() for p in a.primitives] == [p.T_world_obj.tolist() for p in
                                                              b.primitives]
    assert [p.params for p in a.primitives] == [p.params for p in b.primitives]
    assert {p.texture for p in b.primitives} == {"x"} and set(b.box.textures) == {"x"}


@pytest.mark.parametrize("i", range(5))
def test_json_round_trip_is_exact(i):
    scene, _ = draw(CONFIGS["default"], i, scfg=ALL_KINDS)
    d = json.loads(json.dumps(scene.to_dict()))
    back = Scene.from_dict(d)
    assert back == scene
    assert back.to_dict() == scene.to_dict()
    assert json.dumps(back.to_dict(), sort_keys=True) == json.dumps(scene.to_dict(), sort_keys=True)
    # Schema of docs/conventions.md: plain lists of floats, keys per kind.
    assert set(d) == {"box", "primitives", "lights"}
    assert len(d["lights"]) == len(ALL_KINDS.light_intensities)
    for light in d["lights"]:
        assert set(light) == {"direction", "intensity"} and len(light["direction"]) == 3
    assert set(d["box"]) == {"extents", "T_world_box", "textures", "texture_scale"}
    for p in d["primitives"]:
        assert set(p) == {"kind", "params", "segments", "T_world_obj", "texture"}
        assert len(p["T_world_obj"]) == 4 and all(len(r) == 4 for r in p["T_world_obj"])
    assert not scene.box.extents.flags.writeable  # frozen means frozen


def test_from_dict_rejects_malformed():
    d = draw(CONFIGS["default"], 0)[0].to_dict()
    del d["box"]["extents"]
    with pytest.raises(SceneError, match="malformed"):
        Scene.from_dict(d)
    d = draw(CONFIGS["default"], 0)[0].to_dict()
    d["primitives"][0]["kind"] = "teapot"
    with pytest.raises(SceneError, match="teapot"):
        Scene.from_dict(d)


def test_counts_kinds_shapes_textures():
    cfg = ALL_KINDS
    seen = set()
    for i in range(300):
        scene, _ = draw(CONFIGS["default"], i, scfg=cfg)
        assert cfg.num_primitives_range[0] <= len(scene.primitives) <= cfg.num_primitives_range[1]
        assert len(scene.box.textures) == 6 and set(scene.box.textures) <= set(PALETTE)
        repeats = float(np.mean(scene.box.extents)) / scene.box.texture_scale
        r_lo, r_hi = cfg.wall_texture_repeats_range
        assert r_lo * (1 - 1e-9) <= repeats <= r_hi * (1 + 1e-9)
        lo, hi = cfg.box_extent_range
        assert np.all((scene.box.extents >= lo) & (scene.box.extents <= hi))
        assert [light.intensity for light in scene.lights] == list(cfg.light_intensities)
        for light in scene.lights:
            assert np.linalg.norm(light.direction) == pytest.approx(1.0)
        for p in scene.primitives:
            seen.add(p.kind)
            assert p.texture in PALETTE
            R = p.T_world_obj[:3, :3]
            assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
            # angular size = characteristic size / centre distance from the path's start
            dist = float(np.linalg.norm(p.T_world_obj[:3, 3]))
            a_lo, a_hi = cfg.primitive_angular_size_range
            assert a_lo * (1 - 1e-9) <= char_size(p) / dist <= a_hi * (1 + 1e-9)
            d_lo, d_hi = cfg.primitive_distance_range
            assert d_lo * (1 - 1e-9) <= dist <= d_hi * (1 + 1e-9)
            q = p.params
            if p.kind == "cube":
                assert q["extents"][0] == q["extents"][1] == q["extents"][2]
                assert p.segments == ()
            elif p.kind == "sphere":
                assert p.segments == cfg.sphere_segments
            elif p.kind == "torus":
                assert p.segments == cfg.torus_segments
                ratio = q["minor_radius"] / q["major_radius"]
                assert TORUS_RATIO_RANGE[0] - 1e-9 <= ratio <= TORUS_RATIO_RANGE[1] + 1e-9
            else:
                assert p.segments == (cfg.revolve_segments,)
                ratio = q["height"] / (2 * q["radius"])
                assert HEIGHT_RATIO_RANGE[0] - 1e-9 <= ratio <= HEIGHT_RATIO_RANGE[1] + 1e-9
    assert seen == set(PRIMITIVE_KINDS)
    only = dataclasses.replace(cfg, primitive_kinds=("torus",), num_primitives_range=(3, 3))
    scene, _ = draw(CONFIGS["default"], 0, scfg=only)
    assert [p.kind for p in scene.primitives] == ["torus"] * 3


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_path_inside_box_with_margin(name):
    gcfg = CONFIGS[name]
    m = gcfg.scene.wall_margin
    for i in range(500):
        scene, motion = draw(gcfg, i)
        q = to_box_frame(scene, motion.positions())  # every frame, not just the ends
        assert np.all(np.abs(q) <= scene.box.extents / 2 - m + 1e-9), (name, i)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_clearance_at_least_margin_on_2000_scenes(name):
    gcfg = CONFIGS[name]
    worst = min(min_clearance(*(lambda s, mo: (s, mo.path_end()))(*draw(gcfg, i)))
                for i in range(2000))
    assert worst >= gcfg.scene.camera_margin - 1e-9


def test_primitives_inside_box():
    worst = np.inf
    for i in range(300):
        scene, _ = draw(CONFIGS["default"], i, scfg=ALL_KINDS)
        for p in scene.primitives:
            q = to_box_frame(scene, surface_points(p))
            gap = float(np.min(scene.box.extents / 2 - np.abs(q)))
            assert gap >= -1e-7, (i, p.kind, gap)
            worst = min(worst, gap)
    assert worst < 0.05  # objects do reach the walls: containment is not over-conservative


def test_min_clearance_known_answers():
    box = Box([10.0, 10.0, 10.0], np.eye(4), ("t",) * 6, 8.0)
    pe = np.array([0.0, 0.0, 1.0])

    def one(kind, params, T, segments=()):
        return Scene(box, (Primitive(kind, params, segments, T, "t"),))

    assert min_clearance(Scene(box, ()), pe) == pytest.approx(4.0)  # +z wall at 5, end at z=1
    sphere = one("sphere", {"radius": 0.5}, make_transform(np.eye(3), [2.0, 0.0, 0.5]))
    assert min_clearance(sphere, pe) == pytest.approx(1.5)
    cube = one("cube", {"extents": [1.0, 1.0, 1.0]}, make_transform(np.eye(3), [0.0, 3.0, 2.0]))
    assert min_clearance(cube, pe) == pytest.approx(math.hypot(2.5, 0.5), abs=1e-9)
    turned = make_transform(so3_exp([0.0, 0.0, math.pi / 4]), [3.0, 0.0, 0.5])
    assert min_clearance(one("cube", {"extents": [1.0, 1.0, 1.0]}, turned), pe) == pytest.approx(
        3.0 - math.sqrt(0.5), abs=1e-9)
    torus = one("torus", {"major_radius": 1.0, "minor_radius": 0.25},
                make_transform(np.eye(3), [0.0, 3.0, 0.5]), (8, 8))
    assert bounding_radius(torus.primitives[0]) == 1.25
    assert min_clearance(torus, pe) == pytest.approx(3.0 - 1.25)  # bounding sphere: lower bound


def test_box_placement_is_random_not_centred():
    offsets = []
    for i in range(200):
        scene, motion = draw(CONFIGS["default"], i)
        offsets.append(to_box_frame(scene, np.zeros((1, 3)))[0] / (scene.box.extents / 2))
    offsets = np.array(offsets)
    assert np.abs(offsets).mean() > 0.25  # uniform over the feasible region would give ~0.5
    assert np.abs(offsets.mean(0)).max() < 0.15  # ... and unbiased


def test_frontal_primitives_are_visible():
    gcfg = CONFIGS["default"]
    K = intrinsics_from_fov(64, 64, 90.0)
    visible = frontal_visible = frontal = total = 0
    for i in range(300):
        scene, _ = draw(gcfg, i)
        n = len(scene.primitives)
        n_front = math.floor(gcfg.scene.frontal_fraction * n + 0.5)
        for j, p in enumerate(scene.primitives):
            c = p.T_world_obj[:3, 3]  # world = camera frame of frame 0
            uv = (K @ c)[:2] / c[2]
            inside = c[2] > 0 and np.all((uv >= -0.5) & (uv <= 63.5))
            visible += inside
            total += 1
            if j < n_front:
                frontal += 1
                frontal_visible += inside
    assert visible / total > 0.6
    assert frontal_visible / frontal > 0.8


def test_sizes_span_small_to_large_apparent_size_independent_of_depth():
    """Objects span metres to tens of metres, their centres from a few metres to past 100 m,
    and their angular size (size / distance) is nearly uncorrelated with their distance, so
    apparent size does not give depth away (the old model, sizes independent of distance,
    gave a correlation of about -0.5)."""
    sizes, dists, angular = [], [], []
    for i in range(300):
        scene, _ = draw(CONFIGS["default"], i)
        for p in scene.primitives:
            d = float(np.linalg.norm(p.T_world_obj[:3, 3]))
            sizes.append(char_size(p))
            dists.append(d)
            angular.append(char_size(p) / d)
    sizes, dists, angular = map(np.array, (sizes, dists, angular))
    assert (sizes < 1.0).mean() > 0.05 and (sizes > 10.0).mean() > 0.05
    assert (dists < 8.0).mean() > 0.1 and (dists > 30.0).mean() > 0.1
    corr = np.corrcoef(np.log(angular), np.log(dists))[0, 1]
    assert abs(corr) < 0.15, corr


def test_box_sizes_reach_past_the_depth_cap():
    """Box sides span tens to hundreds of metres (log-uniform), so some views reach past the
    trainer's 100 m cap, and the walls stay at least wall_margin from the camera."""
    sides = np.concatenate([draw(CONFIGS["default"], i)[0].box.extents for i in range(300)])
    lo, hi = GeneratorConfig().scene.box_extent_range
    assert sides.min() >= lo and sides.max() <= hi
    assert (sides > 200.0).mean() > 0.2 and (sides < 80.0).mean() > 0.2


def test_impossible_box_raises_helpful_error():
    cfg = dataclasses.replace(GeneratorConfig().scene, box_extent_range=(1.0, 1.0))
    with pytest.raises(SceneError, match=r"camera path of 2\.7 m .* extents in \[1, 1\] m "
                                         r"with wall margin 4 m") as info:
        sample_scene(np.random.default_rng(0), cfg, np.array([0.0, 0.0, 2.7]), PALETTE)
    assert isinstance(info.value, ValueError) and "\n" not in str(info.value)


def test_impossible_primitive_raises_helpful_error():
    cfg = dataclasses.replace(GeneratorConfig().scene, primitive_distance_range=(500.0, 600.0),
                              box_extent_range=(40.0, 40.0), frontal_fraction=0.0)
    with pytest.raises(SceneError, match=r"cannot place primitive 0 .*primitive_distance_range="
                                         r"\(500\.0, 600\.0\)") as info:
        sample_scene(np.random.default_rng(0), cfg, np.array([0.0, 0.0, 0.9]), PALETTE)
    assert "\n" not in str(info.value)


def test_empty_palette_raises():
    with pytest.raises(SceneError, match="palette"):
        sample_scene(np.random.default_rng(0), GeneratorConfig().scene, np.zeros(3), ())
