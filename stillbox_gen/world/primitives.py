"""One record per primitive kind: everything the generator does differently per kind.

A :class:`PrimitiveKind` holds a kind's name, its parameters, the config keys of its
tessellation, the numbers scene sampling draws for it, its support function, its bounding
radius, its mesh builder (which owns the kind's UV mapping, see
:mod:`stillbox_gen.world.mesh_primitives`) and the independent shape the synthetic test scenes
of :mod:`stillbox_gen.gl.fake` use. :data:`KINDS` (name -> record, in code order) is read by
scene sampling (:mod:`stillbox_gen.world.scene`), the scene model and its metadata
(:mod:`stillbox_gen.world.scene_model`), meshing (:func:`primitive_mesh`) and the fake scenes;
nothing else switches on a kind's name. How to add a kind: docs/dev/adding-a-primitive.md.

Frames and units: the object frame is centred on the primitive (docs/conventions.md, "Scene
description"); metres. Array arguments: ``size``/``aspect`` any common shape, float64;
support functions take ``a``, ``b`` ``(M, 1)`` (the two shape numbers) and unit directions
``n`` ``(M, A, 3)`` in the object frame and return ``(M, A)`` float64.

The order of :data:`KINDS` is the kind code scene sampling uses and must equal
``core.config.PRIMITIVE_KINDS`` (the config's list of valid names; the core room may not
import this one, so it holds the names only and this module checks that they agree).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.config import PRIMITIVE_KINDS
from . import mesh_templates as mt
from .geometry import invert_transform
from .mesh_primitives import (
    MeshData,
    _segments,
    cone_mesh,
    cube_mesh,
    cylinder_mesh,
    sphere_mesh,
    torus_mesh,
)

HEIGHT_RATIO_RANGE = (0.5, 2.0)  # cone / cylinder height over diameter, log-uniform
TORUS_RATIO_RANGE = (0.15, 0.5)  # torus minor / major radius, uniform

Shape = Callable[[np.ndarray, np.ndarray], tuple[Any, Any, Any]]
Support = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class PrimitiveKind:
    """Everything kind-specific about one primitive kind.

    name: the kind's name in configs (``scene.primitive_kinds``) and scene descriptions.
    params: keys of ``Primitive.params`` (metres; a key may hold a list, e.g. cube extents).
    config_keys: ``SceneConfig`` fields whose values, concatenated (an int counts as one), are
        the primitive's ``segments`` (its tessellation); ``()``: untessellated.
    n_segments: how many segment counts :attr:`mesh` needs (each >= 3); 0: segments ignored.
    shape: ``(size, aspect) -> (p1, p2, bound)``: the kind's two shape numbers and its
        bounding radius for a characteristic size ``size`` (m; an object's angular size times
        its distance) and an aspect draw ``aspect`` in [0, 1). Each result is an array shaped
        like ``size`` or a scalar, and must be linear in ``size`` (placement relies on it).
    params_of: ``(p1, p2) -> params`` (floats -> the ``Primitive.params`` dict).
    support: ``(a, b, n) -> h``: support function ``max_{x in shape} n . x`` of the shape with
        shape numbers ``(a, b)``, exact (it decides that the object fits in the box).
    support_neg: the support along ``-n`` from the same arguments, when the shape is not
        symmetric about its centre; None: ``h(-n) = h(n)``.
    bounding_radius: ``params -> float``: radius of the smallest sphere about the object
        origin containing the shape (camera clearance and the scene statistics use it).
    mesh: ``(params, segments) -> MeshData``: the UV-mapped mesh in the object frame.
    fake_shape: ``(size, rng) -> trimesh.Trimesh`` of about ``size`` metres, built without
        :mod:`stillbox_gen.world.mesh_primitives`, for the synthetic test scenes
        (:func:`stillbox_gen.gl.fake.synthetic_meshes`); None: the kind is not in them.
    clearance: ``(T_obj_world (M, 4, 4), params list, path_end (3,)) -> (M,)`` exact distances
        from the camera path to the solid shapes; None: the bounding sphere (a lower bound).
    template: ``segments -> MeshTemplate``: the kind's mesh as a template the renderer's vertex
        stage evaluates (:mod:`stillbox_gen.world.mesh_templates`), cached per tessellation;
        None: each primitive's :attr:`mesh` is carried as-is (slower, the same pixels).
    coefficients: ``(params, segments) -> (s (4,), t (4,))`` that turn :attr:`template` into
        :attr:`mesh`, or None for params the template cannot represent (carried as-is).
    """

    name: str
    params: tuple[str, ...]
    config_keys: tuple[str, ...]
    n_segments: int
    shape: Shape
    params_of: Callable[[float, float], dict]
    support: Support
    bounding_radius: Callable[[dict], float]
    mesh: Callable[[dict, tuple[int, ...]], MeshData]
    support_neg: Support | None = None
    fake_shape: Callable[[float, np.random.Generator], Any] | None = None
    clearance: Callable[[np.ndarray, list, np.ndarray], np.ndarray] | None = None
    template: Callable[[tuple[int, ...]], Any] | None = None
    coefficients: Callable[[dict, tuple[int, ...]], Any] | None = None

    def segments_of(self, scene_cfg) -> tuple[int, ...]:
        """The tessellation a ``SceneConfig`` gives this kind (its :attr:`config_keys`)."""
        out: tuple[int, ...] = ()
        for key in self.config_keys:
            value = getattr(scene_cfg, key)
            out += tuple(value) if isinstance(value, (tuple, list)) else (value,)
        return out


# ----------------------------------------------------------------------------- helpers


def _height(size, aspect):
    """Cone / cylinder height: height over diameter log-uniform in HEIGHT_RATIO_RANGE."""
    lo, hi = HEIGHT_RATIO_RANGE
    return size * lo * (hi / lo) ** aspect


def _cos_sin(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``n_z`` and ``sqrt(1 - n_z^2)`` of unit directions ``(..., 3)``."""
    c = n[..., 2]
    return c, np.sqrt(np.maximum(1.0 - n[..., 2] ** 2, 0.0))


def _revolved_shape(size, aspect):
    half, height = 0.5 * size, _height(size, aspect)
    return half, height, np.hypot(half, 0.5 * height)


def _torus_shape(size, aspect):
    ratio = TORUS_RATIO_RANGE[0] + (TORUS_RATIO_RANGE[1] - TORUS_RATIO_RANGE[0]) * aspect
    major = 0.5 * size / (1.0 + ratio)  # outer diameter = 2 (R + r) = size
    return major, ratio * major, 0.5 * size


def _cone_support(a, b, n):
    c, s = _cos_sin(n)
    x, y = 0.5 * b * c, a * s
    return np.maximum(x, -x + y)  # apex at +h/2, base rim at -h/2


def _cone_support_neg(a, b, n):
    # The formula at -n from the same terms: negation is exact, so these are its bits.
    c, s = _cos_sin(n)
    x, y = 0.5 * b * c, a * s
    return np.maximum(-x, x + y)


def _cylinder_support(a, b, n):
    c, s = _cos_sin(n)
    return 0.5 * b * np.abs(c) + a * s


def _torus_support(a, b, n):
    return a * _cos_sin(n)[1] + b


def _revolved_bound(p: dict) -> float:
    return math.hypot(p["radius"], 0.5 * p["height"])


def _segment_box_distance(p0: np.ndarray, d: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Exact distance from segments ``p0 + t d, t in [0, 1]`` (``(M, 3)``, object frame) to the
    solid axis-aligned boxes ``|x| <= half`` (``(M, 3)``): golden-section search on the convex
    point-to-box distance (the bracket shrinks to ~1e-10 of the segment)."""
    def f(t: np.ndarray) -> np.ndarray:
        p = p0 + t[:, None] * d
        return np.linalg.norm(np.maximum(np.abs(p) - half, 0.0), axis=-1)

    g = (math.sqrt(5.0) - 1.0) / 2.0
    m = len(p0)
    a, b = np.zeros(m), np.ones(m)
    c, e = b - g * (b - a), a + g * (b - a)
    fc, fe = f(c), f(e)
    for _ in range(50):  # one evaluation per step: the interval shrinks by g each time
        left = fc < fe
        a, b = np.where(left, a, c), np.where(left, e, b)
        c_new, e_new = b - g * (b - a), a + g * (b - a)
        new = f(np.where(left, c_new, e_new))
        c, e = np.where(left, c_new, e), np.where(left, c, e_new)
        fc, fe = np.where(left, new, fe), np.where(left, fc, new)
    return np.minimum.reduce([fc, fe, f(np.zeros(m)), f(np.ones(m))])


def _cube_clearance(T_obj_world: np.ndarray, params: list, path_end: np.ndarray) -> np.ndarray:
    p0 = T_obj_world[:, :3, 3]
    d = np.einsum("mij,j->mi", T_obj_world[:, :3, :3], path_end)
    half = 0.5 * np.array([p["extents"] for p in params])
    return _segment_box_distance(p0, d, half)


# Fake shapes: trimesh's own primitives (trimesh is imported when a synthetic scene is built).


def _fake_cube(size, rng):
    import trimesh
    return trimesh.creation.box(extents=size * rng.uniform(0.5, 1.0, size=3))


def _fake_sphere(size, rng):
    import trimesh
    return trimesh.creation.uv_sphere(radius=size / 2, count=[48, 24])


def _fake_cone(size, rng):
    import trimesh
    m = trimesh.creation.cone(radius=size / 2, height=size, sections=48)
    m.apply_translation([0, 0, -size / 2])
    return m


def _fake_torus(size, rng):
    import trimesh
    return trimesh.creation.torus(size * 0.35, size * 0.15, major_sections=48, minor_sections=24)


# ----------------------------------------------------------------------------- the records

_RECORDS = (
    PrimitiveKind(
        name="cube", params=("extents",), config_keys=(), n_segments=0,
        shape=lambda size, aspect: (size, 0.0, size * (math.sqrt(3) / 2)),
        params_of=lambda a, b: {"extents": [a, a, a]},
        support=lambda a, b, n: 0.5 * a * np.abs(n).sum(-1),
        bounding_radius=lambda p: 0.5 * float(np.linalg.norm(p["extents"])),
        mesh=lambda p, seg: cube_mesh(p["extents"]),
        fake_shape=_fake_cube, clearance=_cube_clearance,
        template=mt.cube_template, coefficients=mt.cube_coefficients),
    PrimitiveKind(
        name="sphere", params=("radius",), config_keys=("sphere_segments",), n_segments=2,
        shape=lambda size, aspect: (0.5 * size, 0.0, 0.5 * size),
        params_of=lambda a, b: {"radius": a},
        support=lambda a, b, n: a + 0 * n[..., 2],
        bounding_radius=lambda p: p["radius"],
        mesh=lambda p, seg: sphere_mesh(p["radius"], *seg),
        fake_shape=_fake_sphere, template=mt.sphere_template,
        coefficients=mt.sphere_coefficients),
    PrimitiveKind(
        name="cone", params=("radius", "height"), config_keys=("revolve_segments",),
        n_segments=1, shape=_revolved_shape,
        params_of=lambda a, b: {"radius": a, "height": b},
        support=_cone_support, support_neg=_cone_support_neg, bounding_radius=_revolved_bound,
        mesh=lambda p, seg: cone_mesh(p["radius"], p["height"], *seg),
        fake_shape=_fake_cone, template=mt.cone_template, coefficients=mt.cone_coefficients),
    PrimitiveKind(
        name="torus", params=("major_radius", "minor_radius"), config_keys=("torus_segments",),
        n_segments=2, shape=_torus_shape,
        params_of=lambda a, b: {"major_radius": a, "minor_radius": b},
        support=_torus_support,
        bounding_radius=lambda p: p["major_radius"] + p["minor_radius"],
        mesh=lambda p, seg: torus_mesh(p["major_radius"], p["minor_radius"], *seg),
        fake_shape=_fake_torus, template=mt.torus_template,
        coefficients=mt.torus_coefficients),
    # Not in the synthetic test scenes: they predate it, and adding it would change them.
    PrimitiveKind(
        name="cylinder", params=("radius", "height"), config_keys=("revolve_segments",),
        n_segments=1, shape=_revolved_shape,
        params_of=lambda a, b: {"radius": a, "height": b},
        support=_cylinder_support, bounding_radius=_revolved_bound,
        mesh=lambda p, seg: cylinder_mesh(p["radius"], p["height"], *seg),
        template=mt.cylinder_template, coefficients=mt.cylinder_coefficients),
)

#: name -> record; the order is the kind code (tests register extra kinds with setitem).
KINDS: dict[str, PrimitiveKind] = {r.name: r for r in _RECORDS}

if tuple(KINDS) != PRIMITIVE_KINDS:  # the config validates names against its own tuple
    raise ImportError(f"world.primitives.KINDS {tuple(KINDS)} must equal "
                      f"core.config.PRIMITIVE_KINDS {PRIMITIVE_KINDS}: add the name there too")


def kind_names() -> tuple[str, ...]:
    """Names of the registered kinds, in code order."""
    return tuple(KINDS)


def get_kind(name: str) -> PrimitiveKind:
    """The record of ``name``; ValueError naming the known kinds if there is none."""
    try:
        return KINDS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown primitive kind {name!r}: choose from {kind_names()}") from None


def primitive_mesh(kind: str, params: dict, segments: tuple[int, ...] = ()) -> MeshData:
    """The mesh of one primitive in its OBJECT frame (metres), per docs/conventions.md.

    cube ``{"extents": [a, b, c]}`` (segments ignored); sphere ``{"radius"}``, segments
    ``(n_lon, n_lat)``; cone / cylinder ``{"radius", "height"}``, segments ``(n,)``; torus
    ``{"major_radius", "minor_radius"}``, segments ``(n_major, n_minor)``; other kinds: their
    record's :attr:`PrimitiveKind.params` and :attr:`PrimitiveKind.n_segments`.
    """
    rec = KINDS.get(kind)
    if rec is None:
        raise ValueError(f"unknown primitive kind {kind!r}")
    seg = _segments(kind, segments, rec.n_segments) if rec.n_segments else ()
    return rec.mesh(params, seg)


def bounding_radius(prim) -> float:
    """Radius (m) of the smallest sphere about the object origin that contains ``prim`` (a
    ``Primitive``: ``.kind``, ``.params``)."""
    return KINDS[prim.kind].bounding_radius(prim.params)


def exact_clearance(prims: list, path_end: np.ndarray) -> tuple[np.ndarray, list]:
    """Exact path-to-surface distances ``(K,)`` of the primitives whose record has a
    :attr:`PrimitiveKind.clearance`, and the list of the others (for a bounding-sphere bound).
    ``prims``: items with ``.kind, .params, .T_world_obj``; path_end ``(3,)`` m, world frame."""
    groups: dict[str, list] = {}
    rest = []
    for p in prims:
        if KINDS[p.kind].clearance is None:
            rest.append(p)
        else:
            groups.setdefault(p.kind, []).append(p)
    exact = [KINDS[k].clearance(invert_transform(np.stack([p.T_world_obj for p in g])),
                                [p.params for p in g], path_end)
             for k, g in groups.items()]
    return (np.concatenate(exact) if exact else np.zeros(0)), rest
