"""UV-mapped triangle meshes of the scene primitives and the box walls (pure numpy).

Conventions (docs/conventions.md, "Scene description"): object frames are centred on the
primitive; cone/cylinder axis +z spanning ``z in [-h/2, h/2]`` (cone apex at +h/2); the torus
lies in the object xy-plane around +z. Every vertex lies exactly on the analytic surface.
Which builder serves which kind (and with which parameters): :mod:`stillbox_gen.world.primitives`.

Texture mapping rules, so textures neither mirror nor smear (texel aspect stays near 1:1):

- Triangles are counter-clockwise seen from outside (walls: from inside the box) and, in
  texture space (u right, v up), counter-clockwise too: seen from the front a texture is never
  mirrored. ``v = 1`` is the top row of the image (pyrender uploads images flipped, matching).
- Seams: vertices along a seam are duplicated so that u/v run continuously in every triangle
  (no wrap-around triangle); REPEAT wrap handles values outside [0, 1].
- Sphere: longitude/latitude between +-45 degrees with ``SPHERE_REPEATS`` repeats around the
  equator and v scaled to the same arc length; the polar caps (above 45 degrees) are mapped
  planarly onto the equator plane, which removes the pole pinch (max aspect ~1.4).
- Cylinder: an integer number of repeats around, v at the same metric scale; planar caps.
- Cone: the side is developed (unrolled flat, isometrically, triangle by triangle) so the
  mapping is exact 1:1; a planar base cap at the same scale.
- Torus: repeat counts around the tube and around the axis in the ratio of the circumferences.
- Cube: each face shows the texture once along its longer side (the shorter side a crop).
- Box walls: ``uv = position / texture_scale`` (metres), so walls tile at a fixed metric scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

SPHERE_REPEATS = 4  # texture repeats around a sphere's equator

# (outward normal, tangent T = +u direction, bitangent B = +v direction), T x B = normal.
_CUBE_FACES = {
    "-x": ((-1, 0, 0), (0, -1, 0), (0, 0, 1)),
    "+x": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    "-y": ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
    "+y": ((0, 1, 0), (-1, 0, 0), (0, 0, 1)),
    "-z": ((0, 0, -1), (-1, 0, 0), (0, 1, 0)),
    "+z": ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
}
WALL_FACES = ("-x", "+x", "-y", "+y", "-z", "+z")  # order of the box's 6 texture ids
_FACE_AXES = np.array([_CUBE_FACES[f] for f in WALL_FACES], dtype=np.float64)  # (6, 3, 3)
# A wall on side -x faces +x (into the box): it uses the axes of the cube face "+x", etc.
_WALL_AXES = _FACE_AXES[[1, 0, 3, 2, 5, 4]]
_IDENTITY = np.eye(4)
_CORNERS = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])  # (s, r) / size
_QUAD_FACES = (np.array([[0, 1, 2], [0, 2, 3]])[None] + 4 * np.arange(6)[:, None, None]
               ).reshape(-1, 3)


@dataclass(frozen=True, eq=False)
class MeshData:
    """A triangle mesh with per-vertex UVs and normals.

    positions: ``(V, 3) float32`` metres (object or world frame, as the producer says).
    uv: ``(V, 2) float32``, u right, v up (v = 1 is the image's top row), may exceed [0, 1]:
        sample with REPEAT wrap.
    faces: ``(F, 3) uint32`` vertex indices, counter-clockwise seen from outside (front face).
    normals: ``(V, 3) float32`` unit, outward (box walls: pointing into the box).
    light: ``(V,) float32`` direct light in [0, 1] from the scene's world-fixed lights
        (:mod:`stillbox_gen.world.lighting`), or None = unlit (1 everywhere).

    Arrays may be read-only views of shared caches (e.g. a sphere's UVs): copy to modify.
    """

    positions: np.ndarray
    uv: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    light: np.ndarray | None = None

    def __post_init__(self) -> None:
        v = self.positions.shape[0]
        if (self.positions.shape != (v, 3) or self.uv.shape != (v, 2)
                or self.normals.shape != (v, 3) or self.faces.ndim != 2
                or self.faces.shape[1] != 3
                or (self.light is not None and self.light.shape != (v,))):
            raise ValueError(f"inconsistent mesh shapes: positions {self.positions.shape}, "
                             f"uv {self.uv.shape}, normals {self.normals.shape}, "
                             f"faces {self.faces.shape}")

    @property
    def num_vertices(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])


def _mesh(positions, uv, faces, normals) -> MeshData:
    return MeshData(np.ascontiguousarray(positions, dtype=np.float32),
                    np.ascontiguousarray(uv, dtype=np.float32),
                    np.ascontiguousarray(faces, dtype=np.uint32),
                    np.ascontiguousarray(normals, dtype=np.float32))


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)  # cached topology is shared: never mutate it
    return a


@lru_cache(maxsize=64)
def _grid_faces(nu: int, nv: int) -> np.ndarray:
    """Faces of a ``(nv + 1, nu + 1)`` vertex grid (index ``j * (nu + 1) + i``, i along u, j
    along v), two triangles per cell, counter-clockwise in (u, v)."""
    i, j = np.meshgrid(np.arange(nu), np.arange(nv))
    a = (j * (nu + 1) + i).ravel()
    b, c, d = a + 1, a + nu + 2, a + nu + 1
    return _readonly(np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]))


@lru_cache(maxsize=64)
def _ring(n: int) -> tuple[np.ndarray, np.ndarray]:
    """cos, sin of ``2 pi i / n`` for ``i = 0..n``; entry n copies entry 0 exactly (seam)."""
    t = 2.0 * np.pi * np.arange(n + 1) / n
    c, s = np.cos(t), np.sin(t)
    c[n], s[n] = c[0], s[0]
    return _readonly(c), _readonly(s)


def _fan_faces(center: int, ring0: int, n: int, reverse: bool) -> np.ndarray:
    """Triangles (center, ring_i, ring_i+1) over ring vertices ``ring0 .. ring0 + n``."""
    i = np.arange(n) + ring0
    f = np.stack([np.full(n, center), i, i + 1], 1)
    return f[:, [0, 2, 1]] if reverse else f


def _cap(radius: float, z: float, n: int, scale: float) -> tuple:
    """Flat disc at height z, normal +z (z > 0) or -z, fan around a centre vertex; planar
    UV ``(+-x, y) / scale`` chosen so it is not mirrored seen from outside."""
    c, s = _ring(n)
    sign = 1.0 if z > 0 else -1.0
    ring = np.stack([radius * c, radius * s, np.full(n + 1, z)], 1)
    pos = np.concatenate([[[0.0, 0.0, z]], ring])
    uv = np.stack([sign * pos[:, 0], pos[:, 1]], 1) / scale
    nrm = np.tile([0.0, 0.0, sign], (n + 2, 1))
    return pos, uv, _fan_faces(0, 1, n, reverse=sign < 0), nrm


def _combine(parts: list[tuple]) -> MeshData:
    """Concatenate ``(pos, uv, faces, normals)`` float64/int parts into one MeshData."""
    offset, faces = 0, []
    for p in parts:
        faces.append(np.asarray(p[2]) + offset)
        offset += len(p[0])
    return _mesh(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                 np.concatenate(faces), np.concatenate([p[3] for p in parts]))


def _positive(name: str, value) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _segments(kind: str, segments, count: int, minimum: int = 3) -> tuple[int, ...]:
    seg = tuple(int(s) for s in segments)
    if len(seg) != count or min(seg) < minimum:
        raise ValueError(f"{kind} needs {count} segment count(s) >= {minimum}, got {segments!r}")
    return seg


# ----------------------------------------------------------------------------- primitives


def _quad_pattern(inward: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 6 faces (WALL_FACES order) of the box ``|x_i| <= 1/2``: corner positions (6, 4, 3)
    (every coordinate is exactly +-0.5: along its face's normal, tangent or bitangent), the
    axis index of each face's (T, B) (6, 2), normals (6, 4, 3)."""
    axes = _WALL_AXES if inward else _FACE_AXES
    n, t, b = axes[:, 0], axes[:, 1], axes[:, 2]  # (6, 3) each
    sr = np.broadcast_to(_CORNERS[None], (6, 4, 2))
    centre = (-0.5 if inward else 0.5) * n
    pos = centre[:, None] + sr[..., :1] * t[:, None] + sr[..., 1:] * b[:, None]
    tb = np.stack([np.abs(t).argmax(1), np.abs(b).argmax(1)], 1)
    return _readonly(pos), _readonly(tb), _readonly(np.broadcast_to(n[:, None], (6, 4, 3)).copy())


_QUADS = {inward: _quad_pattern(inward) for inward in (False, True)}
_CUBE_NORMALS = _readonly(_QUADS[False][2].reshape(-1, 3).astype(np.float32))
_QUAD_FACES_U32 = _readonly(_QUAD_FACES.astype(np.uint32))
_CUBE_UV = _readonly((_CORNERS + 0.5)[None].repeat(6, 0).reshape(-1, 2).astype(np.float32))


def _face_quads(extents, inward: bool) -> tuple[np.ndarray, ...]:
    """The 6 faces of an origin-centred box of side lengths ``extents``, faces in WALL_FACES
    order, 4 corners each. Outward (cube) or inward (walls: face "-x" lies at x = -sx/2 and
    faces +x). Returns pos (6, 4, 3), (s, r) corner coordinates along the face's (T, B) axes
    (6, 4, 2), face extents along (T, B) (6, 2), faces (12, 3), normals (6, 4, 3).

    Every corner coordinate is ``+-e_i / 2`` and every face extent an ``e_i``, so the unit
    pattern times the extents is exact (the same bits as summing centre + s T + r B)."""
    e = np.array([_positive("box extent", x) for x in extents], dtype=np.float64)
    if e.shape != (3,):
        raise ValueError(f"a box needs 3 extents, got {extents!r}")
    unit, tb, nrm = _QUADS[inward]
    size = e[tb]  # (6, 2)
    return unit * e, _CORNERS[None] * size[:, None, :], size, _QUAD_FACES, nrm


def cube_mesh(extents) -> MeshData:
    """Box of side lengths ``extents`` (3,) centred at the origin; 24 vertices, 12 triangles.
    Each face shows the texture once along its longer side, unstretched."""
    pos, sr, size, _, _ = _face_quads(extents, inward=False)
    if size.min() == size.max():  # all sides equal: every uv is (0 or a) / a, 0 or 1
        uv = _CUBE_UV
    else:
        uv = ((sr + 0.5 * size[:, None]) / size.max(axis=1)[:, None, None]).reshape(-1, 2)
    return MeshData(pos.reshape(-1, 3).astype(np.float32), uv.astype(np.float32),
                    _QUAD_FACES_U32, _CUBE_NORMALS)


def sphere_mesh(radius: float, n_lon: int, n_lat: int) -> MeshData:
    """UV sphere; latitude rings every ``pi / n_lat``; caps beyond the ring nearest 45 degrees
    mapped planarly, the band between by longitude/latitude. UVs do not depend on the radius:
    the unit sphere is built once per tessellation and scaled."""
    r = _positive("sphere radius", radius)
    unit = _unit_sphere(int(n_lon), int(n_lat))
    return MeshData((_unit_sphere64(int(n_lon), int(n_lat)) * r).astype(np.float32), unit.uv,
                    unit.faces, unit.normals)


@lru_cache(maxsize=16)
def _unit_sphere64(n_lon: int, n_lat: int) -> np.ndarray:
    """The unit sphere's float32 positions as float64 (exact), ready to scale."""
    return _readonly(_unit_sphere(n_lon, n_lat).positions.astype(np.float64))


@lru_cache(maxsize=16)
def _unit_sphere(n_lon: int, n_lat: int) -> MeshData:
    r = 1.0
    kc = max(1, int(n_lat / 4 + 0.5))  # ring index of the southern cap boundary
    lat = -0.5 * np.pi + np.pi * np.arange(n_lat + 1) / n_lat
    c, s = _ring(n_lon)
    scale = 2.0 * np.pi * r / SPHERE_REPEATS  # metres per texture repeat

    def rings(k0: int, k1: int) -> np.ndarray:  # unit directions, ((k1-k0+1)*(n_lon+1), 3)
        cl, sl = np.cos(lat[k0:k1 + 1]), np.sin(lat[k0:k1 + 1])
        z = np.broadcast_to(sl[:, None], (len(cl), n_lon + 1))
        d = np.stack([cl[:, None] * c, cl[:, None] * s, z], -1)
        return d.reshape(-1, 3)

    parts = []
    # Band: u = repeats * lon / 2pi, v at the same arc length per unit.
    band = rings(kc, n_lat - kc)
    i, k = np.meshgrid(np.arange(n_lon + 1), np.arange(kc, n_lat - kc + 1))
    uv = np.stack([SPHERE_REPEATS * i.ravel() / n_lon,
                   SPHERE_REPEATS * lat[k.ravel()] / (2 * np.pi)], 1)
    parts.append((r * band, uv, _grid_faces(n_lon, n_lat - 2 * kc), band))
    # Caps: rings plus a pole vertex; planar UV on the equator plane, unmirrored from outside.
    for south in (True, False):
        k0, k1 = (1, kc) if south else (n_lat - kc, n_lat - 1)
        d = np.concatenate([rings(k0, k1), [[0.0, 0.0, -1.0 if south else 1.0]]])
        pole = len(d) - 1
        faces = [_grid_faces(n_lon, k1 - k0)] if k1 > k0 else []
        last = 0 if south else (k1 - k0) * (n_lon + 1)  # ring next to the pole
        faces.append(_fan_faces(pole, last, n_lon, reverse=south))
        p = r * d
        uv = np.stack([(-1.0 if south else 1.0) * p[:, 0], p[:, 1]], 1) / scale
        parts.append((p, uv, np.concatenate(faces), d))
    mesh = _combine(parts)
    for a in (mesh.positions, mesh.uv, mesh.faces, mesh.normals):
        _readonly(a)  # shared by every sphere of this tessellation
    return mesh


def cylinder_mesh(radius: float, height: float, n: int) -> MeshData:
    """Closed cylinder, axis +z, ``z in [-h/2, h/2]``; side + two caps."""
    r, h = _positive("cylinder radius", radius), _positive("cylinder height", height)
    reps = max(1, round(2 * np.pi * r / h))  # repeats around: texture ~ as tall as wide
    scale = 2 * np.pi * r / reps
    c, s = _ring(n)
    z = np.array([-0.5 * h, 0.5 * h])
    pos = np.stack([np.tile(r * c, 2), np.tile(r * s, 2), np.repeat(z, n + 1)], 1)
    u = reps * np.arange(n + 1) / n
    uv = np.stack([np.tile(u, 2), (pos[:, 2] + 0.5 * h) / scale], 1)
    nrm = np.stack([np.tile(c, 2), np.tile(s, 2), np.zeros(2 * n + 2)], 1)
    side = (pos, uv, _grid_faces(n, 1), nrm)
    return _combine([side, _cap(r, -0.5 * h, n, scale), _cap(r, 0.5 * h, n, scale)])


@lru_cache(maxsize=64)
def _cone_parts(n: int) -> tuple:
    """What a cone of n sections shares with every other: ``sin(pi / n)``, ``0..n``; vertex
    templates that one multiply by the radius / height turns into the cone's own numbers
    (x, y are cos, sin or 0, z +-1/2: each entry is then the straightforward product, bit for
    bit): positions ``(3n + 3, 3)`` (times (r, r, h)), side normals ``(2n + 1, 3)`` (times
    (h, h, r), then / slant), cap UVs ``(n + 2, 2)`` (times r, then / slant: (-x, y), the
    centre's -0.0 included); faces (side, then base cap) ``(3n, 3) uint32``."""
    c, s = _ring(n)
    mid = 2 * np.pi * (np.arange(n) + 0.5) / n
    i = np.arange(n)
    faces = np.concatenate([np.stack([i, i + 1, n + 1 + i], 1),  # (B_i, B_i+1, apex_i)
                            _fan_faces(0, 1, n, reverse=True) + (2 * n + 1)])
    zero, one = np.zeros(n), np.ones(2 * n + 1)
    ring = np.stack([c, s, np.full(n + 1, -0.5)], 1)
    pos = np.concatenate([ring, np.stack([zero, zero, np.full(n, 0.5)], 1), [[0.0, 0.0, -0.5]],
                          ring])
    side_nrm = np.stack([np.concatenate([c, np.cos(mid)]), np.concatenate([s, np.sin(mid)]),
                         one], 1)
    cap_uv = np.concatenate([[[-0.0, 0.0]], np.stack([-c, s], 1)])
    return (np.sin(np.pi / n), np.arange(n + 1), _readonly(pos), _readonly(side_nrm),
            _readonly(cap_uv), _readonly(faces.astype(np.uint32)))


def cone_mesh(radius: float, height: float, n: int) -> MeshData:
    """Closed cone, axis +z, base at ``z = -h/2``, apex at ``z = +h/2``. The side is developed
    flat (exactly, per triangle): texel aspect 1:1, apex without pinch.

    Vertices: base ring (n + 1), one apex per side triangle (n: its own normal), then the base
    cap's centre and ring (n + 2, planar UV at the side's metric scale)."""
    r, h, n = _positive("cone radius", radius), _positive("cone height", height), int(n)
    sin_step, steps, pos_t, nrm_t, cap_uv_t, faces = _cone_parts(n)
    slant = float(np.hypot(r, h))
    beta = 2.0 * np.arcsin(r * sin_step / slant)  # apex angle of one side triangle
    psi = -0.5 * np.pi - 0.5 * n * beta + beta * steps  # developed directions
    b, a = n + 1, 2 * n + 1  # ends of the base ring and of the apexes
    uv = np.empty((3 * n + 3, 2), np.float32)
    uv[:b, 0], uv[:b, 1] = 0.0 + np.cos(psi), 1.0 + np.sin(psi)  # apex at (0, 1)
    uv[b:a] = (0.0, 1.0)
    uv[a:] = cap_uv_t * r / slant  # the cap: (-x, y) / slant, unmirrored seen from below
    nrm = np.empty((3 * n + 3, 3), np.float32)
    nrm[:a] = nrm_t * (h, h, r) / slant
    nrm[a:] = (0.0, 0.0, -1.0)
    return MeshData((pos_t * (r, r, h)).astype(np.float32), uv, faces, nrm)


def torus_repeats(major_radius: float, minor_radius: float) -> tuple[int, int]:
    """(repeats around the axis, repeats around the tube) minimising the worst texel aspect
    ``(R + r cos phi) k_tube / (r k_axis)`` over the tube angle phi (integers, so the texture
    closes up at the seams)."""
    R, r = major_radius, minor_radius
    best = None
    for k_tube in (1, 2, 3):
        ideal = k_tube * math.sqrt(R * R - r * r) / r
        for k_axis in (max(1, int(ideal)), int(ideal) + 1):
            hi, lo = (R + r) * k_tube / (r * k_axis), (R - r) * k_tube / (r * k_axis)
            worst = max(hi, 1.0 / lo)
            if best is None or worst < best[0] - 1e-9:
                best = (worst, k_axis, k_tube)
    return best[1], best[2]


@lru_cache(maxsize=64)
def _torus_parts(n_major: int, n_minor: int) -> tuple:
    """What a torus tessellation shares with every other: (cos, sin) around the axis
    ``(n_major + 1, 2)``, normals ``(V, 3) float32``, faces ``uint32``."""
    ct, st = _ring(n_major)
    cp, sp = _ring(n_minor)
    shape = (n_minor + 1, n_major + 1)  # rows: tube angle phi (v), columns: axis angle (u)
    nrm = np.stack([cp[:, None] * ct, cp[:, None] * st, np.broadcast_to(sp[:, None], shape)], -1)
    return (_readonly(np.stack([ct, st], -1)), _readonly(nrm.reshape(-1, 3).astype(np.float32)),
            _readonly(_grid_faces(n_major, n_minor).astype(np.uint32)))


@lru_cache(maxsize=256)
def _torus_uv(k_axis: int, k_tube: int, n_major: int, n_minor: int) -> np.ndarray:
    i, j = np.meshgrid(np.arange(n_major + 1), np.arange(n_minor + 1))
    uv = np.stack([k_axis * i / n_major, k_tube * j / n_minor], -1)
    return _readonly(uv.reshape(-1, 2).astype(np.float32))


def torus_mesh(major_radius: float, minor_radius: float, n_major: int, n_minor: int) -> MeshData:
    """Ring torus in the xy-plane around +z (requires major > minor > 0). Vertex grid: rows
    the tube angle (v), columns the angle around the axis (u); only positions depend on the
    radii, the rest is shared per tessellation (read-only)."""
    R = _positive("torus major_radius", major_radius)
    r = _positive("torus minor_radius", minor_radius)
    if not r < R:
        raise ValueError(f"torus needs minor_radius < major_radius, got {r} >= {R}")
    k_axis, k_tube = torus_repeats(R, r)
    n_major, n_minor = int(n_major), int(n_minor)
    cts, nrm, faces = _torus_parts(n_major, n_minor)
    cp, sp = _ring(n_minor)
    pos = np.empty((n_minor + 1, n_major + 1, 3), np.float32)
    pos[..., :2] = (R + r * cp)[:, None, None] * cts  # (distance from the axis) (cos, sin)
    pos[..., 2] = (r * sp)[:, None]
    return MeshData(pos.reshape(-1, 3), _torus_uv(k_axis, k_tube, n_major, n_minor), faces, nrm)
