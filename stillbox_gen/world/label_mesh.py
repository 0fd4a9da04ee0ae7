"""Instance ids of a scene's surfaces and the one mesh the renderer's id/normal pass draws.

Ids (docs/format.md, "Extra outputs"): 0 = the six walls, ``i + 1`` = ``scene.primitives[i]``
(the order of the scene description in ``metadata.json``), :data:`NO_HIT` where a pixel sees
nothing (never inside the closed box). Pure numpy, built from the same
``texture id -> MeshData`` dict the RGB/depth pass draws (:func:`meshes.scene_meshes`: groups
by texture id in first-use order, walls -x .. +z then primitives, members in order), so the
two passes rasterise the same triangles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WALLS = 0
NO_HIT = 65535  # uint16: at most 65534 primitives (config caps a scene at 10 000)
_VERTICES: dict[tuple, int] = {}  # (kind, segments) -> vertex count: the size does not matter


@dataclass(frozen=True, eq=False)
class InstanceMesh:
    """positions ``(V, 3) float32`` world metres; normals ``(V, 3) float32`` world frame, unit
    (outward for primitives, into the box for walls); ids ``(V,) float32`` instance id of each
    vertex (integers, exact in float32; a vertex belongs to one surface); faces ``(F, 3)
    uint32``, counter-clockwise seen from the front as in ``MeshData``."""

    positions: np.ndarray
    normals: np.ndarray
    ids: np.ndarray
    faces: np.ndarray


def _vertex_count(p) -> int:
    key = (p.kind, tuple(p.segments))
    if key not in _VERTICES:
        from .primitives import primitive_mesh

        _VERTICES[key] = primitive_mesh(p.kind, p.params, p.segments).num_vertices
    return _VERTICES[key]


def instance_mesh(scene, meshes: dict) -> InstanceMesh:
    """The scene's meshes (``scene_meshes(scene)``, or a dict built the same way) merged into
    one :class:`InstanceMesh` with each vertex's instance id. ValueError if ``meshes`` does not
    follow ``scene_meshes``' vertex order."""
    keys = [str(t) for t in scene.box.textures] + [str(p.texture) for p in scene.primitives]
    ids = [WALLS] * 6 + list(range(1, len(scene.primitives) + 1))
    counts = [4] * 6 + [_vertex_count(p) for p in scene.primitives]
    groups: dict[str, list[int]] = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    if list(groups) != list(meshes):
        raise ValueError(f"meshes keys {list(meshes)} are not the scene's {list(groups)}")
    pos, nrm, vid, faces, v0 = [], [], [], [], 0
    for key, members in groups.items():
        m = meshes[key]
        n = sum(counts[i] for i in members)
        if n != m.num_vertices:
            raise ValueError(f"texture group {key!r}: {m.num_vertices} vertices, the scene's "
                             f"members have {n}")
        pos.append(m.positions)
        nrm.append(m.normals)
        vid.append(np.repeat(np.array([ids[i] for i in members], np.float32),
                             [counts[i] for i in members]))
        faces.append(np.asarray(m.faces, np.uint32) + np.uint32(v0))
        v0 += n
    return InstanceMesh(np.concatenate(pos).astype(np.float32, copy=False),
                        np.concatenate(nrm).astype(np.float32, copy=False),
                        np.concatenate(vid), np.concatenate(faces))
