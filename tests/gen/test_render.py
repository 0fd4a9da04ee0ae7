"""The render edge: backend choice, camera convention, shading, single-sample edges, texture
orientation, GPU-object bookkeeping across scenes, OSMesa (in a subprocess), the fake."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from stillbox_gen.gl import renderer as render
from stillbox_gen.gl.fake import FakeRenderer, SimpleMesh, pattern_textures, synthetic_meshes
from stillbox_gen.gl.renderer import GLRenderer, RendererUnavailable, select_backend

ROOT = Path(__file__).resolve().parents[2]


def quad(corners, uv, normal) -> SimpleMesh:
    """Two triangles over 4 corners given in order around the quad, wound counter-clockwise
    seen from the side ``normal`` points to (the MeshData contract; back faces are culled)."""
    p = np.asarray(corners, np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]], np.uint32)
    if np.dot(np.cross(p[1] - p[0], p[2] - p[0]), normal) < 0:
        faces = faces[:, ::-1].copy()
    return SimpleMesh(p, np.asarray(uv, np.float32), faces,
                      np.repeat(np.asarray(normal, np.float32)[None], 4, axis=0))


def fronto_quad(z: float, half: float, rot: float = 0.0) -> SimpleMesh:
    """A square facing the camera at depth z (OpenCV frame = world), rotated in-plane by rot.
    uv (0, 1) at the top-left corner (image up = -y)."""
    c, s = np.cos(rot), np.sin(rot)
    pts = [(-half, -half), (half, -half), (half, half), (-half, half)]  # TL, TR, BR, BL
    corners = [(c * x - s * y, s * x + c * y, z) for x, y in pts]
    return quad(corners, [(0, 1), (1, 1), (1, 0), (0, 0)], (0, 0, -1))


def solid(rgb):
    img = np.empty((8, 8, 3), np.uint8)
    img[:] = rgb
    return img


SOLIDS = {"red": solid((255, 0, 0)), "blue": solid((0, 0, 255)), "grey": solid((128, 128, 128))}
K64 = np.array([[32.0, 0, 32], [0, 32.0, 32], [0, 0, 1]])


@pytest.fixture(scope="module")
def flat():
    r = GLRenderer(SOLIDS.__getitem__, shading="flat")
    yield r
    r.close()


# ------------------------------------------------------------------------------ backends


def test_backend_selection_and_env(monkeypatch):
    monkeypatch.delenv("STILLBOX_GL", raising=False)
    assert select_backend("egl") == "egl"
    assert select_backend("auto") in ("egl", "osmesa")
    monkeypatch.setenv("STILLBOX_GL", "bogus")
    with pytest.raises(RendererUnavailable, match="STILLBOX_GL"):
        select_backend("auto")
    with pytest.raises(ValueError):
        select_backend("vulkan")


def test_missing_backends_name_the_packages(monkeypatch):
    monkeypatch.delenv("STILLBOX_GL", raising=False)
    monkeypatch.setattr(render, "EGL_LIBS", ("libEGL-missing.so.1",))
    monkeypatch.setattr(render, "OSMESA_LIBS", ("libOSMesa-missing.so",))
    monkeypatch.setitem(os.environ, "PYOPENGL_PLATFORM", "none")  # as if GL not yet chosen
    with pytest.raises(RendererUnavailable) as e:
        select_backend("auto")
    msg = str(e.value)
    assert "\n" not in msg
    for needle in ("libegl1 libegl-mesa0 libgl1-mesa-dri", "libosmesa6", "STILLBOX_GL"):
        assert needle in msg
    with pytest.raises(RendererUnavailable, match="libegl1") as e:
        select_backend("egl")
    assert "libosmesa6" not in str(e.value)
    with pytest.raises(RendererUnavailable, match="libosmesa6"):
        GLRenderer(SOLIDS.__getitem__, backend="osmesa")


def test_one_platform_per_process(flat, monkeypatch):
    flat.render({"grey": fronto_quad(3, 1)}, np.eye(4), K64, 64, 64)  # OpenGL now imported
    monkeypatch.delenv("STILLBOX_GL", raising=False)
    other = "osmesa" if os.environ["PYOPENGL_PLATFORM"] == "egl" else "egl"
    with pytest.raises(RendererUnavailable, match="one GL platform per process"):
        select_backend(other)


# ------------------------------------------------------------------------------ camera


def test_projection_matches_pyrender_intrinsics_camera(flat):
    flat.render({"grey": fronto_quad(3, 1)}, np.eye(4), K64, 64, 64)
    import pyrender

    K = np.array([[50.0, 0, 40], [0, 55.0, 30], [0, 0, 1]])
    fx, fy, cx, cy = render.pyrender_intrinsics(K)
    assert (cx, cy) == (40.5, 30.5)
    cam = pyrender.IntrinsicsCamera(fx, fy, cx, cy, znear=0.05, zfar=500.0)
    ours = render.gl_projection(fx, fy, cx, cy, 80, 60, 0.05, 500.0)
    np.testing.assert_allclose(ours, cam.get_projection_matrix(80, 60), rtol=0, atol=1e-12)
    T = np.eye(4)
    T[:3, 3] = [1, 2, 3]
    np.testing.assert_array_equal(render.opengl_pose(T)[:3, :3], np.diag([1.0, -1, -1]))


def test_point_lands_on_its_pixel(flat):
    """A tiny quad around camera point p covers exactly the pixel K p says (integer centres,
    y down), off-centre so a flipped axis or half-pixel shift would move it."""
    u0, v0, z = 45, 12, 4.0
    x, y = (u0 - 32) * z / 32, (v0 - 32) * z / 32
    h = 0.2 * z / 32  # 0.4 px wide
    m = quad([(x - h, y - h, z), (x + h, y - h, z), (x + h, y + h, z), (x - h, y + h, z)],
             [(0, 0)] * 4, (0, 0, -1))
    rgb, depth = flat.render({"red": m}, np.eye(4), K64, 64, 64)
    assert list(zip(*np.nonzero(depth), strict=True)) == [(v0, u0)]
    assert tuple(rgb[v0, u0]) == (255, 0, 0)
    assert depth[v0, u0] == pytest.approx(z, rel=1e-6)


# ------------------------------------------------------------------------------ shading


def test_flat_is_exact_texture_colour_and_lit_applies_world_fixed_light():
    """flat = the texture colour exactly; lit = colour x (ambient + (1 - ambient) x light),
    light = the mesh's per-vertex direct light (here 0.2 everywhere, then a ramp)."""
    from stillbox_gen.world.meshes import MeshData
    from stillbox_gen.world.scene_model import Light

    q = fronto_quad(5.0, 4.0)
    const = MeshData(q.positions, q.uv, q.faces, q.normals, np.full(4, 0.2, np.float32))
    out = {}
    for shading in ("flat", "lit"):
        with GLRenderer(SOLIDS.__getitem__, shading=shading, ambient=0.3) as r:
            out[shading] = r.render({"grey": const}, np.eye(4), K64, 64, 64)
    (rgb_f, d_f), (rgb_l, d_l) = out["flat"], out["lit"]
    hit = d_f > 0
    assert hit.mean() > 0.3
    assert np.all(rgb_f[hit] == 128) and np.all(rgb_f[~hit] == 0)
    np.testing.assert_array_equal(d_f, d_l)
    want = 128 * (0.3 + 0.7 * 0.2)  # 56.3
    assert np.abs(rgb_l[hit].astype(float) - want).max() <= 1.0
    # No lights in a mesh (light None) renders the texture colour in lit mode too.
    with GLRenderer(SOLIDS.__getitem__, shading="lit", ambient=0.3) as r:
        rgb_n, _ = r.render({"grey": q}, np.eye(4), K64, 64, 64)
    assert np.all(rgb_n[hit] == 128)
    # A light straight on the surface gives the full colour, one behind it the ambient floor.
    from stillbox_gen.world.lighting import direct_light

    assert direct_light(q.normals, [Light([0, 0, -1.0], 1.0)]).tolist() == [1.0] * 4
    assert direct_light(q.normals, [Light([0, 0, 1.0], 1.0)]).tolist() == [0.0] * 4


def test_lit_colour_of_a_surface_point_does_not_depend_on_the_view():
    """World-fixed Lambertian light: the same wall point has the same colour from two camera
    positions (a headlight would change it), so brightness constancy holds when lit."""
    from stillbox_gen.world.geometry import make_transform, so3_exp
    from stillbox_gen.world.lighting import direct_light
    from stillbox_gen.world.meshes import MeshData
    from stillbox_gen.world.scene_model import Light

    q = fronto_quad(8.0, 20.0)
    light = direct_light(q.normals, [Light(np.array([0.3, -0.2, -1.0]) / np.linalg.norm(
        [0.3, -0.2, -1.0]), 1.0)])
    mesh = {"grey": MeshData(q.positions, q.uv, q.faces, q.normals, light)}
    T2 = make_transform(so3_exp([0.0, 0.3, 0.0]), [1.5, 0.5, 2.0])
    with GLRenderer(SOLIDS.__getitem__, shading="lit", ambient=0.3) as r:
        a, da = r.render(mesh, np.eye(4), K64, 64, 64)
        b, db = r.render(mesh, T2, K64, 64, 64)
    assert (da > 0).all() and (db > 0).all()
    assert a.std() < 1.0 and b.std() < 1.0  # one flat wall, one normal: one colour
    assert abs(float(a.mean()) - float(b.mean())) < 1.0
    assert 128 * 0.3 + 1 < a.mean() < 127  # lit, above the ambient floor, below full colour


# ------------------------------------------------------------------------------ MSAA off


def test_edges_single_sample_colour_and_depth_agree(flat):
    """A rotated red square in front of a blue wall: with one sample per pixel every pixel is
    exactly red at the square's depth or exactly blue at the wall's (MSAA would blend)."""
    meshes = {"red": fronto_quad(2.0, 0.6, rot=0.3), "blue": fronto_quad(10.0, 20.0)}
    rgb, depth = flat.render(meshes, np.eye(4), K64, 64, 64)
    red = np.all(rgb == (255, 0, 0), axis=-1)
    blue = np.all(rgb == (0, 0, 255), axis=-1)
    assert np.all(red | blue), "blended (multisampled) edge colours found"
    assert 200 < red.sum() < 2000
    np.testing.assert_allclose(depth[red], 2.0, rtol=1e-6)
    np.testing.assert_allclose(depth[blue], 10.0, rtol=1e-6)


# ------------------------------------------------------------------------------ textures


def test_texture_not_mirrored(flat):
    """Quadrants TL red, TR green, BL blue, BR white of the texture image appear in the same
    places on screen for a quad facing the camera with uv (0, 1) at its top-left corner."""
    img = np.zeros((64, 64, 3), np.uint8)
    img[:32, :32] = (255, 0, 0)
    img[:32, 32:] = (0, 255, 0)
    img[32:, :32] = (0, 0, 255)
    img[32:, 32:] = (255, 255, 255)
    with GLRenderer({"q": img}.__getitem__) as r:
        rgb, _ = r.render({"q": fronto_quad(2.0, 1.5)}, np.eye(4), K64, 64, 64)
    assert tuple(rgb[16, 16]) == (255, 0, 0)
    assert tuple(rgb[16, 48]) == (0, 255, 0)
    assert tuple(rgb[48, 16]) == (0, 0, 255)
    assert tuple(rgb[48, 48]) == (255, 255, 255)


def test_texture_repeat_wrap():
    img = np.zeros((16, 16, 3), np.uint8)
    img[:, :8] = (255, 0, 0)
    img[:, 8:] = (0, 255, 0)
    m = fronto_quad(2.0, 1.5)
    m = SimpleMesh(m.positions, m.uv * np.float32(2.0), m.faces, m.normals)  # u in [0, 2]
    with GLRenderer({"s": img}.__getitem__) as r:
        rgb, _ = r.render({"s": m}, np.eye(4), K64, 64, 64)
    row = rgb[32, 10:54, 0] > 128  # red along the row: red, green, red, green
    assert np.count_nonzero(np.diff(row.astype(int))) == 3


# ------------------------------------------------------------------------------ caching


def test_scene_cache_and_no_gl_object_leak():
    tex = pattern_textures(32)
    K = np.array([[16.0, 0, 16], [0, 16.0, 16], [0, 0, 1]])
    with GLRenderer(tex, max_textures=8) as r:
        counts = []
        for i in range(24):
            meshes = synthetic_meshes(np.random.default_rng(i), num_primitives=3, num_textures=4)
            meshes = {f"s{i}:{k}": v for k, v in meshes.items()}  # new texture ids each scene
            for _ in range(2):
                r.render(meshes, np.eye(4), K, 32, 32)
            if i in (8, 23):
                counts.append(r.stats())
        a, b = counts
        assert a == b, (a, b)
        assert b["cached_textures"] == 8 and b["textures"] == 8
        assert b["vertex_arrays"] == b["scene_draws"] + 1  # + the program's dummy VAO
        assert b["buffers"] == 2 * b["scene_draws"] and b["programs"] == 1


def test_scene_change_in_same_dict_is_detected(flat):
    meshes = {"red": fronto_quad(2.0, 1.0)}
    _, d1 = flat.render(meshes, np.eye(4), K64, 64, 64)
    meshes["red"] = fronto_quad(3.0, 1.0)  # same dict object, new value
    _, d2 = flat.render(meshes, np.eye(4), K64, 64, 64)
    assert d1.max() == pytest.approx(2.0) and d2.max() == pytest.approx(3.0)


def test_render_sequence_equals_frames_and_resolutions_share_scene(flat):
    meshes = {"red": fronto_quad(2.0, 0.6, rot=0.2), "blue": fronto_quad(8.0, 20.0)}
    poses = np.repeat(np.eye(4)[None], 3, axis=0)
    poses[:, 0, 3] = [0.0, 0.1, 0.2]
    rgb, depth = flat.render_sequence(meshes, poses, K64, 64, 64)
    assert rgb.shape == (3, 64, 64, 3) and depth.shape == (3, 64, 64) and depth.dtype == np.float32
    for i, T in enumerate(poses):
        r1, d1 = flat.render(meshes, T, K64, 64, 64)
        np.testing.assert_array_equal(r1, rgb[i])
        np.testing.assert_array_equal(d1, depth[i])
    K32 = np.array([[16.0, 0, 16], [0, 16.0, 16], [0, 0, 1]])
    _, d32 = flat.render(meshes, poses[0], K32, 32, 32)
    assert d32.shape == (32, 32) and d32.max() == pytest.approx(8.0)


def test_nothing_hit_is_zero(flat):
    rgb, depth = flat.render({"red": fronto_quad(2.0, 0.3)}, np.eye(4), K64, 64, 64)
    assert depth.dtype == np.float32 and rgb.dtype == np.uint8
    assert np.all(depth[0] == 0) and np.all(rgb[0] == 0) and depth[32, 32] > 0


# ------------------------------------------------------------------------------ OSMesa


OSMESA_SCRIPT = """
import json, resource, sys
import numpy as np
from stillbox_gen.gl.renderer import GLRenderer
from stillbox_gen.gl.fake import pattern_textures, synthetic_meshes

def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20

meshes = synthetic_meshes(np.random.default_rng(1), num_primitives=8)
K = np.array([[32.0, 0, 32], [0, 32.0, 32], [0, 0, 1]])
r = GLRenderer(pattern_textures(64), backend="osmesa")
rss = []
for i in range(200):
    T = np.eye(4)
    T[2, 3] = 0.005 * i
    rgb, depth = r.render(meshes, T, K, 64, 64)
    if i in (20, 199):
        rss.append(rss_mb())
T = np.eye(4)
rgb, depth = r.render(meshes, T, K, 64, 64)
np.save(sys.argv[1], depth)
np.save(sys.argv[2], rgb)
print(json.dumps({"backend": r.backend, "rss": rss}))
r.close()
"""


def test_osmesa_renders_like_egl_and_memory_stays_flat(tmp_path):
    env = dict(os.environ, PYOPENGL_PLATFORM="osmesa", STILLBOX_GL="osmesa",
               PYTHONPATH=str(ROOT))
    d_path, c_path = tmp_path / "d.npy", tmp_path / "c.npy"
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(OSMESA_SCRIPT), str(d_path), str(c_path)],
        env=env, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    assert info["backend"] == "osmesa"
    grow = info["rss"][1] - info["rss"][0]
    assert grow < 8.0, f"RSS grew {grow:.1f} MB over 180 OSMesa frames"

    meshes = synthetic_meshes(np.random.default_rng(1), num_primitives=8)
    with GLRenderer(pattern_textures(64)) as r:
        rgb, depth = r.render(meshes, np.eye(4), K64, 64, 64)
    d_os, c_os = np.load(d_path), np.load(c_path)
    rel = np.abs(d_os - depth) / np.maximum(depth, 1e-6)
    assert np.mean(rel < 1e-5) > 0.99
    assert np.mean(np.abs(c_os.astype(int) - rgb).max(-1) <= 2) > 0.99


# ------------------------------------------------------------------------------ fake


def test_fake_renderer_is_deterministic_and_shaped():
    f = FakeRenderer()
    T = np.eye(4)
    a = f.render({}, T, K64, 48, 32)
    b = f.render({}, T, K64, 48, 32)
    T2 = T.copy()
    T2[0, 3] = 0.1
    c = f.render({}, T2, K64, 48, 32)
    assert a[0].shape == (32, 48, 3) and a[0].dtype == np.uint8
    assert a[1].shape == (32, 48) and a[1].dtype == np.float32
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(a[0], c[0])
    f.close()
    assert f.closed


def test_render_module_imports_no_opengl():
    code = ("import sys, stillbox_gen.gl.renderer, stillbox_gen.gl.fake; "
            "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('OpenGL', 'pyrender'))))")
    out = subprocess.run([sys.executable, "-c", "import json; " + code],
                         env=dict(os.environ, PYTHONPATH=str(ROOT)),
                         capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == []
