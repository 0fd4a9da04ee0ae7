"""GL-free stand-ins for the render edge: a fake renderer and synthetic test scenes.

Nothing here imports OpenGL. :class:`FakeRenderer` implements the
:class:`stillbox_gen.gl.renderer.Renderer` protocol for pipeline tests. :func:`synthetic_meshes`
builds a Still Box-like scene (inward-facing box walls + textured primitives, merged into one
mesh per texture id, world frame, metres) with the same fields as
``stillbox_gen.world.meshes.MeshData``, independently of ``stillbox_gen.world.meshes`` so
that render tests do not depend on the mesh builder: each kind's shape is its record's
``fake_shape`` (``stillbox_gen.world.primitives``, built with trimesh's own primitives).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SimpleMesh:
    """Stand-in with the fields of ``stillbox_gen.world.meshes.MeshData``.

    positions: ``(V, 3) float32`` world frame, metres. uv: ``(V, 2) float32`` (u right, v up,
    REPEAT wrap). faces: ``(F, 3) uint32`` counter-clockwise seen from outside.
    normals: ``(V, 3) float32`` unit, outward (walls: into the box).
    """

    positions: np.ndarray
    uv: np.ndarray
    faces: np.ndarray
    normals: np.ndarray


class FakeRenderer:
    """Cheap deterministic renderer without GL, for pipeline tests.

    rgb is a constant colour derived from a hash of (pose, K, size) with a horizontal ramp so
    images differ per frame; depth is a fronto-parallel plane at ``depth`` metres.
    """

    def __init__(self, depth: float = 5.0):
        self.depth = float(depth)
        self.calls = 0
        self.closed = False

    def render(self, meshes, T_world_cam, K, width, height):
        self.calls += 1
        h = hashlib.sha256(np.ascontiguousarray(T_world_cam, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(K, dtype=np.float64).tobytes())
        h.update(f"{width}x{height}".encode())
        base = np.frombuffer(h.digest()[:3], dtype=np.uint8).astype(np.int32)
        ramp = (np.arange(width, dtype=np.int32) * 255 // max(width - 1, 1))[None, :, None]
        rgb = ((base[None, None, :] + ramp) % 256).astype(np.uint8)
        rgb = np.ascontiguousarray(np.broadcast_to(rgb, (height, width, 3)))
        depth = np.full((height, width), self.depth, dtype=np.float32)
        return rgb, depth

    def render_sequence(self, meshes, poses, K, width, height):
        out = [self.render(meshes, T, K, width, height) for T in poses]
        return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])

    def render_labels(self, mesh, poses, K, width, height):
        """Matches the fronto-parallel plane of :meth:`render`: every normal ``(0, 0, -1)``
        (towards the camera), every id 0 (a wall)."""
        n = len(poses)
        normals = np.zeros((n, height, width, 3), np.float32)
        normals[..., 2] = -1.0
        return normals, np.zeros((n, height, width), np.uint16)

    def describe(self) -> dict[str, str]:
        """Like ``PyrenderRenderer.describe``: no GL at all."""
        return {"backend": "fake", "vendor": "stillbox", "renderer": "FakeRenderer",
                "version": "-"}

    def close(self):
        self.closed = True


# ---------------------------------------------------------------------------------------------
# Synthetic scenes
# ---------------------------------------------------------------------------------------------


def _box_walls(extents: np.ndarray, texture_scale: float) -> SimpleMesh:
    """Inward-facing axis-aligned box centred at the origin (6 quads, 12 triangles)."""
    hx, hy, hz = np.asarray(extents, dtype=np.float64) / 2
    pos, uv, nrm, faces = [], [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            a, b = [i for i in range(3) if i != axis]
            h = np.array([hx, hy, hz])
            corners = []
            for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis] = sign * h[axis]
                p[a] = sa * h[a]
                p[b] = sb * h[b]
                corners.append(p)
            corners = np.array(corners)
            n = np.zeros(3)
            n[axis] = -sign  # into the box
            base = len(pos) * 4
            # orient so the triangle normal points into the box (CCW seen from inside)
            tri = np.array([[0, 1, 2], [0, 2, 3]])
            e = np.cross(corners[1] - corners[0], corners[2] - corners[0])
            if np.dot(e, n) < 0:
                tri = tri[:, ::-1]
            faces.append(tri + base)
            pos.append(corners)
            uv.append(np.stack([corners[:, a], corners[:, b]], axis=1) / texture_scale)
            nrm.append(np.repeat(n[None], 4, axis=0))
    return SimpleMesh(
        np.concatenate(pos).astype(np.float32),
        np.concatenate(uv).astype(np.float32),
        np.concatenate(faces).astype(np.uint32),
        np.concatenate(nrm).astype(np.float32),
    )


def _primitive(kind: str, size: float, rng: np.random.Generator):
    """The kind's independent trimesh shape (``PrimitiveKind.fake_shape``), about ``size`` m."""
    from ..world.primitives import KINDS

    return KINDS[kind].fake_shape(size, rng)


def _mesh_from_trimesh(m, uv_scale: float) -> SimpleMesh:
    """Unshared vertices per face corner (flat normals, no UV seams): simple and exact."""
    tri = m.vertices[m.faces].reshape(-1, 3)
    fn = np.repeat(m.face_normals, 3, axis=0)
    # Triplanar-style UVs: project each face on the plane most orthogonal to its normal.
    dom = np.argmax(np.abs(fn), axis=1)
    ua = np.where(dom == 0, 1, 0)
    va = np.where(dom == 2, 1, 2)
    idx = np.arange(len(tri))
    uv = np.stack([tri[idx, ua], tri[idx, va]], axis=1) / uv_scale
    faces = np.arange(len(tri), dtype=np.uint32).reshape(-1, 3)
    return SimpleMesh(tri.astype(np.float32), uv.astype(np.float32), faces, fn.astype(np.float32))


def _merge(parts: list[SimpleMesh]) -> SimpleMesh:
    offs = np.cumsum([0] + [len(p.positions) for p in parts[:-1]])
    return SimpleMesh(
        np.concatenate([p.positions for p in parts]),
        np.concatenate([p.uv for p in parts]),
        np.concatenate([p.faces + np.uint32(o) for p, o in zip(parts, offs, strict=True)]),
        np.concatenate([p.normals for p in parts]),
    )


def synthetic_meshes(
    rng: np.random.Generator,
    num_primitives: int = 20,
    num_textures: int = 6,
    box_extents: tuple[float, float, float] = (30.0, 24.0, 40.0),
    clearance: float = 1.0,
) -> dict[str, SimpleMesh]:
    """A Still Box-like scene around the origin: ``{texture_id: mesh}``, world frame, metres.

    Primitives (the kinds of ``world.primitives.KINDS`` with a ``fake_shape``, in turn: cube,
    sphere, cone, torus; size 0.5-6 m) are placed mostly in front of the camera (+z), at least
    ``clearance`` metres from the origin, randomly rotated, inside the box.
    Texture ids are ``"test:<k>"``; walls use ``test:0`` .. ``test:2``.
    """
    ext = np.asarray(box_extents, dtype=np.float64)
    groups: dict[str, list[SimpleMesh]] = {}
    walls = _box_walls(ext, texture_scale=8.0)
    for k in range(3):  # split the 6 walls over three texture ids (4 vertices, 2 faces each)
        sel = slice(8 * k, 8 * (k + 1))
        fsel = walls.faces[4 * k : 4 * (k + 1)] - np.uint32(8 * k)
        groups.setdefault(f"test:{k % num_textures}", []).append(
            SimpleMesh(walls.positions[sel], walls.uv[sel], fsel, walls.normals[sel])
        )
    from ..world.primitives import KINDS

    kinds = [name for name, rec in KINDS.items() if rec.fake_shape is not None]
    for i in range(num_primitives):
        kind = kinds[i % len(kinds)]
        size = float(np.exp(rng.uniform(np.log(0.5), np.log(6.0))))
        m = _primitive(kind, size, rng)
        m.apply_transform(_pose(rng, ext, size, clearance))
        tid = f"test:{int(rng.integers(num_textures))}"
        groups.setdefault(tid, []).append(_mesh_from_trimesh(m, uv_scale=max(size / 2, 0.25)))
    return {k: _merge(v) for k, v in sorted(groups.items())}


def _pose(rng, ext, size, clearance):
    from ..world.geometry import random_rotation

    T = np.eye(4)
    T[:3, :3] = random_rotation(rng)
    half = ext / 2 - size
    for _ in range(1000):
        c = rng.uniform(-half, half)
        if rng.uniform() < 0.75:
            c[2] = abs(c[2])
        if np.linalg.norm(c) > clearance + size:
            break
    T[:3, 3] = c
    return T


def pattern_textures(size: int = 64, seed: int = 0):
    """A texture lookup ``texture_id -> (size, size, 3) uint8`` of distinct random patterns
    (smooth blobs + a checker), deterministic per id, cached."""
    cache: dict[str, np.ndarray] = {}

    def lookup(texture_id: str) -> np.ndarray:
        if texture_id not in cache:
            digest = hashlib.sha256(f"{seed}:{texture_id}".encode()).digest()
            r = np.random.default_rng(np.frombuffer(digest[:8], dtype=np.uint64))
            yy, xx = np.mgrid[0:size, 0:size] / size
            img = np.zeros((size, size, 3))
            for c in range(3):
                fx, fy = r.integers(1, 4, size=2)
                ph = r.uniform(0, 2 * np.pi, size=2)
                img[..., c] = 0.5 + 0.25 * np.sin(2 * np.pi * fx * xx + ph[0]) + 0.25 * np.cos(
                    2 * np.pi * fy * yy + ph[1]
                )
            check = ((np.floor(xx * 8) + np.floor(yy * 8)) % 2)[..., None]
            img = 0.7 * img + 0.3 * check * r.uniform(0.3, 1.0, size=3)
            cache[texture_id] = np.clip(img * 255, 0, 255).astype(np.uint8)
        return cache[texture_id]

    return lookup
