"""Scene stage: a random textured box, textured primitives and lights around a camera path.

Pure numpy, deterministic given the rng (docs/conventions.md, "Scene description"; the world
model and its calibration against the original Still Box: docs/scenes.md). Frames: world =
camera frame of frame 0 (OpenCV: x right, y down, z forward), metres. The camera path is the
segment ``origin -> path_end`` (``trajectory.Motion.path_end()``).

Distributions (per scene):

- Box: each side log-uniform in ``box_extent_range``, uniform random orientation; the path is
  placed uniformly among the positions that keep it ``wall_margin`` inside every wall and (when
  there are frontal primitives) leave ``primitive_distance_range[0]`` of free view ahead.
- Primitives: count ~ U{num_primitives_range}, kinds uniform over ``primitive_kinds``. Per
  primitive, independently: centre distance from the camera's start log-uniform in
  ``primitive_distance_range``; angular diameter ``a`` log-uniform in
  ``primitive_angular_size_range`` (radians) and characteristic size = ``a`` x distance, so an
  object's apparent size says nothing about its depth; the kind's shape from the size and one
  aspect draw (its record in :mod:`stillbox_gen.world.primitives`: cone/cylinder height /
  diameter log-uniform in HEIGHT_RATIO_RANGE; torus minor/major ratio ~ U(TORUS_RATIO_RANGE));
  uniform random orientation; centre direction uniform within FRONTAL_HALF_ANGLE of +z for the first
  ``floor(frontal_fraction * n + 0.5)`` primitives (so they are in view and occlude each
  other), uniform on the sphere for the rest. The distance is truncated to the distances at
  which the object (whose size grows with its distance) fits in the box: containment is exact
  for the analytic shapes (support functions, linear in the distance); the clearance to the
  camera path (``camera_margin``) is checked on the bounding sphere (conservative). Everything
  is redrawn on rejection, at most ``max_tries`` times per primitive.
- Appearance (from the texture stream, after every geometry draw): wall and primitive textures
  from the palette; the wall photo scale ``texture_scale`` = mean box side / repeats, repeats
  log-uniform in ``wall_texture_repeats_range``; one directional light per entry of
  ``light_intensities``, each direction uniform on the sphere.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..core.config import SceneConfig
from .geometry import make_transform, random_rotation
from .materials import Material
from .placement import (  # noqa: F401  (FRONTAL_HALF_ANGLE re-exported: it was this module's)
    FRONTAL_HALF_ANGLE,
    Placement,
    _log_uniform,
    place_all,
)
from .primitives import (  # noqa: F401  (HEIGHT/TORUS ranges re-exported: the scene API)
    HEIGHT_RATIO_RANGE,
    KINDS,
    TORUS_RATIO_RANGE,
    kind_names,
)
from .scene_model import (  # noqa: F401  (re-exported: the scene API lives here)
    WALL_FACES,
    Box,
    Light,
    Primitive,
    Scene,
    SceneError,
    _segment_distance,
    bounding_radius,
    min_clearance,
    plain_params,
)


def _sample_box_pose(rng: np.random.Generator, cfg: SceneConfig, path_end: np.ndarray,
                     ahead: float):
    """Extents ``(3,)``, ``R_world_box``, origin in the box frame ``(3,)``: the path lies in the
    box shrunk by ``wall_margin``, placed uniformly among the positions that allow it, and the
    wall straight ahead at frame 0 (+z) is at least ``ahead`` beyond the margin (rejection)."""
    lo, hi = cfg.box_extent_range
    m = cfg.wall_margin
    for _ in range(cfg.max_tries):
        extents = _log_uniform(lo, hi, rng.uniform(size=3))
        R = random_rotation(rng)
        u = rng.uniform(size=3)
        d = R.T @ path_end  # path direction in the box frame
        # Per box axis in Python floats (the same IEEE operations as elementwise numpy on
        # 3-vectors, without a numpy call each).
        half, dl = [0.5 * e - m for e in extents.tolist()], d.tolist()
        # the feasible start positions, per box axis
        q_lo = [-h + max(-di, 0.0) for h, di in zip(half, dl, strict=True)]
        q_hi = [h - max(di, 0.0) for h, di in zip(half, dl, strict=True)]
        if any(b < a for a, b in zip(q_lo, q_hi, strict=True)):
            continue
        q0 = [a + ui * (b - a) for a, b, ui in zip(q_lo, q_hi, u.tolist(), strict=True)]
        # where the optical axis at frame 0 (world +z; R[2] in the box frame) leaves the box
        exit_t = min(((h - q) / z if z > 0 else (-h - q) / z if z < 0 else math.inf)
                     for h, q, z in zip(half, q0, R[2].tolist(), strict=True))
        if exit_t >= ahead:
            return extents, R, np.array(q0)
    view = f" and {ahead:g} m of free view ahead" if ahead > 0 else ""
    raise SceneError(
        f"camera path of {np.linalg.norm(path_end):.3g} m does not fit in a box of extents "
        f"in [{lo:g}, {hi:g}] m with wall margin {m:g} m{view} (scene.box_extent_range, "
        f"scene.wall_margin, scene.primitive_distance_range; {cfg.max_tries} tries)")


def _sample_lights(rng: np.random.Generator, intensities: Sequence[float]) -> tuple[Light, ...]:
    """One directional light per intensity, direction uniform on the sphere."""
    dirs = rng.normal(size=(len(intensities), 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    return tuple(Light(d, w) for d, w in zip(dirs, intensities, strict=True))


@dataclass(frozen=True, eq=False)
class SceneJob:
    """The arguments of :func:`sample_scene` for one scene of a :func:`sample_scenes` batch."""

    rng: np.random.Generator
    path_end: np.ndarray
    texture_ids: Sequence[str]
    texture_rng: np.random.Generator | None = None
    materials: Callable[[int], Sequence[Material]] | None = None


def sample_scene(rng: np.random.Generator, cfg: SceneConfig, path_end: np.ndarray,
                 texture_ids: Sequence[str], *,
                 texture_rng: np.random.Generator | None = None,
                 materials: Callable[[int], Sequence[Material]] | None = None) -> Scene:
    """Draw one scene around the camera path ``origin -> path_end`` (``(3,)`` m, world frame).

    texture_ids: the scene's palette; each wall and primitive gets one id from it, drawn from
    ``texture_rng`` (the conventions' texture stream), or from ``rng`` when it is None. The
    appearance draws (textures, wall photo scale, lights) come after all geometry draws, so the
    palette and the lights never change the geometry.
    materials: called once with the primitive count, after every draw above; primitive i gets
    item i of what it returns (None: no material, format 3's scenes). It draws from its own
    stream (the pipeline's material rng), so the scene's draws do not depend on it.
    Raises SceneError when the box or a primitive cannot satisfy the constraints.
    """
    (out,) = sample_scenes(cfg, [SceneJob(rng, path_end, texture_ids, texture_rng, materials)])
    if isinstance(out, SceneError):
        raise out
    return out


def sample_scenes(cfg: SceneConfig, jobs: Sequence[SceneJob]) -> list[Scene | SceneError]:
    """:func:`sample_scene` for each of ``jobs``, their primitives placed together
    (:func:`placement.place_all`: the same draws and bits as one at a time, a fraction of the
    numpy calls). Returns, per job in order, its Scene or the SceneError that
    :func:`sample_scene` would raise for it (the other scenes are unaffected)."""
    drafts = []
    for job in jobs:
        try:
            drafts.append(_start(cfg, job))
        except SceneError as e:
            drafts.append(e)
    place_all(cfg, [d[1] for d in drafts if not isinstance(d, SceneError)])
    out: list[Scene | SceneError] = []
    for job, d in zip(jobs, drafts, strict=True):
        if isinstance(d, SceneError) or d[1].error is not None:
            out.append(d if isinstance(d, SceneError) else d[1].error)
            continue
        try:
            out.append(_finish(cfg, job, *d))
        except SceneError as e:
            out.append(e)
    return out


def _start(cfg: SceneConfig, job: SceneJob) -> tuple[np.ndarray, Placement]:
    """A scene's draws up to its placement: the box, the primitive count and kinds. Returns
    ``T_world_box`` and the placement problem; raises SceneError."""
    path_end = np.asarray(job.path_end, dtype=np.float64).reshape(3)
    if len(job.texture_ids) == 0:
        raise SceneError("texture palette is empty: sample_scene needs at least one texture id")
    kinds, names = tuple(cfg.primitive_kinds), kind_names()
    if not kinds or any(k not in KINDS for k in kinds):
        raise SceneError(f"scene.primitive_kinds={kinds!r}: choose from {names}")
    # Frontal primitives need room: keep the facing wall at least the nearest frontal distance
    # away (without this, some scenes start right in front of a wall and fail).
    frontal_room = cfg.frontal_fraction > 0 and cfg.num_primitives_range[1] > 0
    ahead = cfg.primitive_distance_range[0] if frontal_room else 0.0
    rng = job.rng
    extents, R_box, origin_box = _sample_box_pose(rng, cfg, path_end, ahead)
    T_world_box = make_transform(R_box, -R_box @ origin_box)
    n_lo, n_hi = cfg.num_primitives_range
    n = int(rng.integers(n_lo, n_hi + 1))
    codes = np.array([names.index(k) for k in kinds])[rng.integers(len(kinds), size=n)]
    frontal = np.arange(n) < math.floor(cfg.frontal_fraction * n + 0.5)  # the first ones
    return T_world_box, Placement(rng, codes, frontal, extents, R_box, origin_box, path_end)


def _finish(cfg: SceneConfig, job: SceneJob, T_world_box: np.ndarray, place: Placement
            ) -> Scene:
    """A placed scene's appearance draws (after all its geometry draws) and its Scene."""
    p1, p2, R_obj, centre = place.placed
    codes, extents, n = place.codes, place.extents, len(place.codes)
    texture_ids, materials, names = job.texture_ids, job.materials, kind_names()
    trng = job.rng if job.texture_rng is None else job.texture_rng
    wall_tex = trng.integers(len(texture_ids), size=6)
    prim_tex = trng.integers(len(texture_ids), size=n)
    r_lo, r_hi = cfg.wall_texture_repeats_range
    texture_scale = float(np.mean(extents)) / _log_uniform(r_lo, r_hi, trng.uniform())
    lights = _sample_lights(trng, cfg.light_intensities)
    T_obj = np.zeros((n, 4, 4))  # make_transform(R_obj[i], centre[i]) for every i at once
    T_obj[:, :3, :3], T_obj[:, :3, 3], T_obj[:, 3, 3] = R_obj, centre, 1.0
    if not np.isfinite(T_obj).all():  # what Primitive's own check would say
        raise SceneError("T_world_obj must be a finite (4, 4) array")
    T_obj.setflags(write=False)  # each primitive's transform is a read-only row of it
    mats = (None,) * n if materials is None else tuple(materials(n))
    if len(mats) != n:
        raise SceneError(f"{len(mats)} materials for {n} primitives")
    recs = [KINDS[name] for name in names]
    segments = [tuple(int(x) for x in rec.segments_of(cfg)) for rec in recs]
    keys = [set(rec.params) for rec in recs]
    tex_ids = [str(t) for t in texture_ids]
    # The fields in their stored form already (plain floats, int tuples, a read-only finite
    # transform, str ids): built unchecked (Primitive.trusted) but with the keys checked.
    prims = []
    for i, (code, a, b, tex) in enumerate(zip(codes.tolist(), p1.tolist(), p2.tolist(),
                                              prim_tex.tolist(), strict=True)):
        rec = recs[code]
        params = plain_params(rec.params_of(a, b))
        if params.keys() != keys[code]:
            raise SceneError(f"{rec.name} params must be {rec.params}, got {sorted(params)}")
        prims.append(Primitive.trusted(rec.name, params, segments[code], T_obj[i],
                                       tex_ids[tex], mats[i]))
    box = Box(extents, T_world_box, tuple(tex_ids[j] for j in wall_tex), texture_scale)
    return Scene(box, tuple(prims), lights)
