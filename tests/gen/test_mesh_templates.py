"""Mesh templates and scene draws (the material program's geometry) against the mesh builders.

The templates (world/mesh_templates.py) must stand for exactly the meshes the builders make
(world/mesh_primitives.py): evaluated in float64 with a primitive's coefficients they give its
positions, normals and UVs to float32 rounding, with the same faces. On the GPU, depth of a
sampled scene drawn from templates must match an embree ray caster on the CPU-built world
meshes (meshes.scene_meshes: float64 transforms, an independent path).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from test_depth_raycast import check_depth, raycast_depth  # noqa: E402

from stillbox_gen import pipeline  # noqa: E402
from stillbox_gen.core.presets import preset_config  # noqa: E402
from stillbox_gen.factories import make_renderer  # noqa: E402
from stillbox_gen.world.instances import WALLS, scene_draws  # noqa: E402
from stillbox_gen.world.mesh_templates import evaluate  # noqa: E402
from stillbox_gen.world.meshes import scene_meshes  # noqa: E402
from stillbox_gen.world.primitives import KINDS, primitive_mesh  # noqa: E402
from stillbox_gen.world.textures import TextureBank  # noqa: E402

ALL_KINDS = ("cube", "sphere", "cone", "torus", "cylinder")


def _cfg(**over):
    return preset_config("stillbox").override(
        {"num_scenes": 3, "output.split_fractions": (1.0, 0.0, 0.0), **over}).validate()


def _params(kind: str, rng: np.random.Generator) -> dict:
    size = float(rng.uniform(0.05, 30.0))
    return KINDS[kind].params_of(*KINDS[kind].shape(size, float(rng.uniform()))[:2])


@pytest.mark.parametrize("kind,segments", [
    ("cube", ()), ("sphere", (48, 24)), ("sphere", (7, 5)), ("cone", (48,)), ("cone", (3,)),
    ("torus", (48, 24)), ("torus", (9, 4)), ("cylinder", (48,)), ("cylinder", (5,))])
def test_template_evaluates_to_the_builders_mesh(kind, segments):
    rng = np.random.default_rng([7, len(segments), sum(segments)])
    rec = KINDS[kind]
    for _ in range(25):
        params = _params(kind, rng)
        mesh = primitive_mesh(kind, params, segments)
        s, t = rec.coefficients(params, segments)
        got = evaluate(rec.template(segments), s, t)
        assert np.array_equal(got.faces, mesh.faces)
        scale = float(np.abs(mesh.positions).max())
        assert np.abs(got.positions - mesh.positions).max() <= 2e-6 * scale, params
        assert np.abs(got.normals - mesh.normals).max() <= 1e-5, params
        assert np.abs(got.uv - mesh.uv).max() <= 1e-5 * max(1.0, np.abs(mesh.uv).max()), params


def test_unequal_cube_has_no_template_and_is_drawn_from_its_own_mesh():
    assert KINDS["cube"].coefficients({"extents": [1.0, 2.0, 3.0]}, ()) is None
    cfg = _cfg()
    spec = pipeline.build_scene(cfg, 0, TextureBank.bundled())
    p = spec.scene.primitives[0]
    odd = type(p)("cube", {"extents": [1.0, 2.0, 3.0]}, (), p.T_world_obj, p.texture, p.material)
    scene = type(spec.scene)(**{**spec.scene.__dict__, "primitives": (odd,)})
    d = scene_draws(scene, cfg.materials, np.zeros(3))
    (prim,) = [x for x in d.draws if x.object_id == 1]
    assert prim.template == ("scene", 0)
    baked = evaluate(d.templates[prim.template], prim.object[6], prim.object[7])
    assert np.array_equal(baked.positions, primitive_mesh("cube", odd.params).positions)


def test_scene_draws_share_templates_order_front_to_back_and_number_objects():
    cfg = _cfg(**{"scene.primitive_kinds": ALL_KINDS})
    bank = TextureBank.bundled()
    seen: dict = {}
    for i in range(3):
        spec = pipeline.build_scene(cfg, i, bank)
        origin = 0.5 * spec.motion.path_end()
        d = scene_draws(spec.scene, cfg.materials, origin)
        prims = spec.scene.primitives
        walls = [x for x in d.draws if x.object_id == 0]
        assert [x.template for x in walls] == [WALLS] * 6 and d.draws[-6:] == tuple(walls)
        assert d.environment == tuple(walls)  # environment_objects off: the box alone
        objs = d.draws[:-6]
        assert sorted(x.object_id for x in objs) == list(range(1, len(prims) + 1))
        dist = [np.linalg.norm(prims[x.object_id - 1].T_world_obj[:3, 3] - origin) for x in objs]
        assert dist == sorted(dist)
        for x in objs:
            p = prims[x.object_id - 1]
            assert x.texture == p.texture
            assert np.array_equal(x.material, p.material.attributes())
            assert np.allclose(x.object[:3], p.T_world_obj[:3], atol=1e-6)
            tpl = d.templates[x.template]
            assert tpl is seen.setdefault(x.template, tpl)  # one template per kind, cached
        assert sum(x.count for x in d.draws) == sum(
            m.num_faces for m in scene_meshes(spec.scene).values())
    assert {k[1] for k in seen} == set(ALL_KINDS)


def test_depth_of_template_draws_matches_raycast_on_cpu_meshes():
    """Every kind, materials on, moved and turned camera: the material program's depth against
    the ray caster on the world meshes meshes.scene_meshes builds in float64."""
    cfg = _cfg(**{"scene.primitive_kinds": ALL_KINDS, "trajectory.rotation": "fixed",
                  "trajectory.angular_speed": 1.0})
    bank = TextureBank.bundled()
    renderer = make_renderer("gl", cfg, bank)
    W = 96
    f = W / 2
    K = np.array([[f, 0, W / 2], [0, f, W / 2], [0, 0, 1.0]])
    try:
        for i in range(2):
            spec = pipeline.build_scene(cfg, i, bank)
            geometry = pipeline.scene_geometry(cfg, spec)
            assert not isinstance(geometry, dict)
            T = spec.motion.poses()[-1]
            _, depth = renderer.render(geometry, T, K, W, W)
            check_depth(depth, raycast_depth(scene_meshes(spec.scene), T, f, W, W))
    finally:
        renderer.close()


def test_wall_draws_evaluate_to_box_meshes():
    """The walls template, scaled and placed per scene, is meshes.box_meshes' six walls (world
    frame: positions, normals and UVs, the same faces)."""
    from stillbox_gen.world.meshes import box_meshes

    cfg = _cfg()
    bank = TextureBank.bundled()
    for i in range(3):
        box = pipeline.build_scene(cfg, i, bank).scene.box
        d = scene_draws(pipeline.build_scene(cfg, i, bank).scene, cfg.materials, np.zeros(3))
        walls = [x for x in d.draws if x.object_id == 0]
        ref = box_meshes(box.extents, box.T_world_box, box.textures, box.texture_scale)
        for k, (x, (tex, m)) in enumerate(zip(walls, ref, strict=True)):
            assert x.texture == tex and (x.first, x.count) == (2 * k, 2)
            obj = x.object.astype(np.float64)
            local = evaluate(d.templates[x.template], obj[6], obj[7])
            v = slice(4 * k, 4 * k + 4)
            pos = local.positions[v].astype(np.float64) @ obj[:3, :3].T + obj[:3, 3]
            nrm = local.normals[v].astype(np.float64) @ obj[3:6, :3].T
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
            assert np.abs(pos - m.positions).max() <= 1e-5 * np.abs(m.positions).max()
            assert np.abs(nrm - m.normals).max() <= 1e-6
            assert np.abs(local.uv[v] - m.uv).max() <= 1e-5 * np.abs(m.uv).max()
            assert np.array_equal(local.faces[2 * k:2 * k + 2] - 4 * k, m.faces)

