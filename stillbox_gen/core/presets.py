"""Named presets: partial configs applied on top of the defaults in :mod:`config`.

Every preset draws scenes from the same world, the defaults of ``SceneConfig`` (calibrated to
measure like the original Still Box: docs/scenes.md), lit by world-fixed lights; they differ in
counts, sequence length, rotation and splits:

- ``tiny``: the CI / smoke-test set, a small version of that world (16 scenes, 6 frames, 8-12
  primitives, 64 px, rotation on, npy depth; well under a minute on one core).
- ``stillbox``: the original Still Box v1 (90° FOV, 10 frames, no rotation, 0.1 m/frame, 90/10
  train/val by scene). ``--full`` selects the original scene counts per resolution
  (:data:`FULL_SCENE_COUNTS`).
- ``stillbox-rot``: the paper's updated version (20 frames, random constant rotation).
"""

from __future__ import annotations

from typing import Any

from .config import ConfigError, GeneratorConfig

# Scene counts of the original release, per resolution (docs/format.md, "The original Still Box").
FULL_SCENE_COUNTS = {64: 80_000, 128: 16_000, 256: 3_200, 512: 3_200}

PRESETS: dict[str, dict[str, Any]] = {
    "tiny": {
        "num_scenes": 16,
        "scene.num_primitives_range": (8, 12),
        "trajectory.num_frames": 6,
        "trajectory.rotation": "range",
        "trajectory.angular_speed_range": (0.0, 0.5),
        "render.resolutions": (64,),
        "output.scenes_per_shard": 4,
        "output.depth_format": "npy",
    },
    "stillbox": {
        "num_scenes": 1000,
        "trajectory.num_frames": 10,
        "trajectory.rotation": "off",
        "trajectory.displacement_range": (0.1, 0.1),
        "render.hfov_deg": 90.0,
        "render.resolutions": (64,),
        "output.split_fractions": (0.9, 0.1, 0.0),
    },
    "stillbox-rot": {
        "num_scenes": 1000,
        "trajectory.num_frames": 20,
        "trajectory.rotation": "range",
        "trajectory.angular_speed_range": (0.0, 0.5),
        "render.hfov_deg": 90.0,
        "render.resolutions": (64,),
        "output.split_fractions": (0.9, 0.1, 0.0),
    },
}


def preset_config(name: str) -> GeneratorConfig:
    """The resolved, validated config of preset ``name``."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}: choose from {', '.join(PRESETS)}")
    return GeneratorConfig().override(PRESETS[name]).validate()
