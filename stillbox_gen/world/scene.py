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
from collections.abc import Sequence

import numpy as np

from ..core.config import SceneConfig
from .geometry import make_transform, random_rotation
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
)

# Frontal centres lie within this angle of +z (a 90° square view spans 45° to its sides and
# 54.7° to its corners), so most of them are in view at frame 0 and occlude each other.
FRONTAL_HALF_ANGLE = math.radians(50.0)
_CHUNK = 16  # candidates drawn at once per unplaced primitive
_EPS = 1e-9  # metres of slack so that touching surfaces stay inside after round-off


def _log_uniform(lo: float, hi: float, u):
    return lo * (hi / lo) ** u


def _rotations(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` Gaussian draws -> ``(..., 3, 3)`` uniform random rotations (as in
    geometry.random_rotation, vectorised)."""
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = (
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w))
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = (
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w))
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = (
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y))
    return R


def _by_kind(code: np.ndarray, values: list) -> np.ndarray:
    """``values[code]`` elementwise (a value per kind code, in KINDS order: an array
    broadcastable with ``code`` or a scalar); what np.select over the kind masks gives, in one
    pass."""
    return np.choose(code, values)


def _shapes(code: np.ndarray, size: np.ndarray, aspect: np.ndarray):
    """Shape numbers from characteristic sizes. code: index into KINDS; size, aspect: same
    shape, aspect in [0, 1). Returns (p1, p2, bound): each kind's two shape numbers
    (``PrimitiveKind.shape``) and its bounding radius. All linear in ``size``."""
    p1, p2, bound = zip(*(rec.shape(size, aspect) for rec in KINDS.values()), strict=True)
    return _by_kind(code, list(p1)), _by_kind(code, list(p2)), _by_kind(code, list(bound))


def _support(code: np.ndarray, p1: np.ndarray, p2: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Support function ``max_{x in shape} n . x`` of the analytic shapes. code/p1/p2: ``(M,)``;
    n: ``(M, A, 3)`` unit directions in the object frame. Returns ``(M, A)``."""
    return _support_pair(code, p1, p2, n)[0]


def _support_pair(code: np.ndarray, p1: np.ndarray, p2: np.ndarray, n: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``(_support(.., n), _support(.., -n))``: kinds symmetric about their centre reuse the
    support along n; the others (``PrimitiveKind.support_neg``, e.g. the cone) give it from the
    same arguments (the same bits as evaluating the support at -n: negation is exact)."""
    a, b, k = p1[:, None], p2[:, None], code[:, None]
    pos = [rec.support(a, b, n) for rec in KINDS.values()]
    neg = [h if rec.support_neg is None else rec.support_neg(a, b, n)
           for rec, h in zip(KINDS.values(), pos, strict=True)]
    pos_k = _by_kind(k, pos)
    if all(rec.support_neg is None for rec in KINDS.values()):
        return pos_k, pos_k
    return pos_k, _by_kind(k, neg)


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
        half = 0.5 * extents - m
        q_lo = -half + np.maximum(-d, 0.0)  # feasible start positions, per box axis
        q_hi = half - np.maximum(d, 0.0)
        if np.any(q_hi < q_lo):
            continue
        q0 = q_lo + u * (q_hi - q_lo)
        z = R[2]  # world +z (the optical axis at frame 0) in the box frame
        with np.errstate(divide="ignore", invalid="ignore"):
            exit_t = np.where(z > 0, (half - q0) / z, np.where(z < 0, (-half - q0) / z, np.inf))
        if exit_t.min() >= ahead:
            return extents, R, q0
    view = f" and {ahead:g} m of free view ahead" if ahead > 0 else ""
    raise SceneError(
        f"camera path of {np.linalg.norm(path_end):.3g} m does not fit in a box of extents "
        f"in [{lo:g}, {hi:g}] m with wall margin {m:g} m{view} (scene.box_extent_range, "
        f"scene.wall_margin, scene.primitive_distance_range; {cfg.max_tries} tries)")


def _max_distance(ub: np.ndarray, a: np.ndarray, h_pos: np.ndarray, h_neg: np.ndarray,
                  low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Largest distance ``s`` at which a centre ``s u`` with a shape of size ``a s`` stays in
    the box. Per box axis the extent along it is ``[s (ub - a h_neg), s (ub + a h_pos)]``
    (support of the unit-size shape, ``(M, 3)``), which must lie in ``[low, high]`` (the box
    relative to the path's start, ``low < 0 < high``): linear in s, so the bound is exact."""
    top, bottom = ub + a[:, None] * h_pos, ub - a[:, None] * h_neg
    with np.errstate(divide="ignore", invalid="ignore"):
        s_top = np.where(top > 0, high / top, np.inf)
        s_bottom = np.where(bottom < 0, low / bottom, np.inf)
    return np.minimum(s_top, s_bottom).min(-1)


def _place(rng, cfg, codes, frontal, extents, R_box, origin_box, path_end):
    """Rejection-sample every primitive at once, in chunks of candidates. Returns arrays
    (p1, p2, R_world_obj, centre) of length len(codes); raises SceneError on failure."""
    n = len(codes)
    out_p1, out_p2 = np.zeros(n), np.zeros(n)
    out_R, out_c = np.zeros((n, 3, 3)), np.zeros((n, 3))
    todo = np.arange(n)
    tries = 0
    (a_lo, a_hi), (d_lo, d_hi) = cfg.primitive_angular_size_range, cfg.primitive_distance_range
    cos_front = math.cos(FRONTAL_HALF_ANGLE)
    low = -0.5 * extents - origin_box + _EPS  # the box around the path's start, box frame
    high = 0.5 * extents - origin_box - _EPS
    while len(todo) and tries < cfg.max_tries:
        k = min(_CHUNK, cfg.max_tries - tries)
        tries += k
        shape = (len(todo), k)
        code = np.broadcast_to(codes[todo][:, None], shape).ravel()
        front = np.broadcast_to(frontal[todo][:, None], shape).ravel()
        # Fixed draws per candidate (10 numbers), whatever the kind: one stream, one layout.
        q = rng.normal(size=shape + (4,)).reshape(-1, 4)
        u_ang, u_aspect, u_cos, u_phi, u_dist = rng.uniform(size=(5,) + shape).reshape(5, -1)
        ang = _log_uniform(a_lo, a_hi, u_ang)
        p1_unit, p2_unit, bound_unit = _shapes(code, np.ones_like(ang), u_aspect)
        R_obj = _rotations(q)
        cos_t = np.where(front, 1.0 - u_cos * (1.0 - cos_front), 1.0 - 2.0 * u_cos)
        sin_t, phi = np.sqrt(np.maximum(1.0 - cos_t**2, 0.0)), 2.0 * math.pi * u_phi
        u = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], -1)  # world direction
        # Box axes in each object frame -> extent of the unit-size object along them.
        n_axes = np.einsum("ki,mkj->mij", R_box, R_obj)
        h_pos, h_neg = _support_pair(code, p1_unit, p2_unit, n_axes)
        s_max = _max_distance(u @ R_box, ang, h_pos, h_neg, low, high)
        fits = s_max >= d_lo
        hi_d = np.clip(s_max, d_lo, d_hi)
        dist = _log_uniform(d_lo, hi_d, u_dist)
        size = ang * dist
        centre = dist[:, None] * u
        clear = _segment_distance(centre, path_end) - bound_unit * size >= cfg.camera_margin
        valid = (fits & clear).reshape(shape)
        placed = valid.any(1)
        pick = np.flatnonzero(placed) * k + valid.argmax(1)[placed]
        idx = todo[placed]
        out_p1[idx], out_p2[idx] = p1_unit[pick] * size[pick], p2_unit[pick] * size[pick]
        out_R[idx], out_c[idx] = R_obj[pick], centre[pick]
        todo = todo[~placed]
    if len(todo):
        i = int(todo[0])
        raise SceneError(
            f"cannot place primitive {i} ({kind_names()[codes[i]]}"
            f"{', frontal' if frontal[i] else ''}) inside the box of extents "
            f"{np.round(extents, 2).tolist()} m with camera clearance {cfg.camera_margin:g} m "
            f"after {cfg.max_tries} tries (scene.primitive_distance_range="
            f"{cfg.primitive_distance_range}, scene.primitive_angular_size_range="
            f"{cfg.primitive_angular_size_range})")
    return out_p1, out_p2, out_R, out_c


def _sample_lights(rng: np.random.Generator, intensities: Sequence[float]) -> tuple[Light, ...]:
    """One directional light per intensity, direction uniform on the sphere."""
    dirs = rng.normal(size=(len(intensities), 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    return tuple(Light(d, w) for d, w in zip(dirs, intensities, strict=True))


def sample_scene(rng: np.random.Generator, cfg: SceneConfig, path_end: np.ndarray,
                 texture_ids: Sequence[str], *,
                 texture_rng: np.random.Generator | None = None) -> Scene:
    """Draw one scene around the camera path ``origin -> path_end`` (``(3,)`` m, world frame).

    texture_ids: the scene's palette; each wall and primitive gets one id from it, drawn from
    ``texture_rng`` (the conventions' texture stream), or from ``rng`` when it is None. The
    appearance draws (textures, wall photo scale, lights) come after all geometry draws, so the
    palette and the lights never change the geometry.
    Raises SceneError when the box or a primitive cannot satisfy the constraints.
    """
    path_end = np.asarray(path_end, dtype=np.float64).reshape(3)
    if len(texture_ids) == 0:
        raise SceneError("texture palette is empty: sample_scene needs at least one texture id")
    kinds, names = tuple(cfg.primitive_kinds), kind_names()
    if not kinds or any(k not in KINDS for k in kinds):
        raise SceneError(f"scene.primitive_kinds={kinds!r}: choose from {names}")
    # Frontal primitives need room: keep the facing wall at least the nearest frontal distance
    # away (without this, some scenes start right in front of a wall and fail).
    frontal_room = cfg.frontal_fraction > 0 and cfg.num_primitives_range[1] > 0
    ahead = cfg.primitive_distance_range[0] if frontal_room else 0.0
    extents, R_box, origin_box = _sample_box_pose(rng, cfg, path_end, ahead)
    T_world_box = make_transform(R_box, -R_box @ origin_box)

    n_lo, n_hi = cfg.num_primitives_range
    n = int(rng.integers(n_lo, n_hi + 1))
    codes = np.array([names.index(k) for k in kinds])[rng.integers(len(kinds), size=n)]
    frontal = np.arange(n) < math.floor(cfg.frontal_fraction * n + 0.5)  # the first ones
    p1, p2, R_obj, centre = _place(rng, cfg, codes, frontal, extents, R_box, origin_box, path_end)

    trng = rng if texture_rng is None else texture_rng
    wall_tex = trng.integers(len(texture_ids), size=6)
    prim_tex = trng.integers(len(texture_ids), size=n)
    r_lo, r_hi = cfg.wall_texture_repeats_range
    texture_scale = float(np.mean(extents)) / _log_uniform(r_lo, r_hi, trng.uniform())
    lights = _sample_lights(trng, cfg.light_intensities)
    segments = {rec.name: rec.segments_of(cfg) for rec in KINDS.values()}
    T_obj = np.zeros((n, 4, 4))  # make_transform(R_obj[i], centre[i]) for every i at once
    T_obj[:, :3, :3], T_obj[:, :3, 3], T_obj[:, 3, 3] = R_obj, centre, 1.0
    prims = []
    for i, (code, a, b, tex) in enumerate(zip(codes.tolist(), p1.tolist(), p2.tolist(),
                                              prim_tex.tolist(), strict=True)):
        rec = KINDS[names[code]]
        prims.append(Primitive(rec.name, rec.params_of(a, b), segments[rec.name], T_obj[i],
                               texture_ids[tex]))
    box = Box(extents, T_world_box, tuple(texture_ids[j] for j in wall_tex), texture_scale)
    return Scene(box, tuple(prims), lights)
