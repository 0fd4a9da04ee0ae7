"""Each primitive kind's mesh as a template the renderer's vertex stage evaluates (pure numpy).

A primitive's mesh (:mod:`stillbox_gen.world.mesh_primitives`) depends on its kind, its
tessellation and a few continuous size numbers. Every vertex attribute of the built-in kinds is
a fixed combination of those numbers, so one :class:`MeshTemplate` per (kind, tessellation) is
built once, uploaded once per GL context and drawn for every primitive of that kind with two
``(4,)`` coefficient vectors ``s``, ``t`` (per draw) instead of a mesh built and uploaded per
scene. Object frame, metres; per vertex (float32 columns of :data:`COLUMNS`)::

    position = p1 * s[0] + p2 * s[1]
    normal   = n1 * s[2] + n2 * s[3]                       (direction; renormalised after)
    uv       = u0 + u1 * t[0] + u2 * t[1] + dev[0] * (sin(t[2] dev[1]), -cos(t[2] dev[1]))

(``dev``: the developed cone side, whose texture coordinates are a rotation by the angle
``t[2] = beta`` per side triangle). :func:`evaluate` computes the same in float64;
tests/gen/test_mesh_templates.py checks it against :func:`primitives.primitive_mesh` for every
kind. Faces (counter-clockwise from outside) are the builders' own, so windings and vertex order
are those of the meshes. A mesh that has no template (a cube with unequal sides, a kind without
one, the box walls) is carried as-is by :func:`baked_template` (``s = (1, 0, 1, 0)``, ``t = 0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .mesh_primitives import (
    _CORNERS,
    _CUBE_NORMALS,
    _CUBE_UV,
    _QUAD_FACES_U32,
    _QUADS,
    MeshData,
    _cone_parts,
    _readonly,
    _ring,
    _torus_parts,
    _unit_sphere,
    cylinder_mesh,
    torus_repeats,
)

#: (name, floats) of a template vertex, in order (the GL side's attribute locations 0..7)
COLUMNS = (("p1", 3), ("p2", 3), ("n1", 3), ("n2", 3), ("u0", 2), ("u1", 2), ("u2", 2),
           ("dev", 2))
WIDTH = sum(n for _, n in COLUMNS)  # 20 floats a vertex
_OFFSET = dict(zip([c for c, _ in COLUMNS],
                   np.cumsum([0] + [n for _, n in COLUMNS[:-1]]).tolist(), strict=True))
BAKED_S = np.array([1.0, 0.0, 1.0, 0.0])
ZERO_T = np.zeros(4)


@dataclass(frozen=True, eq=False)
class MeshTemplate:
    """vertices ``(V, WIDTH) float32`` (:data:`COLUMNS`); faces ``(F, 3) uint32``."""

    vertices: np.ndarray
    faces: np.ndarray

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    def column(self, name: str) -> np.ndarray:
        o = _OFFSET[name]
        return self.vertices[:, o:o + dict(COLUMNS)[name]]


def _template(v: int, faces, **cols) -> MeshTemplate:
    out = np.zeros((v, WIDTH), np.float32)
    for name, value in cols.items():
        o = _OFFSET[name]
        out[:, o:o + dict(COLUMNS)[name]] = value
    return MeshTemplate(_readonly(out), _readonly(np.ascontiguousarray(faces, np.uint32)))


def evaluate(template: MeshTemplate, s, t) -> MeshData:
    """The mesh ``template`` stands for with coefficients ``s``, ``t`` ``(4,)``, in float64
    (then float32; normals renormalised), object frame: what the vertex stage computes."""
    s, t = np.asarray(s, np.float64), np.asarray(t, np.float64)
    c = {name: template.column(name).astype(np.float64) for name, _ in COLUMNS}
    pos = c["p1"] * s[0] + c["p2"] * s[1]
    nrm = c["n1"] * s[2] + c["n2"] * s[3]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    a = t[2] * c["dev"][:, 1:]
    uv = (c["u0"] + c["u1"] * t[0] + c["u2"] * t[1]
          + c["dev"][:, :1] * np.concatenate([np.sin(a), -np.cos(a)], 1))
    return MeshData(pos.astype(np.float32), uv.astype(np.float32), template.faces,
                    nrm.astype(np.float32))


def baked_template(mesh: MeshData) -> MeshTemplate:
    """A mesh as a template of itself (positions ``p1``, normals ``n1``, uv ``u0``), drawn with
    ``s = BAKED_S``, ``t = ZERO_T``."""
    return _template(mesh.num_vertices, mesh.faces, p1=mesh.positions, n1=mesh.normals,
                     u0=mesh.uv)


# ------------------------------------------------------------------------------- the kinds


@lru_cache(maxsize=1)
def walls_template() -> MeshTemplate:
    """The box's six inward walls (box_meshes' order and faces: wall k = faces 2k, 2k + 1) on
    the unit box ``|x_i| <= 1/2``: drawn with ``T_world_box diag(extents)`` as the transform
    and, per wall, ``t = (e_T, e_B, 0, 0) / texture_scale`` (its side lengths along its
    texture axes, :func:`wall_coefficients`): ``uv = corner (s, r) * t[:2]``."""
    pos, _, nrm = _QUADS[True]
    corners = np.broadcast_to(_CORNERS[None], (6, 4, 2)).reshape(-1, 2)
    z = np.zeros(24)
    return _template(24, _QUAD_FACES_U32, p1=pos.reshape(-1, 3), n1=nrm.reshape(-1, 3),
                     u1=np.stack([corners[:, 0], z], 1), u2=np.stack([z, corners[:, 1]], 1))


def wall_coefficients(extents, texture_scale: float) -> np.ndarray:
    """``(6, 4) float64``: each wall's ``t`` for :func:`walls_template`."""
    e = np.asarray(extents, np.float64)
    t = np.zeros((6, 4))
    t[:, :2] = e[_QUADS[True][1]] / float(texture_scale)
    return t



@lru_cache(maxsize=8)
def cube_template(segments: tuple = ()) -> MeshTemplate:
    """The unit cube (sides 1); ``s = (side, 0, 1, 0)``: equal sides only
    (:func:`cube_coefficients`)."""
    pos = _QUADS[False][0].reshape(-1, 3)
    return _template(24, _QUAD_FACES_U32, p1=pos, n1=_CUBE_NORMALS, u0=_CUBE_UV)


def cube_coefficients(params: dict, segments: tuple):
    e = params["extents"]
    if not e[0] == e[1] == e[2]:
        return None  # an unequal box maps its texture per face: baked
    return np.array([e[0], 0.0, 1.0, 0.0]), ZERO_T


@lru_cache(maxsize=16)
def sphere_template(segments: tuple) -> MeshTemplate:
    """The unit sphere of ``segments = (n_lon, n_lat)``; its UVs do not depend on the radius."""
    unit = _unit_sphere(*segments)
    return _template(unit.num_vertices, unit.faces, p1=unit.positions, n1=unit.normals,
                     u0=unit.uv)


def sphere_coefficients(params: dict, segments: tuple):
    return np.array([params["radius"], 0.0, 1.0, 0.0]), ZERO_T


@lru_cache(maxsize=16)
def cone_template(segments: tuple) -> MeshTemplate:
    """Cone of ``n`` sections: base ring, one apex per side triangle, base cap (cone_mesh's
    order). Position ``(x, y) r + z h``; side normal ``(x, y) h / slant + z r / slant``; side
    ring uv ``(0, 1) + (sin(beta k), -cos(beta k))``, ``k = i - n / 2``; cap uv ``(-x, y) r /
    slant``."""
    (n,) = segments
    _, steps, pos_t, nrm_t, cap_uv_t, faces = _cone_parts(n)
    v, b, a = 3 * n + 3, n + 1, 2 * n + 1
    n1, n2 = np.zeros((v, 3)), np.zeros((v, 3))
    n1[:a, :2], n2[:a, 2], n2[a:, 2] = nrm_t[:, :2], nrm_t[:, 2], -1.0
    u0, u1, dev = np.zeros((v, 2)), np.zeros((v, 2)), np.zeros((v, 2))
    u0[:a] = (0.0, 1.0)
    u1[a:] = cap_uv_t
    dev[:b, 0], dev[:b, 1] = 1.0, steps - 0.5 * n
    return _template(v, faces, p1=pos_t * (1.0, 1.0, 0.0), p2=pos_t * (0.0, 0.0, 1.0), n1=n1,
                     n2=n2, u0=u0, u1=u1, dev=dev)


def cone_coefficients(params: dict, segments: tuple):
    r, h = params["radius"], params["height"]
    slant = math.hypot(r, h)
    beta = 2.0 * math.asin(r * math.sin(math.pi / segments[0]) / slant)
    return np.array([r, h, h / slant, r / slant]), np.array([r / slant, 0.0, beta, 0.0])


@lru_cache(maxsize=16)
def cylinder_template(segments: tuple) -> MeshTemplate:
    """Cylinder of ``n`` sections (cylinder_mesh's order: side, bottom cap, top cap). Position
    ``(x, y) r + z h``; side uv ``(i / n) reps, (z + 1/2) h reps / (2 pi r)``; caps
    ``(+-x, y) reps / (2 pi)``."""
    (n,) = segments
    unit = cylinder_mesh(1.0, 1.0, n)  # its topology and unit directions; r = h = 1
    p = unit.positions.astype(np.float64)
    side = 2 * n + 2
    u1, u2 = np.zeros((len(p), 2)), np.zeros((len(p), 2))
    u1[:side, 0] = np.tile(np.arange(n + 1) / n, 2)
    u2[:side, 1] = p[:side, 2] + 0.5
    c, s = _ring(n)
    for k, sign in ((0, -1.0), (1, 1.0)):  # caps: centre, then ring
        o = side + k * (n + 2)
        u1[o + 1:o + n + 2] = np.stack([sign * c, s], 1) / (2 * np.pi)
    return _template(len(p), unit.faces, p1=p * (1.0, 1.0, 0.0), p2=p * (0.0, 0.0, 1.0),
                     n1=unit.normals, u1=u1, u2=u2)


def cylinder_coefficients(params: dict, segments: tuple):
    r, h = params["radius"], params["height"]
    reps = max(1, round(2 * np.pi * r / h))
    return np.array([r, h, 1.0, 0.0]), np.array([reps, h * reps / (2 * np.pi * r), 0.0, 0.0])


@lru_cache(maxsize=16)
def torus_template(segments: tuple) -> MeshTemplate:
    """Torus of ``(n_major, n_minor)``: position ``(ct, st, 0) R + (cp ct, cp st, sp) r``; uv
    ``(i / n_major) k_axis, (j / n_minor) k_tube``."""
    n_major, n_minor = segments
    cts, nrm, faces = _torus_parts(n_major, n_minor)
    cp, sp = _ring(n_minor)
    shape = (n_minor + 1, n_major + 1)
    p1 = np.zeros(shape + (3,))
    p1[..., :2] = cts
    p2 = np.concatenate([cp[:, None, None] * cts, np.broadcast_to(sp[:, None, None], shape + (1,))],
                        -1)
    i, j = np.meshgrid(np.arange(n_major + 1) / n_major, np.arange(n_minor + 1) / n_minor)
    z = np.zeros(shape)
    return _template(nrm.shape[0], faces, p1=p1.reshape(-1, 3), p2=p2.reshape(-1, 3), n1=nrm,
                     u1=np.stack([i, z], -1).reshape(-1, 2), u2=np.stack([z, j], -1).reshape(-1, 2))


def torus_coefficients(params: dict, segments: tuple):
    R, r = params["major_radius"], params["minor_radius"]
    if not 0 < r < R:
        return None  # torus_mesh refuses it: the baked path raises its error
    k_axis, k_tube = torus_repeats(R, r)
    return np.array([R, r, 1.0, 0.0]), np.array([k_axis, k_tube, 0.0, 0.0])

