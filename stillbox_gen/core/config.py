"""Typed generator configuration: frozen dataclasses, validation, (de)serialisation.

Every output directory stores the fully resolved config (``dataset.json["config"]``), so a
dataset can be regenerated or extended bit-for-bit. Units are SI (metres, seconds, radians);
the only angle in degrees is ``hfov_deg``, which says so in its name.

Validation raises :class:`ConfigError` with a one-line message naming the bad field and value;
the CLI turns it into exit code 2. Two layers, both run before anything is written:

- types (:func:`stillbox_gen.core.dataclass_io.from_dict` ->
  :func:`stillbox_gen.core.coerce.coerce`, the engine the trainer's config uses too, for every
  field, whatever the source: preset,
  ``--config`` file, ``--set``, flags, ``stream:`` specs): an ``int`` field
  takes an integer, a ``float`` field a finite number (``Infinity`` / ``NaN`` refused), a
  ``str`` field a string, a tuple a list of those; a boolean is never a number; sections must
  be mappings;
- values (:func:`_validate`): ranges and choices per field, the far plane beyond the largest
  box diagonal, every positive split fraction getting a scene; then :func:`_check_renderable`:
  the depth range ``z_far / z_near`` keeps depth precise and one scene's work (primitives,
  tessellation, frames) is bounded.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from . import dataclass_io
from .material_config import MaterialConfig, validate_materials
from .splits import SPLITS, SceneSplits

# Names only (core imports nothing from world): each kind is one record in world/primitives.py,
# which refuses to import unless its registry lists exactly these names, in this order.
PRIMITIVE_KINDS = ("cube", "sphere", "cone", "torus", "cylinder")
ROTATION_MODES = ("off", "range", "fixed")
IMAGE_FORMATS = ("jpg", "png")
JPEG_SUBSAMPLING = ("4:2:0", "4:4:4")
JPEG_ENCODERS = ("pillow", "simplejpeg")
DEPTH_FORMATS = ("npy", "exr")
EXR_COMPRESSIONS = ("zip", "pxr24")  # see stillbox_gen/dataset/exr.py
SHADING_MODES = ("flat", "lit")
RENDER_BACKENDS = ("auto", "egl", "osmesa")
EXTRA_OUTPUTS = ("flow", "normals", "instances")  # output.outputs (docs/format.md)


class ConfigError(ValueError):
    """A configuration value is invalid. The message is one line naming field and value."""


@dataclass(frozen=True)
class SceneConfig:
    """How random scenes are drawn (docs/scenes.md). Lengths in metres, angles in radians.

    Defaults are calibrated so that depth statistics measure like the original Still Box
    (``stillbox-gen stats``; docs/scenes.md has the figures)."""

    # Each box side log-uniform: from a hall of a few tens of metres to open views past 100 m.
    box_extent_range: tuple[float, float] = (40.0, 400.0)
    wall_margin: float = 4.0  # minimum distance between the camera path and every wall
    num_primitives_range: tuple[int, int] = (15, 25)  # inclusive
    primitive_kinds: tuple[str, ...] = ("cube", "sphere", "cone", "torus")
    # Distance of a primitive's centre from the camera's start, log-uniform (truncated where
    # the box ends); most objects are in front of the camera (`frontal_fraction`).
    primitive_distance_range: tuple[float, float] = (4.0, 150.0)
    # Angular diameter (characteristic size / distance, radians), log-uniform and independent
    # of the distance: apparent size does not give depth away.
    primitive_angular_size_range: tuple[float, float] = (0.05, 0.6)
    frontal_fraction: float = 0.75
    camera_margin: float = 1.0  # minimum clearance between the camera path and any primitive
    max_tries: int = 200  # rejection-sampling budget per primitive / per scene
    textures_per_scene: int = 6  # palette size: bounds the number of draw calls per scene
    # Repeats of a wall photo across the box's mean side, log-uniform: one photograph covers a
    # large part of a wall, as in the original.
    wall_texture_repeats_range: tuple[float, float] = (1.0, 3.0)
    # One directional light fixed in the world per entry (its share of the direct light;
    # used by render.shading="lit"), each direction uniform on the sphere.
    light_intensities: tuple[float, ...] = (0.7, 0.3)
    sphere_segments: tuple[int, int] = (48, 24)  # (longitude, latitude)
    revolve_segments: int = 48  # cone / cylinder sections
    torus_segments: tuple[int, int] = (48, 24)  # (major, minor)


@dataclass(frozen=True)
class TrajectoryConfig:
    """Constant-velocity camera motion (docs/conventions.md, "Motion model"). ``speed`` is a
    displacement per frame."""

    num_frames: int = 10
    time_step: float = 0.1  # seconds between frames
    displacement_range: tuple[float, float] = (0.1, 0.1)  # metres per frame; equal = fixed
    rotation: str = "off"  # "off" | "range" (|w| ~ U(range)) | "fixed" (|w| = value)
    angular_speed_range: tuple[float, float] = (0.0, 0.0)  # rad/s, used by "range"
    angular_speed: float = 0.0  # rad/s, used by "fixed"
    # Largest angle (degrees) between the translation direction and frame 0's optical axis
    # (+z). 180 = any direction, uniform on the sphere (Still Box); e.g. 30 gives the mostly
    # forward motion of car or drone footage (uniform on the spherical cap).
    max_heading_deg: float = 180.0


@dataclass(frozen=True)
class RenderConfig:
    """Camera and renderer settings. Resolutions are square image widths in pixels."""

    resolutions: tuple[int, ...] = (64,)
    hfov_deg: float = 90.0
    # "lit": Lambertian shading by the scene's world-fixed lights + ambient (view-independent,
    # so brightness constancy still holds; the original was lit) | "flat": unlit texture colour.
    shading: str = "lit"
    backend: str = "auto"  # "auto" tries EGL then OSMesa; env STILLBOX_GL overrides
    # Clip planes (m). Nothing comes nearer than the scene margins; the far plane must lie
    # beyond the largest box diagonal (checked).
    z_near: float = 0.5
    z_far: float = 1000.0
    ambient: float = 0.5  # lit mode only: ambient share; the rest is the scene's direct light


@dataclass(frozen=True)
class OutputConfig:
    """What is written and how the dataset is split."""

    image_format: str = "jpg"
    jpeg_quality: int = 95
    # Chroma subsampling of JPEG frames: "4:2:0" (the JPEG/Blender default: ~40 % faster to
    # encode and ~20 % smaller than "4:4:4" at 512 px) or "4:4:4" (full colour resolution).
    jpeg_subsampling: str = "4:2:0"
    # JPEG encoder: "simplejpeg" (default since format 3: libjpeg-turbo with the accurate integer
    # DCT, no Python image object per frame; ~3.7x faster than Pillow at 64 px, 1.4x at 512,
    # file sizes within ~1 %) or "pillow" (the bytes of format 1-2 datasets). Each is
    # deterministic; recorded in dataset.json's config, so a resume keeps its encoder.
    jpeg_encoder: str = "simplejpeg"
    depth_format: str = "npy"
    # With depth_format "exr": "zip" (lossless; on rendered depth no smaller than .npy below
    # 256 px, 1.1x at 512) or "pxr24" (lossy, relative error < 1.5e-5; 2.6x smaller than .npy
    # at 64 px, 7.1x at 512). Measured: docs/rendering.md.
    exr_compression: str = "zip"
    scenes_per_shard: int = 50
    split_fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)  # train, val, test scenes
    textures_dir: str | None = None  # user photo collection; None = bundled bank
    # Extra exact ground truth beside each frame, any of EXTRA_OUTPUTS (docs/format.md, "Extra
    # outputs"). Empty = format 4's files and config exactly; else format 5.
    outputs: tuple[str, ...] = ()


@dataclass(frozen=True)
class GeneratorConfig:
    """The whole, resolved generator configuration."""

    num_scenes: int = 16
    seed: int = 0
    # Optional scenes per resolution, aligned with render.resolutions (the original release
    # had 80 000 / 16 000 / 3 200 / 3 200 at 64 / 128 / 256 / 512). Scene i is the same at
    # every resolution that has it. Empty = num_scenes everywhere.
    scene_counts: tuple[int, ...] = ()
    scene: SceneConfig = field(default_factory=SceneConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    materials: MaterialConfig = field(default_factory=MaterialConfig)

    def validate(self) -> GeneratorConfig:
        _validate(self)
        return self

    def to_dict(self) -> dict[str, Any]:
        """Every field; ``output.outputs`` only when set (else format 4's config exactly)."""
        d = dataclass_io.to_dict(self)
        if not d["output"]["outputs"]:
            del d["output"]["outputs"]
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> GeneratorConfig:
        return dataclass_io.from_dict(GeneratorConfig, data, ConfigError)

    def override(self, dotted: dict[str, Any]) -> GeneratorConfig:
        """Return a copy with ``{"trajectory.num_frames": 20, ...}`` applied (values typed)."""
        return dataclass_io.override(self, dotted, ConfigError)


def _check(ok: bool, key: str, value: Any, why: str) -> None:
    if not ok:
        raise ConfigError(f"invalid {key}={value!r}: {why}")


#: wall texture repeats per wall, at most: beyond this a 256-texel texture is sub-pixel noise
#: at every resolution, and far larger values overflow the float32 texture coordinates
MAX_WALL_TEXTURE_REPEATS = 1000.0


def _check_range(key: str, rng: tuple, low: float, strict_low: bool = False,
                 high: float | None = None) -> None:
    _check(len(rng) == 2, key, rng, "expected two values (min, max)")
    a, b = rng
    _check(all(math.isfinite(x) for x in rng), key, rng, "values must be finite")
    _check(a <= b, key, rng, "min must not exceed max")
    if high is not None:
        _check(b <= high, key, rng, f"values must be <= {high:g}")
    _check(
        a > low if strict_low else a >= low,
        key,
        rng,
        f"values must be {'>' if strict_low else '>='} {low}",
    )


def _validate(c: GeneratorConfig) -> None:
    s, t, r, o = c.scene, c.trajectory, c.render, c.output
    _check(c.num_scenes >= 1, "num_scenes", c.num_scenes, "must be >= 1")
    _check(c.seed >= 0, "seed", c.seed, "must be >= 0")
    _check_range("scene.box_extent_range", s.box_extent_range, 0.0, strict_low=True)
    _check_range("scene.num_primitives_range", s.num_primitives_range, 0)
    _check(len(s.primitive_kinds) > 0, "scene.primitive_kinds", s.primitive_kinds, "empty")
    for kind in s.primitive_kinds:
        _check(
            kind in PRIMITIVE_KINDS, "scene.primitive_kinds", kind, f"choose from {PRIMITIVE_KINDS}"
        )
    _check_range("scene.primitive_distance_range", s.primitive_distance_range, 0.0, strict_low=True)
    _check_range("scene.primitive_angular_size_range", s.primitive_angular_size_range, 0.0,
                 strict_low=True)
    _check(s.primitive_angular_size_range[1] < 2.0, "scene.primitive_angular_size_range",
           s.primitive_angular_size_range, "angular diameters are radians, must be < 2")
    _check(
        0.0 <= s.frontal_fraction <= 1.0,
        "scene.frontal_fraction",
        s.frontal_fraction,
        "must be in [0, 1]",
    )
    for key, margin in (("scene.camera_margin", s.camera_margin),
                        ("scene.wall_margin", s.wall_margin)):
        _check(math.isfinite(margin) and margin > r.z_near, key, margin,
               f"must exceed render.z_near={r.z_near}")
    _check(s.max_tries >= 1, "scene.max_tries", s.max_tries, "must be >= 1")
    _check(
        s.textures_per_scene >= 1, "scene.textures_per_scene", s.textures_per_scene, "must be >= 1"
    )
    _check_range("scene.wall_texture_repeats_range", s.wall_texture_repeats_range, 0.0,
                 strict_low=True, high=MAX_WALL_TEXTURE_REPEATS)
    _check(all(math.isfinite(w) and w >= 0 for w in s.light_intensities)
           and abs(sum(s.light_intensities) - 1.0) < 1e-6, "scene.light_intensities",
           s.light_intensities, "need finite shares >= 0 summing to 1")
    _check(
        len(s.sphere_segments) == 2 and min(s.sphere_segments) >= 3,
        "scene.sphere_segments",
        s.sphere_segments,
        "need two values >= 3",
    )
    _check(s.revolve_segments >= 3, "scene.revolve_segments", s.revolve_segments, "must be >= 3")
    _check(
        len(s.torus_segments) == 2 and min(s.torus_segments) >= 3,
        "scene.torus_segments",
        s.torus_segments,
        "need two values >= 3",
    )
    _check(t.num_frames >= 2, "trajectory.num_frames", t.num_frames, "must be >= 2")
    _check(
        t.time_step > 0 and math.isfinite(t.time_step),
        "trajectory.time_step",
        t.time_step,
        "must be > 0",
    )
    _check_range("trajectory.displacement_range", t.displacement_range, 0.0)
    _check(
        t.rotation in ROTATION_MODES,
        "trajectory.rotation",
        t.rotation,
        f"choose from {ROTATION_MODES}",
    )
    _check_range("trajectory.angular_speed_range", t.angular_speed_range, 0.0)
    _check(
        0.0 <= t.max_heading_deg <= 180.0,
        "trajectory.max_heading_deg",
        t.max_heading_deg,
        "must be in [0, 180] degrees",
    )
    _check(
        t.angular_speed >= 0 and math.isfinite(t.angular_speed),
        "trajectory.angular_speed",
        t.angular_speed,
        "must be >= 0",
    )
    if c.scene_counts:
        _check(
            len(c.scene_counts) == len(r.resolutions),
            "scene_counts",
            c.scene_counts,
            f"need one count per resolution {r.resolutions}",
        )
        _check(min(c.scene_counts) >= 1, "scene_counts", c.scene_counts, "counts must be >= 1")
        _check(
            max(c.scene_counts) == c.num_scenes,
            "scene_counts",
            c.scene_counts,
            f"largest count must equal num_scenes={c.num_scenes}",
        )
    _check(len(r.resolutions) >= 1, "render.resolutions", r.resolutions, "need at least one")
    _check(
        len(set(r.resolutions)) == len(r.resolutions),
        "render.resolutions",
        r.resolutions,
        "duplicates",
    )
    for res in r.resolutions:
        _check(16 <= res <= 4096, "render.resolutions", res, "must be in [16, 4096]")
    _check(0 < r.hfov_deg < 180, "render.hfov_deg", r.hfov_deg, "must be in (0, 180)")
    _check(r.shading in SHADING_MODES, "render.shading", r.shading, f"choose from {SHADING_MODES}")
    _check(
        r.backend in RENDER_BACKENDS, "render.backend", r.backend, f"choose from {RENDER_BACKENDS}"
    )
    _check(0 < r.z_near < r.z_far, "render.z_near", r.z_near, "need 0 < z_near < z_far")
    diagonal = math.sqrt(3.0) * s.box_extent_range[1]
    _check(r.z_far > diagonal, "render.z_far", r.z_far,
           f"must exceed the largest box diagonal {diagonal:.4g} m (scene.box_extent_range)")
    _check(0.0 <= r.ambient <= 1.0, "render.ambient", r.ambient, "must be in [0, 1]")
    _check(
        o.image_format in IMAGE_FORMATS,
        "output.image_format",
        o.image_format,
        f"choose from {IMAGE_FORMATS}",
    )
    _check(1 <= o.jpeg_quality <= 100, "output.jpeg_quality", o.jpeg_quality, "must be in [1, 100]")
    _check(
        o.jpeg_subsampling in JPEG_SUBSAMPLING,
        "output.jpeg_subsampling",
        o.jpeg_subsampling,
        f"choose from {JPEG_SUBSAMPLING}",
    )
    _check(o.jpeg_encoder in JPEG_ENCODERS, "output.jpeg_encoder", o.jpeg_encoder,
           f"choose from {JPEG_ENCODERS}")
    if o.jpeg_encoder == "simplejpeg" and o.image_format == "jpg":
        import importlib.util

        _check(importlib.util.find_spec("simplejpeg") is not None, "output.jpeg_encoder",
               o.jpeg_encoder, "needs the simplejpeg package: pip install simplejpeg, or "
               "choose output.jpeg_encoder=pillow")
    _check(
        o.depth_format in DEPTH_FORMATS,
        "output.depth_format",
        o.depth_format,
        f"choose from {DEPTH_FORMATS}",
    )
    _check(
        o.exr_compression in EXR_COMPRESSIONS,
        "output.exr_compression",
        o.exr_compression,
        f"choose from {EXR_COMPRESSIONS}",
    )
    _check(o.scenes_per_shard >= 1, "output.scenes_per_shard", o.scenes_per_shard, "must be >= 1")
    fr = o.split_fractions
    _check(
        len(fr) == 3 and min(fr) >= 0 and abs(sum(fr) - 1) < 1e-6 and fr[0] > 0,
        "output.split_fractions",
        fr,
        "need three fractions >= 0 summing to 1, train > 0",
    )
    # Splits are made by scene (stillbox_gen.core.splits): a positive fraction must get a scene at
    # every resolution, else the original loaders would silently validate on nothing.
    splits = SceneSplits(fr)
    for res, n in zip(r.resolutions, c.scene_counts or (c.num_scenes,) * len(r.resolutions),
                      strict=True):
        got = splits.counts(n)
        for name, share in zip(SPLITS, fr, strict=True):
            _check(share == 0 or got[name] > 0, "output.split_fractions", fr,
                   f"{n} scenes at {res} px give no {name} scene: use more scenes or set the "
                   f"{name} fraction to 0")
    for name in o.outputs:
        _check(name in EXTRA_OUTPUTS, "output.outputs", name, f"choose from {EXTRA_OUTPUTS}")
    _check(len(set(o.outputs)) == len(o.outputs), "output.outputs", o.outputs, "duplicates")
    validate_materials(c.materials, _check)
    if c.materials.mode != "matte":
        _check(r.shading == "lit", "render.shading", r.shading,
               "flat shading needs materials.mode=matte (the materials are lit)")
        _check(len(s.light_intensities) <= 8, "scene.light_intensities", s.light_intensities,
               "the material shader takes at most 8 lights (or materials.mode=matte)")
    _check_renderable(c)


#: bounds on one scene's work: beyond them a "valid" config hangs or exhausts memory
MAX_PRIMITIVES = 10_000
MAX_SEGMENTS = 1024
MAX_FRAMES = 100_000
#: z_far / z_near beyond this leaves too little depth-buffer precision for exact depth
MAX_DEPTH_RATIO = 1e6


def _check_renderable(c: GeneratorConfig) -> None:
    """Cross-field checks: the config renders what it says (see the module docstring)."""
    s, r = c.scene, c.render
    _check(r.z_far / r.z_near <= MAX_DEPTH_RATIO, "render.z_far", r.z_far,
           f"z_far / z_near must be <= {MAX_DEPTH_RATIO:g} (depth precision)")
    _check(max(s.num_primitives_range) <= MAX_PRIMITIVES, "scene.num_primitives_range",
           s.num_primitives_range, f"at most {MAX_PRIMITIVES} primitives per scene")
    for key in ("sphere_segments", "torus_segments", "revolve_segments"):
        value = getattr(s, key)
        _check(max(value if isinstance(value, tuple) else (value,)) <= MAX_SEGMENTS,
               f"scene.{key}", value, f"at most {MAX_SEGMENTS} segments")
    _check(c.trajectory.num_frames <= MAX_FRAMES, "trajectory.num_frames",
           c.trajectory.num_frames, f"at most {MAX_FRAMES} frames per scene")
