"""Placement of a scene's primitives by rejection sampling, one scene or a batch at once.

The distributions are :mod:`stillbox_gen.world.scene`'s (its docstring). Here is the
vectorised arithmetic: each kind's shape numbers and support function, uniform rotations, the
largest distance at which a shape of growing size stays in the box, and :func:`place_all`,
which runs the rejection rounds of several scenes together. Pure numpy; frames and units as in
the scene module (world = frame 0's camera, OpenCV axes, metres).

Batching never changes a scene: each scene draws its candidates from its own generator in the
order and layout it would alone, every elementwise step then runs once over the candidates of
all the scenes (numpy's per-call cost, not the arithmetic, was most of a scene's sampling
time), and the steps that mix a scene's own vectors and matrices (the box axes in each object
frame, products with the box rotation and the camera path) run per scene on fresh copies of
its rows, as when it was placed alone. A batch of one is exactly the single-scene placement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .primitives import KINDS, kind_names
from .scene_model import SceneError, _segment_distance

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


def _support_pair(code: np.ndarray, p1: np.ndarray, p2: np.ndarray, n: np.ndarray,
                  groups=None) -> tuple[np.ndarray, np.ndarray]:
    """The support functions ``max_{x in shape} n . x`` of the analytic shapes along ``n`` and
    along ``-n``: code/p1/p2 ``(M,)``, n ``(M, A, 3)`` unit directions in the object frame,
    each result ``(M, A)``. Kinds symmetric about their centre reuse the support along n;
    the others (``PrimitiveKind.support_neg``, e.g. the cone) give it from the same arguments
    (the same bits as evaluating the support at -n: negation is exact). Each kind's support
    runs on its own rows only (``groups``: :func:`_kind_groups` of ``code``)."""
    groups = _kind_groups(code) if groups is None else groups
    pos = np.empty(n.shape[:-1])
    neg = pos if all(rec.support_neg is None for rec, _ in groups) else np.empty_like(pos)
    for rec, idx in groups:
        a, b, m = p1[idx, None], p2[idx, None], n[idx]
        pos[idx] = h = rec.support(a, b, m)
        if neg is not pos:
            neg[idx] = h if rec.support_neg is None else rec.support_neg(a, b, m)
    return pos, neg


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


@dataclass(eq=False)
class Placement:
    """One scene's placement problem and, after :func:`place_all`, its answer.

    rng: the scene's geometry stream (its candidates are drawn from it); codes ``(n,)`` int:
    each primitive's index into KINDS; frontal ``(n,) bool``; extents ``(3,)`` m; R_box
    ``(3, 3)`` R_world_box; origin_box ``(3,)``: the path's start in the box frame; path_end
    ``(3,)`` m, world frame. Result: ``placed = (p1, p2, R_world_obj, centre)`` (``(n,)``,
    ``(n,)``, ``(n, 3, 3)``, ``(n, 3)``), or ``error``, the SceneError naming the first
    primitive that found no place in ``scene.max_tries`` candidates."""

    rng: np.random.Generator
    codes: np.ndarray
    frontal: np.ndarray
    extents: np.ndarray
    R_box: np.ndarray
    origin_box: np.ndarray
    path_end: np.ndarray
    placed: tuple | None = None
    error: SceneError | None = None
    _todo: np.ndarray = field(default=None, repr=False)  # primitives still without a place
    _out: tuple = field(default=(), repr=False)


def place_all(cfg, jobs: list[Placement]) -> None:
    """Rejection-sample every primitive of every scene of ``jobs`` (``cfg``: a SceneConfig),
    in rounds of ``_CHUNK`` candidates per unplaced primitive (fewer in the last round of
    ``max_tries``); sets each job's ``placed`` or ``error``. A scene's result does not depend
    on the others in the batch (module docstring)."""
    (a_lo, a_hi), (d_lo, d_hi) = cfg.primitive_angular_size_range, cfg.primitive_distance_range
    cos_front = math.cos(FRONTAL_HALF_ANGLE)
    for j in jobs:
        n = len(j.codes)
        j._todo = np.arange(n)
        j._out = (np.zeros(n), np.zeros(n), np.zeros((n, 3, 3)), np.zeros((n, 3)))
    tries = 0  # every scene starts at once, so all of a round's scenes share its count
    active = [j for j in jobs if len(j._todo)]
    while active and tries < cfg.max_tries:
        k = min(_CHUNK, cfg.max_tries - tries)
        tries += k
        one = len(active) == 1  # a batch of one: the arrays are the scene's own
        sizes = [len(j._todo) * k for j in active]
        bounds = np.cumsum([0] + sizes).tolist()
        spans = list(zip(bounds[:-1], bounds[1:], strict=True))
        # Fixed draws per candidate (10 numbers), whatever the kind: one stream, one layout.
        qs, us = [], []
        for j in active:
            shape = (len(j._todo), k)
            qs.append(j.rng.normal(size=shape + (4,)).reshape(-1, 4))
            us.append(j.rng.uniform(size=(5,) + shape).reshape(5, -1))
        q = qs[0] if one else np.concatenate(qs)
        u_ang, u_aspect, u_cos, u_phi, u_dist = us[0] if one else np.concatenate(us, axis=1)
        code = _joined([np.repeat(j.codes[j._todo], k) for j in active])  # per candidate
        front = _joined([np.repeat(j.frontal[j._todo], k) for j in active])
        groups = _kind_groups(code)
        ang = _log_uniform(a_lo, a_hi, u_ang)
        p1_unit, p2_unit, bound_unit = _shapes(code, np.ones_like(ang), u_aspect, groups)
        R_obj = _rotations(q)
        cos_t = np.where(front, 1.0 - u_cos * (1.0 - cos_front), 1.0 - 2.0 * u_cos)
        sin_t, phi = np.sqrt(np.maximum(1.0 - cos_t**2, 0.0)), 2.0 * math.pi * u_phi
        u = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], -1)  # world direction
        # Per scene: the box axes in each object frame, and the directions in the box frame.
        n_axes, ub = np.empty((len(q), 3, 3)), np.empty((len(q), 3))
        for j, (a, b) in zip(active, spans, strict=True):
            R_s, u_s = (R_obj, u) if one else (R_obj[a:b].copy(), u[a:b].copy())
            n_axes[a:b] = np.einsum("ki,mkj->mij", j.R_box, R_s)
            ub[a:b] = u_s @ j.R_box
        h_pos, h_neg = _support_pair(code, p1_unit, p2_unit, n_axes, groups)
        low = [-0.5 * j.extents - j.origin_box + _EPS for j in active]  # the box around the
        high = [0.5 * j.extents - j.origin_box - _EPS for j in active]  # path's start
        if not one:
            low, high = (np.repeat(np.stack(v), sizes, axis=0) for v in (low, high))
        else:
            low, high = low[0], high[0]
        s_max = _max_distance(ub, ang, h_pos, h_neg, low, high)
        fits = s_max >= d_lo
        hi_d = np.clip(s_max, d_lo, d_hi)
        dist = _log_uniform(d_lo, hi_d, u_dist)
        size = ang * dist
        centre = dist[:, None] * u
        seg = _joined([_segment_distance(centre if one else centre[a:b].copy(), j.path_end)
                       for j, (a, b) in zip(active, spans, strict=True)])
        ok = fits & (seg - bound_unit * size >= cfg.camera_margin)
        for j, (a, b) in zip(active, spans, strict=True):
            valid = ok[a:b].reshape(len(j._todo), k)
            placed = valid.any(1)
            pick = a + np.flatnonzero(placed) * k + valid.argmax(1)[placed]
            idx = j._todo[placed]
            p1, p2, R, c = j._out
            p1[idx], p2[idx] = p1_unit[pick] * size[pick], p2_unit[pick] * size[pick]
            R[idx], c[idx] = R_obj[pick], centre[pick]
            j._todo = j._todo[~placed]
        active = [j for j in active if len(j._todo)]
    for j in jobs:
        if len(j._todo):
            j.error = _no_place(cfg, j, int(j._todo[0]))
        else:
            j.placed = j._out
        j._out = ()


def _joined(parts: list[np.ndarray]) -> np.ndarray:
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _no_place(cfg, j: Placement, i: int) -> SceneError:
    return SceneError(
        f"cannot place primitive {i} ({kind_names()[j.codes[i]]}"
        f"{', frontal' if j.frontal[i] else ''}) inside the box of extents "
        f"{np.round(j.extents, 2).tolist()} m with camera clearance {cfg.camera_margin:g} m "
        f"after {cfg.max_tries} tries (scene.primitive_distance_range="
        f"{cfg.primitive_distance_range}, scene.primitive_angular_size_range="
        f"{cfg.primitive_angular_size_range})")
