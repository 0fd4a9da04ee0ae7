"""Materials: drawn from their own stream (geometry untouched), stored per primitive, shared as
configured; the material shader's known answers (exposure and gamma on a lit wall, mirrors that
reflect the right wall of the box through the cube map), depth independent of the material,
matte mode on format 3's program."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stillbox_gen.core.config import ConfigError
from stillbox_gen.core.presets import preset_config
from stillbox_gen.gl.renderer import PyrenderRenderer
from stillbox_gen.pipeline import build_scene
from stillbox_gen.world.geometry import make_transform
from stillbox_gen.world.instances import scene_draws
from stillbox_gen.world.materials import Material, sample_materials
from stillbox_gen.world.meshes import scene_meshes
from stillbox_gen.world.scene import Box, Light, Primitive, Scene, SceneError
from stillbox_gen.world.textures import TextureBank

WALL_RGB = [(200, 30, 30), (30, 200, 30), (30, 30, 200), (200, 200, 30), (200, 30, 200),
            (30, 200, 200)]  # walls -x, +x, -y, +y, -z, +z
K = np.array([[64.0, 0, 64], [0, 64.0, 64], [0, 0, 1]])


def cfg_of(**over):
    return preset_config("stillbox").override({"num_scenes": 40, **over}).validate()


def solid_textures(tid: str) -> np.ndarray:
    img = np.empty((8, 8, 3), np.uint8)
    img[:] = WALL_RGB[int(tid[1:])] if tid.startswith("w") else (128, 128, 128)
    return img


def box_scene(prims=(), lights=()) -> Scene:
    box = Box([40.0, 40.0, 40.0], np.eye(4), tuple(f"w{i}" for i in range(6)), 40.0)
    return Scene(box, tuple(prims), tuple(lights))


def test_materials_leave_geometry_and_textures_alone_and_are_stored():
    bank = TextureBank.bundled()
    for i in range(8):
        a = build_scene(cfg_of(), i, bank)
        b = build_scene(cfg_of(**{"materials.kind_shares": (0.0, 0.0, 0.0, 1.0)}), i, bank)
        assert a.motion.poses().tobytes() == b.motion.poses().tobytes()
        assert a.scene.box == b.scene.box
        for p, q in zip(a.scene.primitives, b.scene.primitives, strict=True):
            assert p.T_world_obj.tobytes() == q.T_world_obj.tobytes() and p.params == q.params
            assert p.texture == q.texture and q.material.kind == "mirror"
        d = a.scene.to_dict()
        assert all("material" in p for p in d["primitives"])
        assert Scene.from_dict(json.loads(json.dumps(d))) == a.scene  # exact round trip
        # walls and objects draw photos only unless procedural textures are asked for
        assert not any(t.startswith("proc:") for t in a.scene.box.textures)


def test_kind_shares_and_ranges():
    cfg = cfg_of().materials
    mats = sample_materials(np.random.default_rng(0), cfg, 4000)
    got = np.array([[m.kind == k for k in ("textured", "plain", "glossy", "mirror")]
                    for m in mats]).mean(0)
    assert np.abs(got - np.array(cfg.kind_shares)).max() < 0.03, got
    for m in mats:
        if m.kind == "glossy":
            assert cfg.glossy_roughness_range[0] <= m.roughness <= cfg.glossy_roughness_range[1]
            assert cfg.glossy_f0_range[0] <= m.f0 <= cfg.glossy_f0_range[1] and not m.metal
        if m.kind == "mirror":
            assert m.metal and m.reflection and max(m.color) <= cfg.mirror_f0_range[1] + 1e-9
        if m.kind == "plain":
            assert not m.textured and not m.reflection
    # a primitive's material does not depend on how many others there are
    first = sample_materials(np.random.default_rng(5), cfg, 3)
    assert sample_materials(np.random.default_rng(5), cfg, 30)[:3] == first
    assert all(m.kind == "matte" for m in sample_materials(
        np.random.default_rng(0), cfg_of(**{"materials.mode": "matte"}).materials, 5))


def test_scene_dicts_without_materials_read_and_bad_ones_refused():
    scene = build_scene(cfg_of(), 0, TextureBank.bundled()).scene
    d = scene.to_dict()
    for p in d["primitives"]:
        del p["material"]  # a format 1-3 scene
    assert all(p.material is None for p in Scene.from_dict(d).primitives)
    d["primitives"][0]["material"] = {"kind": "velvet"}
    with pytest.raises(SceneError, match="malformed material"):
        Scene.from_dict(d)


@pytest.mark.parametrize("over,key", [
    ({"materials.kind_shares": (0.5, 0.5, 0.5, 0.0)}, "materials.kind_shares"),
    ({"materials.mode": "shiny"}, "materials.mode"),
    ({"materials.exposure": 0.0}, "materials.exposure"),
    ({"materials.environment_size": 100}, "materials.environment_size"),
    ({"render.shading": "flat"}, "render.shading"),
])
def test_bad_material_config_names_the_field(over, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        cfg_of(**over)


@pytest.fixture(scope="module")
def gl():
    r = PyrenderRenderer(solid_textures, shading="lit", ambient=0.5)
    yield r
    r.close()


def render(gl, scene, cfg):
    """128 px from the origin looking down +z, the cube map seen from the origin too."""
    meshes = scene_draws(scene, cfg, np.zeros(3))
    return gl.render(meshes, np.eye(4), K, 128, 128)


def test_lit_wall_is_exposure_times_light_in_linear_light_then_gamma_2(gl):
    light = Light(np.array([0.0, 0.0, -1.0]), 1.0)  # towards -z: lights the +z wall head-on
    for amb, exp in ((0.35, 2.2), (0.2, 1.0)):
        cfg = cfg_of(**{"materials.ambient": amb, "materials.exposure": exp}).materials
        rgb, depth = render(gl, box_scene(lights=[light]), cfg)
        want = 255 * np.sqrt(np.clip(exp * (np.array(WALL_RGB[5]) / 255) ** 2, 0, 1))
        assert np.abs(rgb[64, 64].astype(float) - want).max() <= 2.0, (rgb[64, 64], want)
        assert depth[64, 64] == pytest.approx(20.0, rel=1e-6)


def mirror(T) -> Primitive:
    chrome = Material("mirror", (1.0, 1.0, 1.0), False, 0.002, 1.0, metal=True, reflection=True)
    return Primitive("cube", {"extents": [4.0, 4.0, 4.0]}, (), T, "w0", chrome)


def test_mirrors_reflect_the_wall_their_normal_sends_the_view_to(gl):
    """Unlit (no lights): walls show their colour, a perfect metal mirror shows the cube map.
    A mirror facing the camera reflects the wall behind it (-z); one turned 45 degrees about y
    (x) shows the -x and +x walls on its two visible faces; about x, the -y and +y walls."""
    cfg = cfg_of(**{"materials.exposure": 1.0}).materials
    s = np.sqrt(0.5)
    cases = [(np.eye(3), [((0, 0, -1), 4)]),
             (np.array([[s, 0, s], [0, 1, 0], [-s, 0, s]]), [((-s, 0, -s), 0), ((s, 0, -s), 1)]),
             (np.array([[1, 0, 0], [0, s, -s], [0, s, s]]), [((0, -s, -s), 2), ((0, s, -s), 3)])]
    for R, faces in cases:
        T = make_transform(R, np.array([0.0, 0.0, 12.0]))
        rgb, _ = render(gl, box_scene([mirror(T)]), cfg)
        for n, wall in faces:
            p = np.array([0.0, 0.0, 12.0]) + 2.0 * np.array(n)  # the face centre
            u, v = (K @ (p / p[2]))[:2]
            px = rgb[int(round(v)), int(round(u))].astype(int)
            assert np.abs(px - WALL_RGB[wall]).max() <= 6, (R.tolist(), n, px, WALL_RGB[wall])


def test_depth_does_not_depend_on_the_material(gl):
    cfg = cfg_of()
    spec = build_scene(cfg, 3, TextureBank.bundled())
    bank = TextureBank.bundled()
    r = PyrenderRenderer(bank.get, shading="lit", ambient=cfg.render.ambient)
    try:
        meshes = scene_meshes(spec.scene)
        shaded = scene_draws(spec.scene, cfg.materials, 0.5 * spec.motion.path_end())
        T = spec.motion.poses()[4]
        K64 = np.array([[32.0, 0, 32], [0, 32.0, 32], [0, 0, 1]])
        rgb_m, depth_m = r.render(meshes, T, K64, 64, 64)
        rgb_s, depth_s = r.render(shaded, T, K64, 64, 64)
        rgb_m2, _ = r.render(meshes, T, K64, 64, 64)  # back to the matte program
    finally:
        r.close()
    # The material program puts each template's vertices in the world on the GPU (float32),
    # the matte program draws the CPU's float64 world positions rounded to float32: the same
    # surfaces to float32 rounding, not always the same bits.
    hit = depth_m > 0
    assert np.array_equal(hit, depth_s > 0) and hit.mean() > 0.999
    rel = np.abs(depth_s[hit].astype(np.float64) - depth_m[hit]) / depth_m[hit]
    assert rel.max() <= 1e-4 and np.median(rel) <= 1e-6, (rel.max(), np.median(rel))
    assert rgb_m2.tobytes() == rgb_m.tobytes() and rgb_s.tobytes() != rgb_m.tobytes()


def test_materials_flag_selects_the_mode(tmp_path, capsys):
    from stillbox_gen.cli import main

    for flag, mode in ((["--materials", "matte"], "matte"), ([], "original")):
        assert main(["generate", "--preset", "tiny", "--out", str(tmp_path / "x"),
                     "--print-config", *flag]) == 0
        assert json.loads(capsys.readouterr().out)["materials"]["mode"] == mode
    assert main(["generate", "--preset", "tiny", "--out", str(tmp_path / "y"),
                 "--set", "materials.kind_shares=1,1,0,0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "materials.kind_shares" in err[0]
    assert not (tmp_path / "y").exists()
