"""Frozen reference: stillbox_gen/world/meshes.py and lighting.direct_light as of commit 9dc385b,
verbatim, the oracle that tests/gen/test_meshes_fast.py compares the optimised mesh building
against, byte for byte. Do not "fix" or speed this up: it is the definition of the output.

Self-contained: numpy only, nothing from stillbox_gen, so that a change to a live module (a new
primitive kind, say) cannot look like a regression here; PRIMITIVE_KINDS below are the kinds it
knows (the config's list of 9dc385b, frozen), the only ones the comparison can cover.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

PRIMITIVE_KINDS = ("cube", "sphere", "cone", "torus", "cylinder")  # core.config, frozen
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
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _segments(kind: str, segments, count: int, minimum: int = 3) -> tuple[int, ...]:
    seg = tuple(int(s) for s in segments)
    if len(seg) != count or min(seg) < minimum:
        raise ValueError(f"{kind} needs {count} segment count(s) >= {minimum}, got {segments!r}")
    return seg


# ----------------------------------------------------------------------------- primitives


def _face_quads(extents, inward: bool) -> tuple[np.ndarray, ...]:
    """The 6 faces of an origin-centred box of side lengths ``extents``, faces in WALL_FACES
    order, 4 corners each. Outward (cube) or inward (walls: face "-x" lies at x = -sx/2 and
    faces +x). Returns pos (6, 4, 3), (s, r) corner coordinates along the face's (T, B) axes
    (6, 4, 2), face extents along (T, B) (6, 2), faces (12, 3), normals (6, 4, 3)."""
    e = np.array([_positive("box extent", x) for x in extents], dtype=np.float64)
    if e.shape != (3,):
        raise ValueError(f"a box needs 3 extents, got {extents!r}")
    axes = _WALL_AXES if inward else _FACE_AXES
    n, t, b = axes[:, 0], axes[:, 1], axes[:, 2]  # (6, 3) each
    half_n = 0.5 * (np.abs(n) @ e)
    size = np.stack([np.abs(t) @ e, np.abs(b) @ e], 1)  # (6, 2)
    sr = _CORNERS[None] * size[:, None, :]  # (6, 4, 2)
    centre = (-1.0 if inward else 1.0) * n * half_n[:, None]
    pos = centre[:, None] + sr[..., :1] * t[:, None] + sr[..., 1:] * b[:, None]
    return pos, sr, size, _QUAD_FACES, np.broadcast_to(n[:, None], (6, 4, 3))


def cube_mesh(extents) -> MeshData:
    """Box of side lengths ``extents`` (3,) centred at the origin; 24 vertices, 12 triangles.
    Each face shows the texture once along its longer side, unstretched."""
    pos, sr, size, faces, nrm = _face_quads(extents, inward=False)
    uv = (sr + 0.5 * size[:, None]) / size.max(axis=1)[:, None, None]
    return _mesh(pos.reshape(-1, 3), uv.reshape(-1, 2), faces, nrm.reshape(-1, 3))


def sphere_mesh(radius: float, n_lon: int, n_lat: int) -> MeshData:
    """UV sphere; latitude rings every ``pi / n_lat``; caps beyond the ring nearest 45 degrees
    mapped planarly, the band between by longitude/latitude. UVs do not depend on the radius:
    the unit sphere is built once per tessellation and scaled."""
    r = _positive("sphere radius", radius)
    unit = _unit_sphere(int(n_lon), int(n_lat))
    return MeshData((unit.positions.astype(np.float64) * r).astype(np.float32), unit.uv,
                    unit.faces, unit.normals)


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


def cone_mesh(radius: float, height: float, n: int) -> MeshData:
    """Closed cone, axis +z, base at ``z = -h/2``, apex at ``z = +h/2``. The side is developed
    flat (exactly, per triangle): texel aspect 1:1, apex without pinch."""
    r, h = _positive("cone radius", radius), _positive("cone height", height)
    slant = float(np.hypot(r, h))
    c, s = _ring(n)
    beta = 2.0 * np.arcsin(r * np.sin(np.pi / n) / slant)  # apex angle of one side triangle
    psi = -0.5 * np.pi - 0.5 * n * beta + beta * np.arange(n + 1)  # developed directions
    base = np.stack([r * c, r * s, np.full(n + 1, -0.5 * h)], 1)
    apex = np.tile([0.0, 0.0, 0.5 * h], (n, 1))  # one per triangle: its own normal
    pos = np.concatenate([base, apex])
    apex_uv = np.array([0.0, 1.0])
    uv = np.concatenate([apex_uv + np.stack([np.cos(psi), np.sin(psi)], 1),
                         np.tile(apex_uv, (n, 1))])
    mid = 2 * np.pi * (np.arange(n) + 0.5) / n
    nrm = np.concatenate([np.stack([h * c, h * s, np.full(n + 1, r)], 1),
                          np.stack([h * np.cos(mid), h * np.sin(mid), np.full(n, r)], 1)]) / slant
    i = np.arange(n)
    side = (pos, uv, np.stack([i, i + 1, n + 1 + i], 1), nrm)  # (B_i, B_i+1, apex_i)
    return _combine([side, _cap(r, -0.5 * h, n, slant)])


def torus_repeats(major_radius: float, minor_radius: float) -> tuple[int, int]:
    """(repeats around the axis, repeats around the tube) minimising the worst texel aspect
    ``(R + r cos phi) k_tube / (r k_axis)`` over the tube angle phi (integers, so the texture
    closes up at the seams)."""
    R, r = major_radius, minor_radius
    best = None
    for k_tube in (1, 2, 3):
        ideal = k_tube * np.sqrt(R * R - r * r) / r
        for k_axis in (max(1, int(ideal)), int(ideal) + 1):
            hi, lo = (R + r) * k_tube / (r * k_axis), (R - r) * k_tube / (r * k_axis)
            worst = max(hi, 1.0 / lo)
            if best is None or worst < best[0] - 1e-9:
                best = (worst, k_axis, k_tube)
    return best[1], best[2]


def torus_mesh(major_radius: float, minor_radius: float, n_major: int, n_minor: int) -> MeshData:
    """Ring torus in the xy-plane around +z (requires major > minor > 0)."""
    R = _positive("torus major_radius", major_radius)
    r = _positive("torus minor_radius", minor_radius)
    if not r < R:
        raise ValueError(f"torus needs minor_radius < major_radius, got {r} >= {R}")
    k_axis, k_tube = torus_repeats(R, r)
    ct, st = _ring(n_major)
    cp, sp = _ring(n_minor)
    rho = R + r * cp[:, None]  # (n_minor+1, 1): distance from the axis
    shape = (n_minor + 1, n_major + 1)  # rows: tube angle phi (v), columns: axis angle (u)
    pos = np.stack([rho * ct, rho * st, np.broadcast_to(r * sp[:, None], shape)], -1)
    nrm = np.stack([cp[:, None] * ct, cp[:, None] * st, np.broadcast_to(sp[:, None], shape)], -1)
    i, j = np.meshgrid(np.arange(n_major + 1), np.arange(n_minor + 1))
    uv = np.stack([k_axis * i / n_major, k_tube * j / n_minor], -1)
    return _combine([(pos.reshape(-1, 3), uv.reshape(-1, 2), _grid_faces(n_major, n_minor),
                      nrm.reshape(-1, 3))])


def primitive_mesh(kind: str, params: dict, segments: tuple[int, ...] = ()) -> MeshData:
    """The mesh of one primitive in its OBJECT frame (metres), per docs/conventions.md.

    cube ``{"extents": [a, b, c]}`` (segments ignored); sphere ``{"radius"}``, segments
    ``(n_lon, n_lat)``; cone / cylinder ``{"radius", "height"}``, segments ``(n,)``; torus
    ``{"major_radius", "minor_radius"}``, segments ``(n_major, n_minor)``.
    """
    if kind == "cube":
        return cube_mesh(params["extents"])
    if kind == "sphere":
        return sphere_mesh(params["radius"], *_segments(kind, segments, 2))
    if kind == "cylinder":
        return cylinder_mesh(params["radius"], params["height"], *_segments(kind, segments, 1))
    if kind == "cone":
        return cone_mesh(params["radius"], params["height"], *_segments(kind, segments, 1))
    if kind == "torus":
        return torus_mesh(params["major_radius"], params["minor_radius"],
                          *_segments(kind, segments, 2))
    raise ValueError(f"unknown primitive kind {kind!r}")


# ----------------------------------------------------------------------------- scene


def transform_mesh(mesh: MeshData, T_world_obj: np.ndarray) -> MeshData:
    """Apply ``T_world_obj`` ((4, 4) float64, rotation + translation; any affine map with
    det > 0 works) to positions and normals (inverse transpose, renormalised). float64 inside."""
    return merge_transformed([mesh], [T_world_obj])


def merge_transformed(meshes: list[MeshData], transforms: list[np.ndarray]) -> MeshData:
    """``merge_meshes([transform_mesh(m, T) for m, T in zip(meshes, transforms)])`` in one
    batched pass (the per-mesh numpy overhead dominates scene building otherwise)."""
    T = np.asarray(transforms, dtype=np.float64).reshape(-1, 4, 4)
    if len(T) != len(meshes):
        raise ValueError(f"{len(meshes)} meshes but {len(T)} transforms")
    A, t = T[:, :3, :3], T[:, :3, 3]
    det = np.linalg.det(A)
    if not np.all(det > 0):
        raise ValueError(f"transforms must have det > 0 (no mirroring), got det={det.min()}")
    merged = merge_meshes(meshes)
    pos = merged.positions.astype(np.float64)
    nrm = merged.normals.astype(np.float64)
    N = np.linalg.inv(A)  # normals: n' = inv(A)^T n (= A n for rotations)
    start = 0
    for k, m in enumerate(meshes):  # a matmul per mesh beats one batched gather + einsum
        sl = slice(start, start + m.num_vertices)
        pos[sl] = pos[sl] @ A[k].T + t[k]
        nrm[sl] = nrm[sl] @ N[k]
        start += m.num_vertices
    nrm /= np.sqrt(np.einsum("vi,vi->v", nrm, nrm))[:, None]
    return _mesh(pos, merged.uv, merged.faces, nrm)


def merge_meshes(meshes: list[MeshData]) -> MeshData:
    """Concatenate meshes (faces re-indexed); the order of vertices and faces is kept."""
    if not meshes:
        return _mesh(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 3)), np.zeros((0, 3)))
    offsets = np.cumsum([0] + [m.num_vertices for m in meshes[:-1]])
    faces = [m.faces + np.uint32(o) for m, o in zip(meshes, offsets, strict=True)]
    return MeshData(np.concatenate([m.positions for m in meshes]),
                    np.concatenate([m.uv for m in meshes]),
                    np.concatenate(faces),
                    np.concatenate([m.normals for m in meshes]))


def box_meshes(extents, T_world_box: np.ndarray, textures, texture_scale: float
               ) -> list[tuple[str, MeshData]]:
    """The 6 inward-facing walls of a box of side lengths ``extents`` (3,) centred at the box
    frame origin, in the WORLD frame, one ``(texture id, mesh)`` per wall. ``textures``: 6 ids
    for the walls -x, +x, -y, +y, -z, +z (box frame). UV = box-frame position along the wall
    / ``texture_scale`` (metres per repeat), so every wall tiles at the same metric scale."""
    scale = _positive("texture_scale", texture_scale)
    if len(textures) != 6:
        raise ValueError(f"a box needs 6 wall textures, got {textures!r}")
    pos, sr, _, _, nrm = _face_quads(extents, inward=True)
    walls = transform_mesh(_mesh(pos.reshape(-1, 3), (sr / scale).reshape(-1, 2),
                                 _QUAD_FACES, nrm.reshape(-1, 3)), T_world_box)
    faces = _QUAD_FACES[:2]
    return [(str(tex), MeshData(walls.positions[4 * k:4 * k + 4], walls.uv[4 * k:4 * k + 4],
                                faces.astype(np.uint32), walls.normals[4 * k:4 * k + 4]))
            for k, tex in enumerate(textures)]


def scene_meshes(scene) -> dict[str, MeshData]:
    """All walls and primitives of ``scene`` in the world frame, merged into one mesh per
    texture id (few draw calls). Keys in first-use order: walls -x .. +z, then primitives.

    Uses only ``scene.box.{extents, T_world_box, textures, texture_scale}``, per item of
    ``scene.primitives`` ``.kind, .params, .segments, .T_world_obj, .texture``, and
    ``scene.lights`` (optional; each mesh's ``light`` is their direct light per vertex).
    """
    box = scene.box
    scene_lights = getattr(scene, "lights", ())
    groups: dict[str, tuple[list[MeshData], list[np.ndarray]]] = {}
    for tex, mesh in box_meshes(box.extents, box.T_world_box, box.textures, box.texture_scale):
        parts = groups.setdefault(tex, ([], []))
        parts[0].append(mesh)
        parts[1].append(_IDENTITY)
    for p in scene.primitives:
        parts = groups.setdefault(str(p.texture), ([], []))
        parts[0].append(primitive_mesh(p.kind, p.params, p.segments))
        parts[1].append(p.T_world_obj)
    out = {}
    for tex, parts in groups.items():
        mesh = merge_transformed(*parts)
        out[tex] = replace(mesh, light=direct_light(mesh.normals, scene_lights))
    return out


def direct_light(normals: np.ndarray, lights: Sequence) -> np.ndarray:
    """``normals (V, 3)`` unit, world frame; ``lights``: items with ``.direction (3,)`` (unit,
    towards the light) and ``.intensity``. Returns ``(V,) float32`` in [0, 1] (1 everywhere
    when there are no lights: unlit)."""
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if not len(lights):
        return np.ones(len(n), np.float32)
    L = np.array([light.direction for light in lights], dtype=np.float64)  # (K, 3)
    w = np.array([light.intensity for light in lights], dtype=np.float64)  # (K,)
    return np.clip(np.maximum(n @ L.T, 0.0) @ w, 0.0, 1.0).astype(np.float32)
