"""The data of the transfer study (:mod:`trainer.studies.transfer`): the source and target
generator configs, the target's texture folder, and the target's footage export.

Target footage = what a user's video with an IMU gives: frames, ``cam.txt`` and
``orientation.txt`` of the target's train/val scenes; depth, ``poses.txt`` and the test scenes
withheld (kept in the generated dataset, for scoring only).
"""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path
from typing import Any

from stillbox_gen.core.config import ConfigError as GenConfigError
from stillbox_gen.core.config import GeneratorConfig

from ..errors import ConfigError

# ----------------------------------------------------------------------------- data


def _generator(preset: str, over: dict[str, Any]) -> GeneratorConfig:
    from stillbox_gen.core.presets import preset_config

    try:
        return preset_config(preset).override(over).validate()
    except GenConfigError as e:
        raise ConfigError(f"study transfer: {e}") from None


def source_config(a: argparse.Namespace) -> GeneratorConfig:
    return _generator(a.source_preset, {
        "seed": a.source_seed, "num_scenes": a.source_scenes, "scene_counts": (),
        "render.resolutions": (a.source_resolution,), "trajectory.num_frames": a.frames,
        "output.split_fractions": (0.9, 0.1, 0.0),
        "output.scenes_per_shard": max(1, min(50, -(-a.source_scenes // 10)))})


def target_config(a: argparse.Namespace, textures: Path) -> GeneratorConfig:
    return _generator(a.source_preset, {
        "seed": a.target_seed, "num_scenes": a.target_scenes, "scene_counts": (),
        "render.resolutions": (a.target_resolution,), "render.hfov_deg": a.target_fov,
        "render.shading": "lit", "render.ambient": a.target_ambient,
        "trajectory.num_frames": a.frames, "trajectory.rotation": "range",
        "trajectory.angular_speed_range": tuple(a.target_angular_speed),
        "trajectory.displacement_range": tuple(a.target_displacement),
        "trajectory.max_heading_deg": a.target_max_heading,
        "output.textures_dir": str(textures), "output.split_fractions": tuple(a.target_split),
        "output.scenes_per_shard": max(1, min(50, -(-a.target_scenes // 10)))})


def write_target_textures(folder: Path, count: int = 10, first_seed: int = 1000) -> Path:
    """``count`` procedural textures (every kind in turn) of seeds from ``first_seed`` as PNGs:
    patterns the bundled bank (photos + seeds 0, 1) never shows. Reused when complete."""
    from PIL import Image

    from stillbox_gen.world.textures import PROC_KINDS, procedural_texture

    names = [(PROC_KINDS[i % len(PROC_KINDS)], first_seed + i // len(PROC_KINDS))
             for i in range(count)]
    if folder.is_dir() and len(list(folder.glob("*.png"))) == count:
        return folder
    stage = folder.with_name(f".{folder.name}.partial-{os.getpid()}")
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    for kind, seed in names:
        Image.fromarray(procedural_texture(kind, seed)).save(stage / f"{kind}_{seed}.png")
    if folder.exists():
        shutil.rmtree(folder)
    os.replace(stage, folder)
    return folder


def generate(cfg: GeneratorConfig, out: Path, a: argparse.Namespace, res: int) -> Path:
    """Generate (or reuse) ``cfg`` into ``out``; returns the resolution root."""
    from .common import generate as generate_set

    ns = argparse.Namespace(gen_workers=a.gen_workers, renderer=a.renderer, resolution=res)
    return generate_set(cfg, out, ns)


def make_footage(dataset: Path, dst: Path, res: int) -> Path:
    """Export the train/val scenes of ``dataset`` as footage: frames, ``cam.txt``,
    ``orientation.txt``; depth (``.npy``), ``poses.txt`` and the test scenes withheld (what a
    user's video with an IMU gives). Staged and renamed: never half-written; reused."""
    from stillbox_gen.tools.export import export_sfmlearner

    if (dst / "train.txt").is_file():
        return dst
    stage = dst.with_name(f"{dst.name}-export")
    export_sfmlearner(dataset, stage, resolution=res, overwrite=stage.exists())
    for name in (stage / "test.txt").read_text().split() if (stage / "test.txt").exists() else []:
        shutil.rmtree(stage / name)
    (stage / "test.txt").unlink(missing_ok=True)
    for f in [*stage.glob("*/*.npy"), *stage.glob("*/poses.txt")]:
        f.unlink()
    if dst.exists():
        shutil.rmtree(dst)
    os.replace(stage, dst)
    return dst
