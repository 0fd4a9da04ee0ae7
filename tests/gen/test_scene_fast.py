"""The refactored scene sampler and camera motion give exactly what the code of commit 9dc385b
gave (scene_reference.py; the motion's straightforward per-frame formulas inline): the same
scene JSON (repr of every float, so -0.0 != 0.0), the same random streams consumed, and the
same poses / rotations / quaternions bytes."""

import json

import numpy as np
import pytest
import scene_reference as ref

from stillbox_gen.core.presets import preset_config
from stillbox_gen.pipeline import build_scene
from stillbox_gen.world import scene as S
from stillbox_gen.world.geometry import make_transform, quat_from_matrix, so3_exp
from stillbox_gen.world.seeding import scene_rngs
from stillbox_gen.world.textures import TextureBank
from stillbox_gen.world.trajectory import sample_motion


def cfg_of(preset: str, n: int, **over):
    return preset_config(preset).override({"num_scenes": n, "output.split_fractions":
                                           (1.0, 0.0, 0.0), **over}).validate()


@pytest.mark.parametrize("preset,n,over", [
    ("stillbox", 60, {}),
    ("stillbox-rot", 30, {"scene.primitive_kinds": ref.PRIMITIVE_KINDS,
                          "scene.num_primitives_range": (0, 40)}),
    ("tiny", 30, {"scene.frontal_fraction": 0.0}),
])
def test_sample_scene_identical_to_reference(preset, n, over):
    cfg = cfg_of(preset, n, **over)
    bank = TextureBank.bundled()
    for i in range(n):
        out = []
        for sampler in (S.sample_scene, ref.sample_scene):
            rngs = scene_rngs(cfg.seed, i)
            motion = sample_motion(rngs.motion, cfg.trajectory)
            palette = bank.palette(rngs.texture, cfg.scene.textures_per_scene)
            scene = sampler(rngs.scene, cfg.scene, motion.path_end(), palette,
                            texture_rng=rngs.texture)
            out.append((json.dumps(scene.to_dict()), rngs.scene.bit_generator.state,
                        rngs.texture.bit_generator.state))
        assert out[0] == out[1], f"{preset} scene {i}"


def test_motion_poses_rotations_quaternions_identical_to_per_frame_formulas():
    for preset in ("stillbox", "stillbox-rot"):
        cfg = cfg_of(preset, 12)
        bank = TextureBank.bundled()
        for i in range(12):
            m = build_scene(cfg, i, bank).motion
            R = np.stack([so3_exp(t * m.angular_velocity) for t in m.times])
            P = np.stack([make_transform(r, c) for r, c in zip(R, m.positions(), strict=True)])
            Q = np.stack([quat_from_matrix(r) for r in R])
            for _ in range(2):  # twice: a cached result must come back unchanged
                for got, want in ((m.rotations(), R), (m.poses(), P), (m.quaternions(), Q)):
                    assert got.dtype == want.dtype and got.tobytes() == want.tobytes()
                    got[...] = 7.0  # callers own what they get
