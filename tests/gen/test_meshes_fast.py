"""The optimised mesh building is byte-identical to the frozen reference (meshes_reference.py,
the code of commit 9dc385b): every array of every mesh of many sampled scenes, bytes compared
(so -0.0 != +0.0), dtypes and shapes too, and the public per-primitive functions alone."""

import meshes_reference as ref
import numpy as np
import pytest

from stillbox_gen.core.config import GeneratorConfig
from stillbox_gen.core.presets import preset_config
from stillbox_gen.pipeline import build_scene
from stillbox_gen.world import meshes
from stillbox_gen.world.geometry import make_transform, random_rotation
from stillbox_gen.world.lighting import direct_light
from stillbox_gen.world.scene import Light
from stillbox_gen.world.textures import TextureBank

FIELDS = ("positions", "uv", "faces", "normals", "light")


def same(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def assert_same_mesh(got, want, what: str) -> None:
    for f in FIELDS:
        assert same(getattr(got, f, None), getattr(want, f, None)), f"{what}: {f} differs"


def assert_same_scene(got: dict, want: dict, what: str) -> None:
    assert list(got) == list(want), what
    for k in want:
        assert_same_mesh(got[k], want[k], f"{what} {k}")


def sampled_scenes(preset: str | None, n: int, **over):
    cfg = preset_config(preset) if preset else GeneratorConfig()
    cfg = cfg.override({"num_scenes": n, "output.split_fractions": (1.0, 0.0, 0.0),
                        **over}).validate()
    bank = TextureBank.bundled()
    return [build_scene(cfg, i, bank).scene for i in range(n)]


@pytest.mark.parametrize("preset,n,over", [
    ("stillbox", 48, {}),
    (None, 12, {"scene.primitive_kinds": ref.PRIMITIVE_KINDS, "scene.light_intensities": (1.0,),
                "scene.torus_segments": (20, 9), "scene.revolve_segments": 7,
                "scene.sphere_segments": (10, 7), "scene.num_primitives_range": (0, 30)}),
])
def test_scene_meshes_byte_identical_to_reference(preset, n, over):
    for i, scene in enumerate(sampled_scenes(preset, n, **over)):
        assert_same_scene(meshes.scene_meshes(scene), ref.scene_meshes(scene), f"scene {i}")


def test_scene_without_lights_or_primitives_and_shared_textures():
    scene = sampled_scenes("stillbox", 2)[1]
    bare = type(scene)(scene.box, (), ())
    assert_same_scene(meshes.scene_meshes(bare), ref.scene_meshes(bare), "no primitives")
    one_tex = type(scene)(type(scene.box)(scene.box.extents, scene.box.T_world_box, ("t",) * 6,
                                          scene.box.texture_scale),
                          tuple(type(p)(p.kind, p.params, p.segments, p.T_world_obj, "t")
                                for p in scene.primitives), scene.lights)
    assert_same_scene(meshes.scene_meshes(one_tex), ref.scene_meshes(one_tex), "one texture")


def test_primitives_box_and_transforms_byte_identical():
    rng = np.random.default_rng(7)
    for _ in range(40):
        a, b = rng.uniform(0.05, 5.0, size=2)
        big, small = max(a, b) * 1.01, min(a, b)
        n = int(rng.integers(3, 60))
        cases = [("cube", {"extents": list(rng.uniform(0.05, 5.0, size=3))}, ()),
                 ("sphere", {"radius": a}, (n, int(rng.integers(3, 30)))),
                 ("cone", {"radius": a, "height": b}, (n,)),
                 ("cylinder", {"radius": a, "height": b}, (n,)),
                 ("torus", {"major_radius": big, "minor_radius": small},
                  (n, int(rng.integers(3, 30))))]
        for kind, params, seg in cases:
            assert_same_mesh(meshes.primitive_mesh(kind, params, seg),
                             ref.primitive_mesh(kind, params, seg), kind)
        T = make_transform(random_rotation(rng), rng.normal(size=3) * 10)
        ext, tex = rng.uniform(2.0, 40.0, size=3), [f"w{k}" for k in range(6)]
        for (t1, m1), (t2, m2) in zip(meshes.box_meshes(ext, T, tex, a),
                                      ref.box_meshes(ext, T, tex, a), strict=True):
            assert t1 == t2
            assert_same_mesh(m1, m2, "wall")
        parts = [ref.primitive_mesh(k, p, s) for k, p, s in cases]
        Ts = [make_transform(random_rotation(rng), rng.normal(size=3) * 10) for _ in parts]
        assert_same_mesh(meshes.merge_transformed(parts, Ts), ref.merge_transformed(parts, Ts),
                         "merge_transformed")
        assert_same_mesh(meshes.transform_mesh(parts[2], Ts[0]),
                         ref.transform_mesh(parts[2], Ts[0]), "transform_mesh")
        lights = [Light(d / np.linalg.norm(d), w) for d, w in
                  zip(rng.normal(size=(3, 3)), (0.5, 0.3, 0.2), strict=True)]
        nrm = parts[4].normals
        assert same(direct_light(nrm, lights), ref.direct_light(nrm, lights))


def test_merge_transformed_of_float64_int64_meshes_and_of_nothing():
    """MeshData does not force dtypes: float64 arrays and int64 faces merge as before."""
    rng = np.random.default_rng(3)
    arrays = (rng.normal(size=(5, 3)), rng.normal(size=(5, 2)), np.array([[0, 1, 2], [2, 3, 4]]),
              rng.normal(size=(5, 3)))
    Ts = [make_transform(random_rotation(rng), rng.normal(size=3)) for _ in range(2)]
    assert_same_mesh(meshes.merge_transformed([meshes.MeshData(*arrays)] * 2, Ts),
                     ref.merge_transformed([ref.MeshData(*arrays)] * 2, Ts), "float64 parts")
    assert_same_mesh(meshes.merge_transformed([], []), ref.merge_transformed([], []), "empty")
