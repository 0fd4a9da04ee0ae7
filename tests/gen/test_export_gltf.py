"""``stillbox-gen export --format gltf``: one scene as a binary glTF, loaded back with trimesh
with the same objects (walls, primitives, their meshes and textures) and camera poses."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from fixtures import generate

from stillbox_gen.cli import main
from stillbox_gen.dataset.index import open_resolution_root
from stillbox_gen.tools.export_gltf import ROOT, WALLS
from stillbox_gen.world.primitives import primitive_mesh
from stillbox_gen.world.scene_model import Scene
from stillbox_gen.world.textures import TextureBank


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("gltf") / "ds", "--preset", "tiny", "--scenes", "3",
                    "--frames", "4", "--set", "output.split_fractions=1,0,0",
                    renderer="fake")


@pytest.mark.parametrize("which", [None, 2])
def test_the_scene_loads_back_with_its_objects_and_camera_poses(ds, tmp_path, capsys, which):
    out = tmp_path / "gl"
    args = ["export", str(ds), "--to", str(out), "--format", "gltf"]
    assert main(args + ([] if which is None else ["--scene", str(which)])) == 0
    seqs = open_resolution_root(ds / "64").sequences()
    seq = seqs[0] if which is None else next(s for s in seqs if s.scene_index == which)
    path = out / f"scene_{seq.scene_index:06d}.glb"
    assert f"exported {path.name}" in capsys.readouterr().out
    scene = Scene.from_dict(seq.scene)
    loaded = trimesh.load(path, force="scene")
    prims = [f"{p.kind}_{i}" for i, p in enumerate(scene.primitives)]
    # the same object count: six walls, every primitive, and the camera path
    assert sorted(loaded.geometry) == sorted(WALLS + prims + ["camera_path"])
    assert len(prims) == len(scene.primitives) >= 8
    graph = loaded.graph
    bank = TextureBank.bundled()
    for name, p in zip(prims, scene.primitives, strict=True):
        T, geom = graph.get(name)
        np.testing.assert_allclose(np.linalg.inv(ROOT) @ T, p.T_world_obj, atol=1e-9)
        mesh, ref = loaded.geometry[geom], primitive_mesh(p.kind, p.params, p.segments)
        assert len(mesh.vertices) == ref.num_vertices and len(mesh.faces) == ref.num_faces
        np.testing.assert_allclose(mesh.vertices, ref.positions, atol=1e-6)
        tex = np.asarray(mesh.visual.material.baseColorTexture.convert("RGB"))
        np.testing.assert_array_equal(tex, bank.get(p.texture))  # PNG: lossless
        np.testing.assert_allclose(mesh.visual.uv, ref.uv, atol=1e-6)
    for name in WALLS:
        assert len(loaded.geometry[name].faces) == 2
    # the camera path: frame_<k> holds T_world_cam (through the upright root)
    for k, T_world_cam in enumerate(seq.poses):
        T, _ = graph.get(f"frame_{k:03d}")
        np.testing.assert_allclose(np.linalg.inv(ROOT) @ T, T_world_cam, atol=1e-9)
    line = np.asarray(loaded.geometry["camera_path"].vertices)  # segments: inner points twice
    np.testing.assert_allclose(np.unique(line.round(6), axis=0),
                               np.unique(seq.poses[:, :3, 3].round(6), axis=0), atol=1e-6)
    # the file carries one perspective camera per frame, of the frame's intrinsics
    import json
    import struct

    raw = path.read_bytes()
    n = struct.unpack("<I", raw[12:16])[0]
    tree = json.loads(raw[20:20 + n])
    assert len(tree["cameras"]) == seq.length
    fy = seq.intrinsics[1, 1]
    assert tree["cameras"][0]["perspective"]["yfov"] == pytest.approx(2 * np.arctan(32 / fy))
    on_nodes = sorted(nd["name"] for nd in tree["nodes"] if "camera" in nd)
    assert on_nodes == [f"camera_{k:03d}" for k in range(seq.length)]


def test_bad_scene_and_flags_are_one_line(ds, tmp_path, capsys):
    assert main(["export", str(ds), "--to", str(tmp_path / "a"), "--format", "gltf",
                 "--scene", "99"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--scene 99" in err
    assert main(["export", str(ds), "--to", str(tmp_path / "b"), "--scene", "1"]) == 2
    assert "--format gltf" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    # a second export into the same folder replaces ours with --overwrite only
    assert main(["export", str(ds), "--to", str(tmp_path / "c"), "--format", "gltf"]) == 0
    assert main(["export", str(ds), "--to", str(tmp_path / "c"), "--format", "gltf"]) == 2
    assert main(["export", str(ds), "--to", str(tmp_path / "c"), "--format", "gltf",
                 "--overwrite"]) == 0
