"""``--outputs flow,normals,instances``: each extra output against an independent computation,
the same bytes whatever the worker count or a kill -9 and resume, and nothing of it (files,
metadata keys, config key, format version) when the option is off.

- flow: against a second implementation of the reprojection here (homogeneous 4x4 matrices,
  ``np.linalg.solve`` instead of the module's rigid inverse) from the STORED depth, poses and
  K, and against the rendered depth of frame k+1 (where the flow lands, frame k+1's depth is
  the moved point's z, away from occlusions);
- normals and ids: against the trimesh/embree ray caster of tests/gen/test_depth_raycast.py
  on a sampled scene of cubes in the box, exact on flat faces away from edges.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import signal
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from fixtures import generate  # noqa: E402

from stillbox_gen.dataset.index import Dataset, DatasetError, open_resolution_root  # noqa: E402

OUTPUTS = ["--outputs", "flow,normals,instances"]
# 6 scenes split 3 / 2 / 1 by scene, 2 per shard; rotating camera so flow has both parts
SMALL = ["--preset", "tiny", "--scenes", "6", "--frames", "3", "--scenes-per-shard", "2",
         "--set", "output.split_fractions=0.5,0.25,0.25", "--rotation", "fixed",
         "--angular-speed", "0.5"]


def tree_digest(out: Path) -> dict[str, str]:
    """sha256 of every file under the resolution roots."""
    return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.rglob("*"))
            if p.is_file() and p.relative_to(out).parts[0].isdigit()}


@pytest.fixture(scope="module")
def extras_ds(tmp_path_factory) -> Path:
    return generate(tmp_path_factory.mktemp("extras") / "ds", *SMALL, *OUTPUTS, "--workers", "1")


# ------------------------------------------------------------------------------------ flow


def reference_flow(depth, K, T_world_k, T_world_k1):
    """Homogeneous pixels -> camera k -> world -> camera k+1 -> pixels, 4x4 throughout."""
    H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    pix = np.stack([u.ravel(), v.ravel(), np.ones(H * W)])  # (3, HW)
    cam = np.linalg.solve(K, pix) * depth.ravel().astype(np.float64)
    world = T_world_k @ np.vstack([cam, np.ones(H * W)])
    cam1 = np.linalg.solve(T_world_k1, world)[:3]
    proj = K @ cam1
    uv1 = proj[:2] / proj[2]
    return (uv1 - pix[:2]).T.reshape(H, W, 2), cam1[2].reshape(H, W)


def test_flow_matches_an_independent_reprojection(extras_ds):
    seqs = open_resolution_root(extras_ds / "64").sequences()
    assert len(seqs) == 6 and all(s.outputs == ("flow", "normals", "instances") for s in seqs)
    moved = 0.0
    for s in seqs:
        assert len(s.extra_files["flow"]) == s.length - 1  # the last frame has none
        for k in range(s.length - 1):
            flow = s.load_extra("flow", k)
            want, z1 = reference_flow(s.load_depth(k), s.intrinsics, s.poses[k], s.poses[k + 1])
            assert flow.dtype == np.float32 and flow.shape == (64, 64, 2)
            assert np.all(z1 > 0) and np.isfinite(flow).all()  # closed box, small motion
            np.testing.assert_allclose(flow, want, atol=2e-4, rtol=0)
            moved = max(moved, float(np.abs(flow).mean()))
            # where the flow lands, frame k+1 sees the moved point (away from occlusions)
            d1 = s.load_depth(k + 1)
            ui = np.rint(np.arange(64)[None, :] + flow[..., 0]).astype(int)
            vi = np.rint(np.arange(64)[:, None] + flow[..., 1]).astype(int)
            inside = (ui >= 0) & (ui < 64) & (vi >= 0) & (vi < 64)
            rel = np.abs(d1[vi[inside], ui[inside]] - z1[inside]) / z1[inside]
            assert np.median(rel) < 0.02, np.median(rel)
        with pytest.raises(DatasetError, match="last frame has no next frame"):
            s.load_extra("flow", s.length - 1)
    assert moved > 0.5  # the camera rotates: flows of several pixels, so the check has teeth


def test_forward_flow_known_answer():
    """A fronto-parallel wall at 10 m, the camera moving 1 m right: every pixel moves
    -f * 1 / 10 px horizontally, none vertically; a point behind camera k+1 gives NaN."""
    from stillbox_gen.world.flow import forward_flow

    K = np.array([[32.0, 0, 32], [0, 32.0, 32], [0, 0, 1]])
    T1 = np.eye(4)
    T1[0, 3] = 1.0
    flow = forward_flow(np.full((64, 64), 10.0, np.float32), K, np.eye(4), T1)
    np.testing.assert_allclose(flow[..., 0], -3.2, atol=1e-5)
    np.testing.assert_allclose(flow[..., 1], 0.0, atol=1e-6)
    T1 = np.eye(4)
    T1[2, 3] = 20.0  # frame k+1 is 20 m ahead: the wall at 10 m is behind it
    depth = np.full((4, 4), 10.0, np.float32)
    depth[0, 0] = 0.0  # nothing hit
    assert np.isnan(forward_flow(depth, K, np.eye(4), T1)).all()


# --------------------------------------------------------------------------- normals and ids


def test_normals_and_ids_match_the_ray_caster():
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    from stillbox_gen.core.config import SceneConfig, TrajectoryConfig
    from stillbox_gen.gl.fake import pattern_textures
    from stillbox_gen.gl.renderer import GLRenderer
    from stillbox_gen.world.label_mesh import instance_mesh
    from stillbox_gen.world.meshes import scene_meshes
    from stillbox_gen.world.scene import sample_scene
    from stillbox_gen.world.seeding import scene_rngs
    from stillbox_gen.world.textures import procedural_ids
    from stillbox_gen.world.trajectory import sample_motion

    rngs = scene_rngs(3, 5)
    motion = sample_motion(rngs.motion, TrajectoryConfig(rotation="fixed", angular_speed=1.0))
    cfg = SceneConfig(primitive_kinds=("cube",), num_primitives_range=(25, 25),
                      primitive_distance_range=(4.0, 30.0))
    scene = sample_scene(rngs.scene, cfg, motion.path_end(), procedural_ids(6),
                         texture_rng=rngs.texture)
    meshes = scene_meshes(scene)
    labels = instance_mesh(scene, meshes)
    W = 96
    f = W / (2 * math.tan(math.radians(90) / 2))
    K = np.array([[f, 0, W / 2], [0, f, W / 2], [0, 0, 1.0]])
    T = motion.poses()[-1]
    with GLRenderer(pattern_textures(64), shading="flat", z_near=0.05, z_far=1000.0) as r:
        normals, ids = r.render_labels(labels, T[None], K, W, W)
        _, depth = r.render(meshes, T, K, W, W)
    normals, ids = normals[0], ids[0]

    # the ray caster, on the same triangles, knows nothing of the id/normal pass
    mesh = trimesh.Trimesh(labels.positions, labels.faces, process=False)
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(W, dtype=np.float64))
    d_cam = np.stack([(u - W / 2) / f, (v - W / 2) / f, np.ones_like(u)], -1).reshape(-1, 3)
    R, c = T[:3, :3], T[:3, 3]
    locs, rays, tri = RayMeshIntersector(mesh).intersects_location(
        np.repeat(c[None], W * W, 0), d_cam @ R.T, multiple_hits=False)
    assert len(rays) == W * W  # the box is closed
    ref_id = np.zeros(W * W, np.int64)
    ref_n = np.zeros((W * W, 3))
    ref_z = np.zeros(W * W)
    ref_z[rays] = (locs - c) @ R[:, 2]
    ref_id[rays] = labels.ids[labels.faces[tri, 0]].astype(np.int64)
    ref_n[rays] = mesh.face_normals[tri] @ R  # world -> camera: R_cam_world = R.T
    ref_id, ref_n, ref_z = ref_id.reshape(W, W), ref_n.reshape(W, W, 3), ref_z.reshape(W, W)

    assert ids.dtype == np.uint16 and normals.dtype == np.float32
    seen = set(np.unique(ref_id).tolist())
    assert 0 in seen and len(seen) >= 6, seen  # walls and several cubes in view
    # interior pixels: the 3x3 neighbourhood sees one flat face (same id, same normal)
    pad_id = np.pad(ref_id, 1, mode="edge")
    pad_n = np.pad(ref_n, ((1, 1), (1, 1), (0, 0)), mode="edge")
    interior = np.ones((W, W), bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            sl = (slice(1 + dy, 1 + dy + W), slice(1 + dx, 1 + dx + W))
            interior &= pad_id[sl] == ref_id
            interior &= np.abs(pad_n[sl] - ref_n).max(-1) < 1e-5
    assert interior.mean() > 0.6
    np.testing.assert_array_equal(ids[interior], ref_id[interior])
    err = np.abs(normals[interior] - ref_n[interior]).max()
    assert err < 1e-5, err  # flat faces: exact to float32 rounding
    assert np.mean(ids == ref_id) > 0.98  # edges included
    # towards the camera: n . ray < 0 on every pixel
    assert np.all(np.einsum("ijk,ijk->ij", normals, d_cam.reshape(W, W, 3)) < 0)
    # the RGB/depth pass sees the same surfaces as the id pass (and the ray caster) there
    rel = np.abs(depth[interior] - ref_z[interior]) / ref_z[interior]
    assert rel.max() < 1e-4, rel.max()


# ----------------------------------------------------------------------- the same guarantees


def test_byte_identical_across_worker_counts_and_formats(tmp_path, extras_ds):
    a = tree_digest(extras_ds)
    b = tree_digest(generate(tmp_path / "w2", *SMALL, *OUTPUTS, "--workers", "2"))
    # per frame rgb + depth + normals + ids, per scene 2 flows, 4 shards metadata, split lists
    assert len(a) == 6 * 3 * 4 + 6 * 2 + 4 + 3
    assert a == b
    info = json.loads((extras_ds / "dataset.json").read_text())
    assert info["format_version"] == 5
    assert info["config"]["output"]["outputs"] == ["flow", "normals", "instances"]
    assert Dataset(extras_ds).format_version == 5


def test_kill9_then_resume_is_byte_identical(tmp_path, extras_ds):
    import subprocess
    import sys

    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "stillbox_gen", "generate", "--out", str(out), "--quiet",
           *SMALL, *OUTPUTS, "--workers", "1"]
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    res = subprocess.run(cmd, env=dict(env, STILLBOX_KILL_AT="scene:3"), capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == -signal.SIGKILL, res.stderr
    assert (out / ".stillbox" / "partial" / "64").is_dir()  # half a shard staged
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert tree_digest(out) == tree_digest(extras_ds)


def test_option_off_writes_format_4_and_nothing_extra(tmp_path):
    out = generate(tmp_path / "off", *SMALL, "--renderer", "fake")
    info = json.loads((out / "dataset.json").read_text())
    assert info["format_version"] == 4
    assert "outputs" not in info["config"]["output"]  # format 4's config, key for key
    names = {p.name.split("_")[0] for p in (out / "64").rglob("*") if p.is_file()}
    assert names == {"RGB", "Depth", "metadata.json", "train.txt", "val.txt", "test.txt"}
    meta = json.loads((out / "64" / "0000" / "metadata.json").read_text())
    assert not {"flow", "normals", "instances"} & set(meta["scenes"][0])
    seq = open_resolution_root(out / "64").sequences()[0]
    assert seq.outputs == ()
    with pytest.raises(DatasetError, match="generate with --outputs normals"):
        seq.load_extra("normals", 0)


def test_the_frames_do_not_change_with_the_outputs(tmp_path, extras_ds):
    """The id/normal pass runs between the frames' renders on the same GL context: the RGB
    and depth files are byte-identical with and without it."""
    off = tree_digest(generate(tmp_path / "off", *SMALL, "--workers", "1"))
    on = tree_digest(extras_ds)
    frames = [k for k in off if Path(k).name.startswith(("RGB_", "Depth_"))]
    assert len(frames) == 6 * 3 * 2
    assert {k: on[k] for k in frames} == {k: off[k] for k in frames}


@pytest.mark.parametrize("value", ["flow,nrm", "flow,flow"])
def test_bad_output_name_is_one_line_exit_2_nothing_written(tmp_path, capsys, value):
    from stillbox_gen.cli import main

    out = tmp_path / "bad"
    rc = main(["generate", "--out", str(out), "--quiet", "--outputs", value])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "output.outputs" in err[0], err
    assert not out.exists()


def test_verify_checks_the_extra_files(tmp_path, extras_ds):
    import shutil

    from stillbox_gen.tools.verify import verify

    assert verify(extras_ds).ok
    out = tmp_path / "copy"
    shutil.copytree(extras_ds, out)
    d = out / "64" / "0000"
    flow = np.load(d / "Flow_0000_00.npy")
    flow[10, 10, 0] += 0.5  # half a pixel off at one pixel
    np.save(d / "Flow_0000_00.npy", flow)
    (d / "Normals_0000_01.npy").unlink()
    ids = np.load(d / "Flow_0000_01.npy")[..., 0]  # a float array where a PNG belongs
    np.save(d / "bogus.npy", ids)
    problems = "\n".join(verify(out).problems)
    assert "Flow_0000_00.npy: flow differs from the one of the stored depth" in problems
    assert "Normals_0000_01.npy: missing normals file" in problems
    assert "bogus.npy: not listed" in problems


def test_webdataset_export_carries_the_extra_files(tmp_path, extras_ds):
    import io

    from stillbox_gen.tools.export_wds import export_webdataset, iter_samples

    dst = tmp_path / "wds"
    export_webdataset(extras_ds, dst)
    samples = list(iter_samples(sorted(dst.glob("train-*.tar"))))
    assert len(samples) == 3 * 3  # 3 train scenes x 3 frames
    seq = open_resolution_root(extras_ds / "64").sequences("train")[0]
    first, last = samples[0], samples[2]
    assert {"flow.npy", "normals.npy", "instances.png"} <= set(first)
    assert "flow.npy" not in last and "normals.npy" in last  # no flow after the last frame
    np.testing.assert_array_equal(np.load(io.BytesIO(first["flow.npy"])), seq.load_extra("flow", 0))
    assert first["instances.png"] == seq.extra_files["instances"][0].read_bytes()
