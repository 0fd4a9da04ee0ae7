"""Frozen reference: stillbox_gen/world/scene.py (scene sampling) as of commit 9dc385b, the
oracle that tests/gen/test_scene_fast.py compares the refactored sampler against (same scenes,
same random draws). Do not edit: it defines the output.

Self-contained: it imports nothing from stillbox_gen. The few live names the sampler of 9dc385b
used are frozen copies below (the config's kind names, geometry's make_transform and
random_rotation, the scene model's to_dict and _segment_distance), so that a change to a live
module (a new primitive kind, say) cannot look like a regression here. Only the kinds of
PRIMITIVE_KINDS below can be compared.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# ---------------------------------------------------------------- frozen copies of live names

PRIMITIVE_KINDS = ("cube", "sphere", "cone", "torus", "cylinder")  # core.config, frozen


class SceneError(ValueError):
    """scene_model.SceneError, frozen."""


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:  # geometry, frozen
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def random_rotation(rng: np.random.Generator) -> np.ndarray:  # geometry, frozen
    q = rng.normal(size=4)
    q = q / np.linalg.norm(q)
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _segment_distance(p: np.ndarray, path_end: np.ndarray) -> np.ndarray:  # scene_model
    L2 = float(path_end @ path_end)
    t = np.clip(p @ path_end / L2, 0.0, 1.0) if L2 > 0 else np.zeros(p.shape[:-1])
    return np.linalg.norm(p - t[..., None] * path_end, axis=-1)


# The scene model reduced to what the comparison reads: to_dict with the live conversions
# (floats, int segments, float64 arrays as lists), frozen.


@dataclass(frozen=True)
class Box:
    extents: np.ndarray
    T_world_box: np.ndarray
    textures: tuple[str, ...]
    texture_scale: float

    def to_dict(self) -> dict[str, Any]:
        return {"extents": np.array(self.extents, dtype=np.float64).tolist(),
                "T_world_box": np.array(self.T_world_box, dtype=np.float64).tolist(),
                "textures": [str(t) for t in self.textures],
                "texture_scale": float(self.texture_scale)}


@dataclass(frozen=True)
class Primitive:
    kind: str
    params: dict[str, Any]
    segments: tuple[int, ...]
    T_world_obj: np.ndarray
    texture: str

    def to_dict(self) -> dict[str, Any]:
        params = {k: (float(v) if isinstance(v, float) or np.ndim(v) == 0
                      else [float(x) for x in v]) for k, v in self.params.items()}
        return {"kind": self.kind, "params": params, "segments": [int(s) for s in self.segments],
                "T_world_obj": np.array(self.T_world_obj, dtype=np.float64).tolist(),
                "texture": str(self.texture)}


@dataclass(frozen=True)
class Light:
    direction: np.ndarray
    intensity: float

    def to_dict(self) -> dict[str, Any]:
        return {"direction": np.array(self.direction, dtype=np.float64).tolist(),
                "intensity": float(self.intensity)}


@dataclass(frozen=True)
class Scene:
    box: Box
    primitives: tuple[Primitive, ...]
    lights: tuple[Light, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"box": self.box.to_dict(), "primitives": [p.to_dict() for p in self.primitives],
                "lights": [light.to_dict() for light in self.lights]}


# ---------------------------------------------------------------- scene.py of 9dc385b

# Frontal centres lie within this angle of +z (a 90° square view spans 45° to its sides and
# 54.7° to its corners), so most of them are in view at frame 0 and occlude each other.
FRONTAL_HALF_ANGLE = math.radians(50.0)
HEIGHT_RATIO_RANGE = (0.5, 2.0)  # cone / cylinder height over diameter, log-uniform
TORUS_RATIO_RANGE = (0.15, 0.5)  # torus minor / major radius, uniform
_CUBE, _SPHERE, _CONE, _TORUS, _CYLINDER = (PRIMITIVE_KINDS.index(k) for k in
                                            ("cube", "sphere", "cone", "torus", "cylinder"))
_CHUNK = 16  # candidates drawn at once per unplaced primitive
_EPS = 1e-9  # metres of slack so that touching surfaces stay inside after round-off


def _log_uniform(lo: float, hi: float, u):
    return lo * (hi / lo) ** u


def _rotations(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` Gaussian draws -> ``(..., 3, 3)`` uniform random rotations (as in
    geometry.random_rotation, vectorised)."""
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _shapes(code: np.ndarray, size: np.ndarray, aspect: np.ndarray):
    """Shape numbers from characteristic sizes. code: index into PRIMITIVE_KINDS; size, aspect:
    same shape, aspect in [0, 1). Returns (p1, p2, bound): cube edge / radius / major radius,
    height / minor radius (0 for cube, sphere), bounding radius. All linear in ``size``."""
    lo, hi = HEIGHT_RATIO_RANGE
    height = size * lo * (hi / lo) ** aspect
    ratio = TORUS_RATIO_RANGE[0] + (TORUS_RATIO_RANGE[1] - TORUS_RATIO_RANGE[0]) * aspect
    major = 0.5 * size / (1.0 + ratio)  # outer diameter = 2 (R + r) = size
    cube, sphere, torus = code == _CUBE, code == _SPHERE, code == _TORUS
    revolve = (code == _CONE) | (code == _CYLINDER)
    p1 = np.select([cube, torus], [size, major], 0.5 * size)
    p2 = np.select([revolve, torus], [height, ratio * major], 0.0)
    bound = np.select([cube, sphere, revolve], [size * (math.sqrt(3) / 2), 0.5 * size,
                                                np.hypot(0.5 * size, 0.5 * height)], 0.5 * size)
    return p1, p2, bound


def _support(code: np.ndarray, p1: np.ndarray, p2: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Support function ``max_{x in shape} n . x`` of the analytic shapes. code/p1/p2: ``(M,)``;
    n: ``(M, A, 3)`` unit directions in the object frame. Returns ``(M, A)``."""
    c, s = n[..., 2], np.sqrt(np.maximum(1.0 - n[..., 2] ** 2, 0.0))
    a, b = p1[:, None], p2[:, None]
    cube = 0.5 * a * np.abs(n).sum(-1)
    cone = np.maximum(0.5 * b * c, -0.5 * b * c + a * s)  # apex at +h/2, base rim at -h/2
    cyl = 0.5 * b * np.abs(c) + a * s
    torus = a * s + b
    k = code[:, None]
    return np.select([k == _CUBE, k == _SPHERE, k == _CONE, k == _TORUS],
                     [cube, a + 0 * c, cone, torus], cyl)


def _sample_box_pose(rng: np.random.Generator, cfg, path_end: np.ndarray,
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
        h_pos = _support(code, p1_unit, p2_unit, n_axes)
        h_neg = _support(code, p1_unit, p2_unit, -n_axes)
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
            f"cannot place primitive {i} ({PRIMITIVE_KINDS[codes[i]]}"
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


def sample_scene(rng: np.random.Generator, cfg, path_end: np.ndarray,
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
    kinds = tuple(cfg.primitive_kinds)
    if not kinds or any(k not in PRIMITIVE_KINDS for k in kinds):
        raise SceneError(f"scene.primitive_kinds={kinds!r}: choose from {PRIMITIVE_KINDS}")
    # Frontal primitives need room: keep the facing wall at least the nearest frontal distance
    # away (without this, some scenes start right in front of a wall and fail).
    frontal_room = cfg.frontal_fraction > 0 and cfg.num_primitives_range[1] > 0
    ahead = cfg.primitive_distance_range[0] if frontal_room else 0.0
    extents, R_box, origin_box = _sample_box_pose(rng, cfg, path_end, ahead)
    T_world_box = make_transform(R_box, -R_box @ origin_box)

    n_lo, n_hi = cfg.num_primitives_range
    n = int(rng.integers(n_lo, n_hi + 1))
    codes = np.array([PRIMITIVE_KINDS.index(k) for k in kinds])[rng.integers(len(kinds), size=n)]
    frontal = np.arange(n) < math.floor(cfg.frontal_fraction * n + 0.5)  # the first ones
    p1, p2, R_obj, centre = _place(rng, cfg, codes, frontal, extents, R_box, origin_box, path_end)

    trng = rng if texture_rng is None else texture_rng
    wall_tex = trng.integers(len(texture_ids), size=6)
    prim_tex = trng.integers(len(texture_ids), size=n)
    r_lo, r_hi = cfg.wall_texture_repeats_range
    texture_scale = float(np.mean(extents)) / _log_uniform(r_lo, r_hi, trng.uniform())
    lights = _sample_lights(trng, cfg.light_intensities)
    segments = {"cube": (), "sphere": tuple(cfg.sphere_segments),
                "cone": (cfg.revolve_segments,), "cylinder": (cfg.revolve_segments,),
                "torus": tuple(cfg.torus_segments)}
    prims = []
    for i in range(n):
        kind = PRIMITIVE_KINDS[codes[i]]
        a, b = float(p1[i]), float(p2[i])
        params = {"cube": {"extents": [a, a, a]}, "sphere": {"radius": a},
                  "torus": {"major_radius": a, "minor_radius": b}}.get(
            kind, {"radius": a, "height": b})
        prims.append(Primitive(kind, params, segments[kind], make_transform(R_obj[i], centre[i]),
                               texture_ids[prim_tex[i]]))
    box = Box(extents, T_world_box, tuple(texture_ids[j] for j in wall_tex), texture_scale)
    return Scene(box, tuple(prims), lights)
