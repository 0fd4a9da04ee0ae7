"""The dataset card: ``<out>/README.md``, written by ``generate`` once the index is complete.

It tells someone who finds the folder without this project what it holds, and is a Hugging
Face Hub dataset card as it stands: a YAML header (licence, ``task_categories``,
``size_categories``, tags, ``configs`` per resolution with ``data_files`` per split:
:mod:`stillbox_gen.dataset.card_parts`), then sections for the structure (scenes / frames per
resolution and split, the files), the fields with their units and frames, how to read it, how
it was made (command with portable paths, config, seed, renderer and library versions from
``dataset.json["environment"]``), limitations, licence (the data's and each bundled
texture's) and citation. Exports carry a card made from this one
(:mod:`stillbox_gen.tools.export_card`). No absolute path, user name or host is written.

It lives in the dataset root, beside ``dataset.json``, never in a resolution root (the original
loaders take every sub-folder of a resolution root for a shard, and our verify accepts only
split lists and shards there). Like ``dataset.json`` it is outside the byte-identical guarantee
of the resolution roots: it records the command line (``--workers`` and the like included).
Split counts come from the split lists on disk, so the card says what the loaders will read.
"""

from __future__ import annotations

import json
from pathlib import Path

from . import __version__
from .core.config import GeneratorConfig
from .dataset import card_parts as parts
from .dataset import index
from .dataset.card_parts import CARD_FILE, CARD_TITLE
from .dataset.writer import atomic_write_text
from .pipeline import scene_counts, shard_scenes

__all__ = ["CARD_FILE", "card_text", "write_card", "split_counts"]

FIELDS = [  # (key in metadata.json["scenes"][i], meaning, unit)
    ("imgs", "RGB file names of the scene's frames, in frame order", "-"),
    ("depth", "depth file names, aligned with `imgs`", "-"),
    ("speed", "camera velocity `[vx, vy, vz]`, world frame (= frame 0's camera frame)", "m/s"),
    ("time_step", "time between consecutive frames", "s"),
    ("length", "number of frames", "-"),
    ("orientation", "`[]` without rotation, else one `[w, x, y, z]` quaternion of "
                    "`R_world_cam` per frame", "-"),
    ("angular_velocity", "`w`: `R_world_cam(t) = exp(t [w]x)`, world frame", "rad/s"),
    ("poses", "per frame the 4x4 `T_world_cam` (camera-to-world); frame 0 is the identity",
     "m"),
    ("intrinsics", "3x3 K: `f = W / (2 tan(hfov/2))`, principal point `(W/2, H/2)`", "px"),
    ("displacement_per_frame", "norm of `speed` times `time_step`", "m"),
    ("depth_kind", "`\"z\"`: planar depth along the optical axis (not range)", "-"),
    ("scene_index", "global scene index `i` (scene i depends only on `(seed, i)`)", "-"),
    ("seed", "the run's base seed", "-"),
    ("scene", "the full scene description: every primitive (kind, size, tessellation, "
              "transform, texture id), the walls and the world-fixed lights, enough to "
              "re-render or ray-cast it", "m"),
]

EXTRA_FIELDS = {  # output.outputs -> (file pattern, meaning), docs/format.md "Extra outputs"
    "flow": ("Flow_<scene>_<frame>.npy", "forward optical flow to frame k+1, `(H, W, 2) "
             "float32` pixels (du right, dv down), exact from depth and poses for the static "
             "scene; one file per frame but the last"),
    "normals": ("Normals_<scene>_<frame>.npy", "unit surface normals, `(H, W, 3) float32`, "
                "the frame's camera frame (OpenCV axes), towards the camera; 0 = no surface"),
    "instances": ("Instances_<scene>_<frame>.png", "16-bit PNG of instance ids: 0 = walls, "
                  "i + 1 = primitive i of `scene`, 65535 = no surface"),
}


def split_counts(cfg: GeneratorConfig, out: Path) -> dict[int, dict[str, int]]:
    """Scenes per split at each resolution, from the split lists on disk."""
    counts: dict[int, dict[str, int]] = {}
    for r in cfg.render.resolutions:
        counts[r] = {}
        for s in index.SPLITS:
            f = Path(out) / str(r) / f"{s}.txt"
            names = f.read_text().split() if f.is_file() else []
            counts[r][s] = sum(len(shard_scenes(cfg, int(n), r)) for n in names)
    return counts


def _depth_text(cfg: GeneratorConfig) -> str:
    o = cfg.output
    if o.depth_format == "npy":
        return ("`Depth_<scene>_<frame>.npy`: `(H, W) float32` z-depth in metres, read with "
                "`numpy.load` (what the original Still Box loaders read).")
    if o.exr_compression == "pxr24":
        how = ("PXR24 compression: lossy, each value rounded to 24 bits, relative error "
               "< 1.5e-5 (1.5 mm at 100 m)")
    else:
        how = "ZIP compression: lossless"
    return (f"`Depth_<scene>_<frame>.exr`: OpenEXR, one float32 channel `Z` = z-depth in "
            f"metres, {how}. Read with the `OpenEXR` package or "
            "`stillbox_gen.dataset.index.load_depth` (the original loaders read only `.npy`).")


def native_configs(cfg: GeneratorConfig, out: Path) -> list[dict]:
    """Hub ``configs``: one per resolution, ``data_files`` per split = the RGB frames of the
    split's shards (from the split lists on disk). The Hub's image viewer shows the frames;
    depth, poses and intrinsics are read with the loaders (below)."""
    configs = []
    for r in cfg.render.resolutions:
        files = []
        for s in index.SPLITS:
            f = Path(out) / str(r) / f"{s}.txt"
            names = f.read_text().split() if f.is_file() else []
            if names:
                files.append({"split": s, "path": [f"{r}/{n}/RGB_*.{cfg.output.image_format}"
                                                   for n in names]})
        if files:
            configs.append({"config_name": str(r), "data_files": files, "drop_labels": True})
    return configs


def _environment(out: Path) -> dict:
    try:
        info = json.loads((Path(out) / index.DATASET_FILE).read_text())
    except (OSError, ValueError):
        return {}
    env = info.get("environment") if isinstance(info, dict) else None
    return env if isinstance(env, dict) else {}


def made_with_lines(out: Path) -> list[str]:
    """Renderer and library versions (dataset.json["environment"]), as card lines."""
    env = _environment(out)
    r = env.get("renderer") or {}
    lines = []
    if r:
        lines.append(f"- Renderer: {r.get('backend', '?')} — {r.get('vendor', '?')}, "
                     f"{r.get('renderer', '?')}, OpenGL {r.get('version', '?')}")
    libs = env.get("libraries") or {}
    if libs:
        lines.append("- Libraries: " + ", ".join(f"{k} {v}" for k, v in sorted(libs.items())
                                                  if v is not None))
    return lines


def _portable_config(cfg: GeneratorConfig) -> str:
    """The config JSON with an absolute ``textures_dir`` made portable."""
    d = cfg.to_dict()
    if d.get("output", {}).get("textures_dir"):
        d["output"]["textures_dir"] = parts.portable_path(d["output"]["textures_dir"])
        return json.dumps(d, indent=2, sort_keys=True)
    return cfg.to_json()


def card_text(cfg: GeneratorConfig, out: Path, command: str | None = None) -> str:
    out = Path(out)
    t, r, o = cfg.trajectory, cfg.render, cfg.output
    splits = split_counts(cfg, out)
    n_scenes = scene_counts(cfg)
    frames = max(n_scenes[res] * t.num_frames for res in r.resolutions)
    lines = [
        parts.yaml_header(parts.hub_metadata(native_configs(cfg, out), frames, o.textures_dir)),
        CARD_TITLE,
        "",
        "Synthetic depth-from-motion sequences: a pinhole camera moving at constant velocity "
        "(and constant angular velocity) through random scenes of textured primitives inside "
        "a textured box, with exact depth, poses and intrinsics. The layout is the original "
        "Still Box layout, which its public loaders read unchanged.",
        "",
        "## Structure",
        "",
        f"{t.num_frames} frames per scene, {t.time_step:g} s apart; {r.hfov_deg:g}° "
        f"horizontal field of view; seed {cfg.seed}. Scenes are assigned to train / val / test "
        f"first ({', '.join(f'{x:g}' for x in o.split_fractions)}), then cut into shards of "
        f"{o.scenes_per_shard}: every shard holds scenes of one split.",
        "",
        "| resolution | scenes | frames | train scenes | val scenes | test scenes |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for res in r.resolutions:
        c = splits[res]
        lines.append(f"| {res}x{res} | {n_scenes[res]} | {n_scenes[res] * t.num_frames} | "
                     f"{c['train']} | {c['val']} | {c['test']} |")
    lines += [
        "",
        "```",
        "README.md                         this card",
        "dataset.json                      format version, resolved config, counts, splits",
        "<res>/train.txt, val.txt, test.txt   shard folder names, one per line",
        "<res>/<shard>/metadata.json       args {fov (degrees), resolution [W, H]}, scenes [...]",
        f"<res>/<shard>/RGB_<scene>_<frame>.{o.image_format}",
        f"<res>/<shard>/Depth_<scene>_<frame>.{o.depth_format}",
        *(f"<res>/<shard>/{EXTRA_FIELDS[x][0]}" for x in o.outputs),
        "```",
        "",
        "`<scene>` (4 digits) is the scene's position in its shard's `metadata.json[\"scenes\"]`,"
        " `<frame>` (2 digits) the frame index. RGB: 8-bit sRGB "
        + (f"JPEG (quality {o.jpeg_quality}, {o.jpeg_subsampling})" if o.image_format == "jpg"
           else "PNG") + f", {r.shading} shading.",
        "",
        _depth_text(cfg),
        "",
        "The `configs` of the header give the Hub's viewer the RGB frames of each split; read "
        "depth, poses and intrinsics as below.",
        "",
        "## Fields",
        "",
        "Each scene in `metadata.json`:",
        "",
        "| field | meaning | unit |",
        "|---|---|---|",
    ]
    lines += [f"| `{k}` | {meaning} | {unit} |" for k, meaning, unit in FIELDS]
    lines += [f"| `{x}` | file names: {EXTRA_FIELDS[x][1]} | - |" for x in o.outputs]
    lines += [
        "",
        "### Conventions",
        "",
        "- SI units: metres, seconds, radians (degrees only where a name says so: `fov`).",
        "- Camera frame: OpenCV axes, x right, y down, z forward. `T_a_b` maps coordinates in "
        "frame b to frame a; poses are `T_world_cam`, world = the camera frame of frame 0.",
        "- Motion: the camera centre moves as `c(t) = speed * t`, the orientation turns as "
        "`R_world_cam(t) = exp(t [angular_velocity]x)`; frame k is at `t = k * time_step`.",
        "- Depth: planar z-depth (distance along the optical axis, not along the ray), "
        "float32 metres, rendered without multisampling so that depth and RGB describe the "
        "same pixel. 0 would mean no surface (does not happen inside the box).",
        "- Pixels: `(u, v)` = (column, row), integer coordinates are pixel centres; K's "
        "principal point `(W/2, H/2)` is the centre of that pixel (the optical axis passes "
        "through it), as the original loaders assume.",
        "",
        "## Reading it",
        "",
        "From this folder, with the stillbox package (not on PyPI: install its wheel, "
        f"`pip install stillbox-{__version__}-py3-none-any.whl`, built in a checkout of the "
        "stillbox repository with `python -m pip wheel --no-deps -w dist .`):",
        "",
        "```python",
        "from stillbox_gen.dataset.index import open_resolution_root",
        f"seqs = open_resolution_root(\"{r.resolutions[0]}\").sequences(\"train\")",
        "rgb, depth = seqs[0].load_image(0), seqs[0].load_depth(0)   # (H, W, 3) uint8, "
        "(H, W) float32 m",
        "T_0_1 = seqs[0].relative_pose(0, 1)    # 4x4: maps camera-1 points into camera 0",
        "```",
        "",
        "Torch datasets (frame pairs, N-frame windows): `trainer.datasets` in the stillbox "
        "package. `stillbox-gen export DIR --to DST --format webdataset` (tar shards for "
        "`webdataset` and `datasets.load_dataset(\"webdataset\")`) or `--format sfmlearner` "
        "writes the same data in other layouts, each with its card.",
        "",
        "## How it was made",
        "",
        f"By stillbox {__version__} (format_version {index.format_version_of(cfg.to_dict())}), "
        f"seed {cfg.seed}, with:",
        "",
        "```",
        parts.portable_command(command) if command
        else "stillbox-gen generate --config <the config below>",
        "```",
        "",
        *made_with_lines(out),
        "",
        "Scene `i` depends only on `(seed, i)`: the same config with this version, renderer "
        "and libraries gives byte-identical files under the resolution folders, whatever the "
        "worker count. The resolved generator config (also `dataset.json[\"config\"]`; "
        "`stillbox-gen generate --config dataset.json --out DIR` regenerates the dataset):",
        "",
        "```json",
        _portable_config(cfg),
        "```",
        "",
        "## Limitations",
        "",
        *parts.LIMITATIONS,
        "",
        "## Licence",
        "",
        *parts.licence_lines(o.textures_dir),
        "",
        "## Citation",
        "",
        *parts.citation_lines(),
        "",
    ]
    return "\n".join(lines)


def write_card(cfg: GeneratorConfig, out: Path, command: str | None = None) -> Path:
    """Write ``<out>/README.md`` atomically; returns its path."""
    path = Path(out) / CARD_FILE
    atomic_write_text(path, card_text(cfg, out, command))
    return path
