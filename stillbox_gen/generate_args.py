"""``stillbox-gen generate``'s command line -> a validated :class:`GeneratorConfig`.

Precedence: the ``--preset``, then a ``--config`` file (a full or partial config, or a
``dataset.json``: its ``config``), then the named flags (``--frames``, ``--fov``, ...), then
``--set key=value`` overrides. The dotted keys and their types are the config dataclasses'
(:func:`stillbox_gen.core.dataclass_io.override`, the engine the trainer's config uses too). Bad
input is one line (:class:`UsageError` for the command line, :class:`ConfigError` for a
value).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from .boundary import UsageError
from .core.config import GeneratorConfig
from .core.dataclass_io import deep_merge, parse_value, read_json_object
from .factories import RENDERER_CHOICES


def add_generate_flags(p: argparse.ArgumentParser) -> None:
    """The flags of ``stillbox-gen generate``."""
    p.add_argument("--preset", default="tiny",
                   help="tiny | stillbox | stillbox-rot (default: tiny)")
    p.add_argument("--config", type=Path,
                   help="JSON file: full or partial config, applied after the preset")
    p.add_argument("--out", type=Path, required=True, help="output dataset directory")
    p.add_argument("--seed", type=int, help="base seed (scene i draws from (seed, i))")
    p.add_argument("--scenes", type=int, help="number of scenes (at every resolution)")
    p.add_argument("--full", action="store_true",
                   help="original release counts per resolution: 80000/16000/3200/3200 at "
                        "64/128/256/512")
    p.add_argument("--resolutions", type=int, nargs="+", help="square image sizes, e.g. 64 128")
    p.add_argument("--frames", type=int, help="frames per scene")
    p.add_argument("--time-step", type=float, help="seconds between frames")
    p.add_argument("--displacement", type=float, nargs="+", metavar="M",
                   help="metres per frame: one value (fixed) or MIN MAX")
    p.add_argument("--max-heading", type=float, metavar="DEG",
                   help="largest angle between the motion and frame 0's optical axis "
                        "(180 = any direction, the default; 30 = mostly forward)")
    p.add_argument("--rotation", choices=["off", "range", "fixed"], help="rotation mode")
    p.add_argument("--angular-speed", type=float, nargs="+", metavar="RAD_S",
                   help="rad/s: one value with --rotation fixed, MIN MAX with --rotation range")
    p.add_argument("--fov", type=float, help="horizontal field of view, degrees")
    p.add_argument("--materials", choices=["original", "matte"],
                   help="original = the original Still Box's look (default: textured, plain, "
                        "glossy and mirror objects, calibrated exposure; docs/scenes.md), "
                        "matte = format 3's Lambertian look (brightness constancy holds)")
    p.add_argument("--shading", choices=["flat", "lit"],
                   help="with --materials matte: lit = Lambertian, lights fixed in the world "
                        "(default; brightness constancy holds), flat = unlit texture colour")
    p.add_argument("--backend", choices=["auto", "egl", "osmesa"],
                   help="OpenGL platform (env STILLBOX_GL also works)")
    p.add_argument("--image-format", choices=["jpg", "png"])
    p.add_argument("--jpeg-quality", type=int)
    p.add_argument("--jpeg-encoder", choices=["simplejpeg", "pillow"],
                   help="simplejpeg (default: libjpeg-turbo, ~3.7x faster than Pillow at 64 "
                        "px) or pillow (the bytes of format 1-2 datasets); recorded in "
                        "dataset.json")
    p.add_argument("--depth-format", choices=["npy", "exr"],
                   help="npy (what the original loaders read) or exr (OpenEXR float32; "
                        "see --exr-compression)")
    p.add_argument("--exr-compression", choices=["zip", "pxr24"],
                   help="with --depth-format exr: zip (lossless, default; about the size of "
                        ".npy) or pxr24 (lossy, relative error < 1.5e-5; 2.6x smaller than .npy "
                        "at 64 px, 7.1x at 512)")
    p.add_argument("--scenes-per-shard", type=int)
    p.add_argument("--outputs", metavar="LIST",
                   help="extra exact ground truth beside each frame, comma-separated: flow "
                        "(forward optical flow to the next frame), normals (camera frame), "
                        "instances (0 = walls, 1..N = primitives); docs/format.md")
    p.add_argument("--textures", type=Path, help="folder of your own photos to texture scenes with")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any config field, e.g. --set scene.num_primitives_range=10,20 "
                        "(repeatable)")
    p.add_argument("--workers", type=int,
                   help="worker processes (local) or CPUs of a local Ray (default: all cores)")
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local processes (default) or Ray tasks (pip install 'ray[default]')")
    p.add_argument("--ray-address", metavar="ADDR",
                   help="join a running Ray cluster (e.g. auto, ray://head:10001); implies "
                        "--executor ray")
    p.add_argument("--ray-timeout", type=float, default=30.0, metavar="S",
                   help="give up joining --ray-address after this many seconds (default 30)")
    p.add_argument("--gpus-per-task", type=float, default=0.0, metavar="G",
                   help="Ray only: GPUs per shard task (each renders on its GPU via EGL)")
    p.add_argument("--no-space-check", action="store_true",
                   help="skip the free-space check before starting")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar or progress lines")
    p.add_argument("--progress-every", type=float, default=30.0, metavar="SECONDS",
                   help="when stdout is not a terminal (nohup, a scheduler, > log): a plain "
                        "progress line every SECONDS (default 30)")
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    p.add_argument("--renderer", choices=RENDERER_CHOICES, default="gl",
                   help=argparse.SUPPRESS)


def resolve_config(args: argparse.Namespace) -> GeneratorConfig:
    """Preset, then --config file, then individual flags, then --set overrides."""
    from .core.presets import FULL_SCENE_COUNTS, preset_config

    cfg = preset_config(args.preset)
    if args.config is not None:
        data = read_json_object(args.config, "--config", UsageError)
        data = data.get("config", data)  # accept a dataset.json too
        if not isinstance(data, dict):
            raise UsageError(f"--config {args.config}: its \"config\" must be a JSON object")
        cfg = GeneratorConfig.from_dict(deep_merge(cfg.to_dict(), data))
    ov: dict = {}
    if args.seed is not None:
        ov["seed"] = args.seed
    if args.scenes is not None:
        ov["num_scenes"] = args.scenes
    if args.resolutions:
        ov["render.resolutions"] = tuple(args.resolutions)
    if args.full:
        res = tuple(args.resolutions or FULL_SCENE_COUNTS)
        unknown = [r for r in res if r not in FULL_SCENE_COUNTS]
        if unknown:
            raise UsageError(f"--full knows counts for {sorted(FULL_SCENE_COUNTS)} only, "
                             f"not {unknown}")
        ov["render.resolutions"] = res
        ov["scene_counts"] = tuple(FULL_SCENE_COUNTS[r] for r in res)
        ov["num_scenes"] = max(ov["scene_counts"])
    for flag, key in [("frames", "trajectory.num_frames"), ("time_step", "trajectory.time_step"),
                      ("rotation", "trajectory.rotation"),
                      ("max_heading", "trajectory.max_heading_deg"), ("fov", "render.hfov_deg"),
                      ("shading", "render.shading"), ("backend", "render.backend"),
                      ("materials", "materials.mode"),
                      ("image_format", "output.image_format"),
                      ("jpeg_quality", "output.jpeg_quality"),
                      ("jpeg_encoder", "output.jpeg_encoder"),
                      ("depth_format", "output.depth_format"),
                      ("exr_compression", "output.exr_compression"),
                      ("scenes_per_shard", "output.scenes_per_shard")]:
        if getattr(args, flag) is not None:
            ov[key] = getattr(args, flag)
    if args.outputs is not None:
        ov["output.outputs"] = tuple(n.strip() for n in args.outputs.split(",") if n.strip())
    if args.textures is not None:
        ov["output.textures_dir"] = os.path.realpath(args.textures)  # never raises on loops
    if args.displacement:
        ov["trajectory.displacement_range"] = _one_or_two("--displacement", args.displacement)
    if args.angular_speed:
        vals = _one_or_two("--angular-speed", args.angular_speed)
        mode = args.rotation or ("fixed" if len(args.angular_speed) == 1 else "range")
        ov["trajectory.rotation"] = mode
        if mode == "fixed":
            if len(args.angular_speed) != 1:
                raise UsageError("--rotation fixed takes one --angular-speed value")
            ov["trajectory.angular_speed"] = vals[0]
        else:
            ov["trajectory.angular_speed_range"] = vals
    for item in args.set:
        if "=" not in item:
            raise UsageError(f"--set expects KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        ov[key.strip()] = parse_value(value)
    return cfg.override(ov).validate()


def _one_or_two(flag: str, vals: list[float]) -> tuple[float, float]:
    if len(vals) not in (1, 2):
        raise UsageError(f"{flag} takes one or two values, got {len(vals)}")
    return (vals[0], vals[-1])
