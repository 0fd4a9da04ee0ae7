"""A scene's meshes in the world frame: walls and primitives, merged per texture (pure numpy).

The primitives in their object frames, :class:`MeshData` and the texture mapping rules are in
:mod:`stillbox_gen.world.mesh_primitives`, the choice of builder per kind in
:mod:`stillbox_gen.world.primitives` (both re-exported here: ``from stillbox_gen.world.meshes
import MeshData, primitive_mesh, ...`` keeps working).

Speed without changing a bit: a scene is transformed in one pass over scene-wide float64 arrays
(one cast, one renormalisation, one lighting call; each texture group's mesh is a view of
them) instead of one pass per texture group. What stays per mesh is one float64 BLAS matmul
for positions and one for normals, exactly the products of the straightforward code: rows are
independent, and OpenBLAS accumulates a ``k = 3`` product in the same order whatever the number
of rows or the operand layout (``pos @ A.T`` and ``pos @ ascontiguousarray(A.T)`` agree to the
bit; the latter skips a slow transposed-operand path). tests/gen/test_meshes_fast.py compares
every array of many sampled scenes byte for byte with the code of commit 9dc385b
(tests/gen/meshes_reference.py).
"""

from __future__ import annotations

import numpy as np

from .lighting import direct_light
from .mesh_primitives import (  # noqa: F401  (re-exported: the mesh API lives here too)
    SPHERE_REPEATS,
    WALL_FACES,
    MeshData,
    _face_quads,
    _mesh,
    _positive,
    cone_mesh,
    cube_mesh,
    cylinder_mesh,
    sphere_mesh,
    torus_mesh,
    torus_repeats,
)
from .primitives import primitive_mesh

_IDENTITY = np.eye(4)
_WALL_FACES_IDX = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)  # one wall's 2 triangles
_WALL_FACES_IDX.setflags(write=False)  # shared by every wall


def _world(meshes: list[MeshData], transforms) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions and normals of ``meshes`` concatenated and mapped by their ``(4, 4)``
    transforms (positions ``A p + t``, normals ``inv(A)^T n`` renormalised), float64 inside.
    Returns positions ``(V, 3) float32``, normals ``(V, 3) float32``, per-mesh vertex counts."""
    T = np.asarray(transforms, dtype=np.float64).reshape(-1, 4, 4)
    if len(T) != len(meshes):
        raise ValueError(f"{len(meshes)} meshes but {len(T)} transforms")
    A, t = T[:, :3, :3], T[:, :3, 3]
    det = np.linalg.det(A)
    if not np.all(det > 0):
        raise ValueError(f"transforms must have det > 0 (no mirroring), got det={det.min()}")
    counts = np.array([m.num_vertices for m in meshes], dtype=np.int64)
    if not meshes:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), counts
    p_obj = np.concatenate([m.positions for m in meshes], dtype=np.float64)
    n_obj = np.concatenate([m.normals for m in meshes], dtype=np.float64)
    AT = np.ascontiguousarray(A.transpose(0, 2, 1))
    N = np.linalg.inv(A)  # normals: n' = inv(A)^T n (= A n for rotations)
    pos, nrm = np.empty_like(p_obj), np.empty_like(n_obj)
    start = 0
    for k, c in enumerate(counts.tolist()):  # one (c, 3) @ (3, 3) matmul per mesh and array
        sl = slice(start, start + c)
        np.matmul(p_obj[sl], AT[k], out=pos[sl])
        np.matmul(n_obj[sl], N[k], out=nrm[sl])
        start += c
    # einsum as before: it sums (x² + z²) + y² (SIMD pairs), a plain row sum differs in bits.
    norm = np.sqrt(np.einsum("vi,vi->v", nrm, nrm))
    for j in range(3):  # column by column: numpy is slow on rows of 3 (a loop call per row)
        pos[:, j] += np.repeat(t[:, j], counts)
        nrm[:, j] /= norm
    return pos.astype(np.float32), nrm.astype(np.float32), counts


def _faces(meshes: list[MeshData], offsets: np.ndarray) -> np.ndarray:
    """All faces of ``meshes`` concatenated, mesh k's indices shifted by ``offsets[k]``;
    ``(F, 3) uint32``."""
    if not meshes:
        return np.zeros((0, 3), np.uint32)
    faces = np.concatenate([m.faces for m in meshes], dtype=np.uint32, casting="unsafe")
    nf = [m.num_faces for m in meshes]
    shift = np.repeat(np.asarray(offsets, dtype=np.uint32), nf)
    for j in range(3):
        faces[:, j] += shift
    return faces


def transform_mesh(mesh: MeshData, T_world_obj: np.ndarray) -> MeshData:
    """Apply ``T_world_obj`` ((4, 4) float64, rotation + translation; any affine map with
    det > 0 works) to positions and normals (inverse transpose, renormalised). float64 inside."""
    return merge_transformed([mesh], [T_world_obj])


def merge_transformed(meshes: list[MeshData], transforms: list[np.ndarray]) -> MeshData:
    """``merge_meshes([transform_mesh(m, T) for m, T in zip(meshes, transforms)])`` in one
    batched pass (the per-mesh numpy overhead dominates scene building otherwise)."""
    pos, nrm, counts = _world(meshes, transforms)
    uv = (np.concatenate([m.uv for m in meshes], dtype=np.float32) if meshes
          else np.zeros((0, 2), np.float32))
    return MeshData(pos, uv, _faces(meshes, np.cumsum(counts) - counts), nrm)


def merge_meshes(meshes: list[MeshData]) -> MeshData:
    """Concatenate meshes (faces re-indexed); the order of vertices and faces is kept."""
    if not meshes:
        return _mesh(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 3)), np.zeros((0, 3)))
    offsets = np.cumsum([0] + [m.num_vertices for m in meshes[:-1]])
    return MeshData(np.concatenate([m.positions for m in meshes]),
                    np.concatenate([m.uv for m in meshes]),
                    _faces(meshes, offsets),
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
    quads = MeshData(pos.reshape(-1, 3).astype(np.float32), (sr / scale).reshape(-1, 2)
                     .astype(np.float32), _WALL_FACES_IDX, nrm.reshape(-1, 3).astype(np.float32))
    p, n, _ = _world([quads], [T_world_box])
    return [(str(tex), MeshData(p[4 * k:4 * k + 4], quads.uv[4 * k:4 * k + 4], _WALL_FACES_IDX,
                                n[4 * k:4 * k + 4]))
            for k, tex in enumerate(textures)]


def scene_meshes(scene) -> dict[str, MeshData]:
    """All walls and primitives of ``scene`` in the world frame, merged into one mesh per
    texture id (few draw calls). Keys in first-use order: walls -x .. +z, then primitives.

    Uses only ``scene.box.{extents, T_world_box, textures, texture_scale}``, per item of
    ``scene.primitives`` ``.kind, .params, .segments, .T_world_obj, .texture``, and
    ``scene.lights`` (optional; each mesh's ``light`` is their direct light per vertex).
    The meshes' arrays are views of scene-wide arrays (one per field).
    """
    box = scene.box
    parts: list[tuple[MeshData, np.ndarray]] = [
        (mesh, _IDENTITY)
        for _, mesh in box_meshes(box.extents, box.T_world_box, box.textures, box.texture_scale)]
    keys = [str(t) for t in box.textures]
    for p in scene.primitives:
        parts.append((primitive_mesh(p.kind, p.params, p.segments), p.T_world_obj))
        keys.append(str(p.texture))
    groups: dict[str, list[int]] = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    order = [i for members in groups.values() for i in members]
    meshes = [parts[i][0] for i in order]
    pos, nrm, counts = _world(meshes, [parts[i][1] for i in order])
    uv = np.concatenate([m.uv for m in meshes], dtype=np.float32)
    light = direct_light(nrm, getattr(scene, "lights", ()))
    # Faces index their own group's vertices: offsets restart at every group.
    local, out, v0, f0, k0 = [], {}, 0, 0, 0
    for members in groups.values():
        local.extend(np.cumsum([0] + [parts[i][0].num_vertices for i in members[:-1]]))
    faces = _faces(meshes, np.array(local))
    for key, members in groups.items():
        k1 = k0 + len(members)
        v1 = v0 + int(counts[k0:k1].sum())
        f1 = f0 + sum(m.num_faces for m in meshes[k0:k1])
        out[key] = MeshData(pos[v0:v1], uv[v0:v1], faces[f0:f1], nrm[v0:v1], light[v0:v1])
        v0, f0, k0 = v1, f1, k1
    return out
