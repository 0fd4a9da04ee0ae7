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

import numpy as np

from ..core.config import SceneConfig
from .geometry import make_transform, random_rotation
from .materials import Material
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

# Frontal centres lie within this angle of +z (a 90° square view spans 45° to its sides and
# 54.7° to its corners), so most of them are in view at frame 0 and occlude each other.
FRONTAL_HALF_ANGLE = math.radians(50.0)
_CHUNK = 16  # candidates drawn at once per unplaced primitive
_EPS = 1e-9  # metres of slack so that touching surfaces stay inside after round-off


def _log_uniform(lo: float, hi: float, u):
    return lo * (hi / lo) ** u


def _rotations(q: np.ndarray) -> np.ndarray:
    """``(M, 4)`` Gaussian draws -> ``(M, 3, 3)`` uniform random rotations (as in
    geometry.random_rotation, vectorised)."""
    wxyz = np.ascontiguousarray((q / np.linalg.norm(q, axis=-1, keepdims=True)).T)  # (4, M)
    # The nine products once (x * y and y * x are the same bits), then the entries' formulas
    # term by term, three at a time: a dozen calls instead of forty.
    p = wxyz[_ROT_I] * wxyz[_ROT_J]  # xx yy zz | xy xz yz | zw yw xw
    R = np.empty((9, len(q)))
    R[_ROT_DIAG] = 1 - 2 * (p[[1, 0, 0]] + p[[2, 2, 1]])  # 1 - 2 (yy + zz), (xx + zz), (xx + yy)
    pair, cross = p[3:6], p[6:9]
    R[_ROT_PLUS] = 2 * (pair + cross)  # 2 (xy + zw), 2 (xz + yw), 2 (yz + xw)
    R[_ROT_MINUS] = 2 * (pair - cross)  # 2 (xy - zw), 2 (xz - yw), 2 (yz - xw)
    return np.ascontiguousarray(R.T).reshape(len(q), 3, 3)  # C order, as the callers had it


_ROT_I = np.array([1, 2, 3, 1, 1, 2, 3, 2, 1])  # product factors, indices into (w, x, y, z)
_ROT_J = np.array([1, 2, 3, 2, 3, 3, 0, 0, 0])
# where the results go in the row-major 3x3: diagonal; R10, R02, R21; R01, R20, R12
_ROT_DIAG, _ROT_PLUS, _ROT_MINUS = [0, 4, 8], [3, 2, 7], [1, 6, 5]


def _kind_groups(code: np.ndarray) -> list[tuple]:
    """``[(record, indices), ...]``: each registered kind present in ``code`` (kind codes,
    ``(M,)``) with the flat indices of its entries, in code order."""
    counts = np.bincount(code, minlength=len(KINDS))
    return [(rec, np.flatnonzero(code == c))
            for c, rec in enumerate(KINDS.values()) if counts[c]]


def _shapes(code: np.ndarray, size: np.ndarray, aspect: np.ndarray, groups=None):
    """Shape numbers from characteristic sizes. code: index into KINDS; size, aspect: same
    shape ``(M,)``, aspect in [0, 1); groups: :func:`_kind_groups` of ``code`` (computed when
    None). Returns (p1, p2, bound): each kind's two shape numbers (``PrimitiveKind.shape``)
    and its bounding radius. All linear in ``size``. Each kind's formula runs on its own
    entries only (elementwise: the same bits as on every entry, then selected)."""
    p1, p2, bound = np.empty_like(size), np.empty_like(size), np.empty_like(size)
    for rec, idx in _kind_groups(code) if groups is None else groups:
        p1[idx], p2[idx], bound[idx] = rec.shape(size[idx], aspect[idx])
    return p1, p2, bound


def _support(code: np.ndarray, p1: np.ndarray, p2: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Support function ``max_{x in shape} n . x`` of the analytic shapes. code/p1/p2: ``(M,)``;
    n: ``(M, A, 3)`` unit directions in the object frame. Returns ``(M, A)``."""
    return _support_pair(code, p1, p2, n)[0]


def _support_pair(code: np.ndarray, p1: np.ndarray, p2: np.ndarray, n: np.ndarray,
                  groups=None) -> tuple[np.ndarray, np.ndarray]:
    """``(_support(.., n), _support(.., -n))``: kinds symmetric about their centre reuse the
    support along n; the others (``PrimitiveKind.support_neg``, e.g. the cone) give it from the
    same arguments (the same bits as evaluating the support at -n: negation is exact). Each
    kind's support runs on its own rows only (``groups``: :func:`_kind_groups` of ``code``)."""
    groups = _kind_groups(code) if groups is None else groups
    pos = np.empty(n.shape[:-1])
    neg = pos if all(rec.support_neg is None for rec, _ in groups) else np.empty_like(pos)
    for rec, idx in groups:
        a, b, m = p1[idx, None], p2[idx, None], n[idx]
        pos[idx] = h = rec.support(a, b, m)
        if neg is not pos:
            neg[idx] = h if rec.support_neg is None else rec.support_neg(a, b, m)
    return pos, neg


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


def _max_distance(ub: np.ndarray, a: np.ndarray, h_pos: np.ndarray, h_neg: np.ndarray,
                  low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Largest distance ``s`` at which a centre ``s u`` with a shape of size ``a s`` stays in
    the box. Per box axis the extent along it is ``[s (ub - a h_neg), s (ub + a h_pos)]``
    (support of the unit-size shape, ``(M, 3)``), which must lie in ``[low, high]`` (the box
    relative to the path's start, ``low < 0 < high``): linear in s, so the bound is exact."""
    a = a[:, None]
    top, bottom = ub + a * h_pos, ub - a * h_neg
    # inf where the side never reaches the wall; the quotients only where they count (no
    # division by zero to silence, the same quotients)
    s_top, s_bottom = np.full_like(top, np.inf), np.full_like(bottom, np.inf)
    np.divide(high, top, out=s_top, where=top > 0)
    np.divide(low, bottom, out=s_bottom, where=bottom < 0)
    return np.minimum(s_top, s_bottom, out=s_top).min(-1)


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
        code, front = np.repeat(codes[todo], k), np.repeat(frontal[todo], k)  # per candidate
        groups = _kind_groups(code)
        # Fixed draws per candidate (10 numbers), whatever the kind: one stream, one layout.
        q = rng.normal(size=shape + (4,)).reshape(-1, 4)
        u_ang, u_aspect, u_cos, u_phi, u_dist = rng.uniform(size=(5,) + shape).reshape(5, -1)
        ang = _log_uniform(a_lo, a_hi, u_ang)
        p1_unit, p2_unit, bound_unit = _shapes(code, np.ones_like(ang), u_aspect, groups)
        R_obj = _rotations(q)
        cos_t = np.where(front, 1.0 - u_cos * (1.0 - cos_front), 1.0 - 2.0 * u_cos)
        sin_t, phi = np.sqrt(np.maximum(1.0 - cos_t**2, 0.0)), 2.0 * math.pi * u_phi
        u = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], -1)  # world direction
        # Box axes in each object frame -> extent of the unit-size object along them.
        n_axes = np.einsum("ki,mkj->mij", R_box, R_obj)
        h_pos, h_neg = _support_pair(code, p1_unit, p2_unit, n_axes, groups)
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
