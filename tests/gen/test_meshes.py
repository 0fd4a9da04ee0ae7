"""UV-mapped meshes: exact geometry, closed and outward-wound, seams, no mirroring, no smear."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from stillbox_gen.world.geometry import make_transform, random_rotation
from stillbox_gen.world.meshes import (
    MeshData,
    box_meshes,
    merge_meshes,
    primitive_mesh,
    scene_meshes,
    torus_repeats,
    transform_mesh,
)

PRIMS = {
    "cube": ({"extents": [1.0, 2.0, 3.5]}, ()),
    "sphere": ({"radius": 2.0}, (48, 24)),
    "cylinder": ({"radius": 0.7, "height": 2.5}, (48,)),
    "cone": ({"radius": 1.5, "height": 1.0}, (48,)),
    "torus": ({"major_radius": 2.0, "minor_radius": 1.0}, (48, 24)),  # fattest scene ratio
}
VOLUMES = {
    "cube": 1.0 * 2.0 * 3.5,
    "sphere": 4 / 3 * math.pi * 2.0**3,
    "cylinder": math.pi * 0.7**2 * 2.5,
    "cone": math.pi * 1.5**2 * 1.0 / 3,
    "torus": 2 * math.pi**2 * 2.0 * 1.0**2,
}


def tri_data(m: MeshData):
    """Per triangle: geometric normal (unnormalised), UV signed area, texel aspect, u span."""
    P, F, UV = m.positions.astype(np.float64), m.faces.astype(np.int64), m.uv.astype(np.float64)
    e1, e2 = P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]]
    d1, d2 = UV[F[:, 1]] - UV[F[:, 0]], UV[F[:, 2]] - UV[F[:, 0]]
    uv_area = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    # Jacobian d(position)/d(uv): its singular values are metres per texture unit along the
    # two principal directions; their ratio is the texel aspect (1 = square texels).
    J = np.stack([e1, e2], -1) @ np.linalg.inv(np.stack([d1, d2], -1))
    sv = np.linalg.svd(J, compute_uv=False)
    u = UV[F][:, :, 0]
    return np.cross(e1, e2), uv_area, sv[:, 0] / sv[:, 1], u.max(1) - u.min(1)


def exact_merge(m: MeshData) -> trimesh.Trimesh:
    """Merge vertices with bit-identical positions only: seam duplicates must coincide exactly,
    or a ray caster / rasteriser could slip through the crack between them."""
    _, inverse = np.unique(m.positions, axis=0, return_inverse=True)
    faces = inverse.reshape(-1)[m.faces.astype(np.int64)]
    return trimesh.Trimesh(m.positions[np.unique(inverse.reshape(-1), return_index=True)[1]]
                           .astype(np.float64), faces, process=False)


def check_orientation(m: MeshData, min_area: float = 1e-6):
    fn, uv_area, aspect, _ = tri_data(m)
    area = 0.5 * np.linalg.norm(fn, axis=1)
    assert area.min() > min_area, "degenerate triangle"
    assert np.allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-5)
    # Winding agrees with the stated normals: counter-clockwise seen from the normal's side.
    vn = m.normals[m.faces].astype(np.float64).sum(axis=1)
    assert np.all(np.einsum("ij,ij->i", fn, vn) > 0), "face winding disagrees with normals"
    # Not mirrored: counter-clockwise on the surface is counter-clockwise in texture space.
    assert np.all(uv_area > 0), "mirrored (or wrap-around) texture triangle"
    return aspect


@pytest.mark.parametrize("kind", list(PRIMS))
def test_primitive_closed_outward_unmirrored(kind):
    params, seg = PRIMS[kind]
    m = primitive_mesh(kind, params, seg)
    assert m.positions.dtype == np.float32 and m.uv.dtype == np.float32
    assert m.faces.dtype == np.uint32 and m.normals.dtype == np.float32
    aspect = check_orientation(m)
    assert aspect.max() < 2.05, f"{kind}: texel aspect {aspect.max():.2f}"
    # Closed once seam duplicates are merged by position; volume positive (outward winding)
    # and within the tessellation error of the analytic volume.
    tm = exact_merge(m)
    assert tm.is_watertight and tm.is_winding_consistent
    exact = VOLUMES[kind]
    tol = 1e-9 if kind == "cube" else 0.02
    assert tm.volume > 0 and abs(tm.volume - exact) / exact < tol
    assert tm.volume <= exact * (1 + 1e-9)  # vertices on the surface: inscribed polyhedron


def test_known_geometry():
    p = primitive_mesh("sphere", {"radius": 2.5}, (32, 16)).positions.astype(np.float64)
    assert np.allclose(np.linalg.norm(p, axis=1), 2.5, rtol=1e-6)
    assert np.isclose(p[:, 2].max(), 2.5) and np.isclose(p[:, 2].min(), -2.5)

    R, r = 3.0, 0.8
    p = primitive_mesh("torus", {"major_radius": R, "minor_radius": r}, (40, 20)).positions
    p = p.astype(np.float64)
    core = np.hypot(p[:, 0], p[:, 1]) - R  # distance to the core circle in the radial plane
    assert np.allclose(np.hypot(core, p[:, 2]), r, atol=1e-5)
    assert np.isclose(np.hypot(p[:, 0], p[:, 1]).max(), R + r, atol=1e-5)

    h, rad = 2.0, 0.5
    for kind in ("cone", "cylinder"):
        p = primitive_mesh(kind, {"radius": rad, "height": h}, (24,)).positions.astype(float)
        assert np.isclose(p[:, 2].min(), -h / 2) and np.isclose(p[:, 2].max(), h / 2)
        rho = np.hypot(p[:, 0], p[:, 1])
        base = np.isclose(p[:, 2], -h / 2)
        assert np.allclose(rho[base & (rho > 1e-9)], rad)  # base ring (centre vertex aside)
    cone = primitive_mesh("cone", {"radius": rad, "height": h}, (24,)).positions
    top = cone[np.isclose(cone[:, 2], h / 2)]
    assert np.allclose(top, [0, 0, h / 2])  # the apex, on the +z axis

    p = primitive_mesh("cube", {"extents": [1, 2, 3]}).positions
    assert np.allclose(p.max(0), [0.5, 1, 1.5]) and np.allclose(p.min(0), [-0.5, -1, -1.5])


@pytest.mark.parametrize("kind", ["sphere", "cylinder", "torus"])
def test_seams_no_wraparound(kind):
    """u is continuous within every triangle: a triangle spans at most one segment's share of
    the repeats (a wrap-around seam triangle would span almost a whole repeat, backwards)."""
    params, seg = PRIMS[kind]
    m = primitive_mesh(kind, params, seg)
    _, _, _, span = tri_data(m)
    assert span.max() < 0.5
    if kind == "torus":
        k_axis, _ = torus_repeats(2.0, 1.0)
        assert np.isclose(m.uv[:, 0].max(), k_axis)  # u runs 0..k continuously to the seam


def test_sphere_texel_aspect_everywhere_including_poles():
    m = primitive_mesh("sphere", {"radius": 1.0}, (64, 32))
    _, _, aspect, _ = tri_data(m)
    assert aspect.max() < 1.5  # planar polar caps: no pinch at the poles


@pytest.mark.parametrize("ratio", [0.15, 0.3, 0.5])
def test_torus_aspect_over_scene_ratios(ratio):
    m = primitive_mesh("torus", {"major_radius": 1.0, "minor_radius": ratio}, (64, 32))
    aspect = check_orientation(m, min_area=1e-8)
    assert aspect.max() < 2.0


@pytest.mark.parametrize("hr", [0.25, 1.0, 4.0])
def test_revolved_aspect_over_shapes(hr):
    for kind in ("cone", "cylinder"):
        m = primitive_mesh(kind, {"radius": 1.0, "height": 2.0 * hr}, (32,))
        assert check_orientation(m).max() < 1.05


def test_box_walls_inward_metric_uv():
    T = make_transform(random_rotation(np.random.default_rng(3)), [1.0, -2.0, 0.5])
    ext = np.array([20.0, 30.0, 45.0])
    ids = [f"w{i}" for i in range(6)]
    walls = box_meshes(ext, T, ids, 8.0)
    assert [t for t, _ in walls] == ids
    centre = T[:3, 3]
    for (_, m), axis, sign in zip(walls, [0, 0, 1, 1, 2, 2], [-1, 1] * 3, strict=True):
        aspect = check_orientation(m)  # seen from the inside (normals point inward)
        assert np.allclose(aspect, 1.0, atol=1e-4)
        # Normals point from the wall towards the box centre.
        to_centre = centre - m.positions.astype(np.float64)
        assert np.all(np.einsum("ij,ij->i", to_centre, m.normals) > 0)
        # Wall plane in the box frame, and 1 texture repeat = 8 m.
        p_box = (m.positions.astype(np.float64) - centre) @ T[:3, :3]
        assert np.allclose(p_box[:, axis], sign * ext[axis] / 2, atol=1e-4)
        J_scale = np.linalg.norm(p_box[1] - p_box[0]) / np.linalg.norm(m.uv[1] - m.uv[0])
        assert np.isclose(J_scale, 8.0, rtol=1e-5)
    # The six walls enclose the box: merged they are closed with inward normals.
    merged = merge_meshes([m for _, m in walls])
    tm = exact_merge(merged)
    assert tm.is_watertight and np.isclose(tm.volume, -ext.prod(), rtol=1e-5)


def test_transform_and_merge():
    rng = np.random.default_rng(0)
    T = make_transform(random_rotation(rng), rng.normal(size=3))
    m = primitive_mesh("torus", {"major_radius": 1.0, "minor_radius": 0.3}, (16, 8))
    w = transform_mesh(m, T)
    assert np.allclose(w.positions, m.positions @ T[:3, :3].T + T[:3, 3], atol=1e-5)
    assert np.allclose(w.normals, m.normals @ T[:3, :3].T, atol=1e-5)
    check_orientation(w)
    c = primitive_mesh("cube", {"extents": [1, 1, 1]})
    both = merge_meshes([w, c])
    assert both.num_vertices == w.num_vertices + c.num_vertices
    assert np.array_equal(both.faces[w.num_faces:], c.faces + w.num_vertices)
    assert merge_meshes([]).num_faces == 0
    with pytest.raises(ValueError):
        transform_mesh(m, np.diag([1.0, 1.0, -1.0, 1.0]))  # a mirror would flip the winding


def test_bad_parameters():
    with pytest.raises(ValueError):
        primitive_mesh("torus", {"major_radius": 1.0, "minor_radius": 1.2}, (8, 8))
    with pytest.raises(ValueError):
        primitive_mesh("sphere", {"radius": -1.0}, (8, 8))
    with pytest.raises(ValueError):
        primitive_mesh("sphere", {"radius": 1.0}, (8,))
    with pytest.raises(ValueError):
        primitive_mesh("pyramid", {}, ())


def fake_scene(n: int = 25, seed: int = 0):
    """Stand-in with the attributes scene_meshes reads (not stillbox_gen.world.scene)."""
    rng = np.random.default_rng(seed)
    kinds = ["cube", "sphere", "cone", "torus", "cylinder"]
    prims = []
    for i in range(n):
        kind = kinds[i % 5]
        params, seg = PRIMS[kind]
        # Centres 6-11 m from the origin, bounding radii <= 2.5 m: the origin is outside them.
        d = rng.normal(size=3)
        T = make_transform(random_rotation(rng), d / np.linalg.norm(d) * rng.uniform(6, 11))
        prims.append(SimpleNamespace(kind=kind, params=params, segments=seg, T_world_obj=T,
                                     texture=f"proc:noise:{i % 4}"))
    box = SimpleNamespace(extents=np.array([30.0, 25.0, 40.0]), T_world_box=np.eye(4),
                          textures=("photo:a", "photo:b", "photo:a", "proc:noise:0",
                                    "photo:c", "photo:c"), texture_scale=8.0)
    return SimpleNamespace(box=box, primitives=tuple(prims))


def test_scene_meshes_grouped_deterministic():
    scene = fake_scene()
    meshes = scene_meshes(scene)
    # One mesh per texture id, walls first, in first-use order.
    assert list(meshes) == ["photo:a", "photo:b", "proc:noise:0", "photo:c", "proc:noise:1",
                            "proc:noise:2", "proc:noise:3"]
    parts = [primitive_mesh(p.kind, p.params, p.segments) for p in scene.primitives]
    assert sum(m.num_faces for m in meshes.values()) == 12 + sum(m.num_faces for m in parts)
    for m in meshes.values():
        check_orientation(m, min_area=1e-8)
        assert m.faces.max() < m.num_vertices
    again = scene_meshes(scene)
    for k in meshes:
        for f in ("positions", "uv", "faces", "normals"):
            assert np.array_equal(getattr(meshes[k], f), getattr(again[k], f))
    # speed (< 100 ms per scene, ~5 ms measured) is a benchmark: bench/bench_scene_prep.py


def test_scene_seen_from_inside_is_all_front_faces():
    """Rays from a point inside the box but outside every primitive hit the scene everywhere
    (closed box) and always hit a front face (winding as stated), as a ray-cast oracle does."""
    meshes = scene_meshes(fake_scene())
    m = merge_meshes(list(meshes.values()))
    tm = trimesh.Trimesh(m.positions.astype(np.float64), m.faces.astype(np.int64), process=False)
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(3000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    tri = tm.ray.intersects_first(np.zeros((len(dirs), 3)), dirs)
    assert np.all(tri >= 0), "a ray escaped the box"
    assert np.all(np.einsum("ij,ij->i", tm.face_normals[tri], dirs) < 0), "hit a back face"
