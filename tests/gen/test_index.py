"""The reader API and the on-disk layout, on fast fake-rendered data."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fixtures import generate

from stillbox_gen.dataset.index import Dataset, DatasetError, open_resolution_root

# 5 scenes split by scene 3 / 1 / 1, 2 per shard: train 0000-0001, val 0002, test 0003
FAKE = ["--preset", "tiny", "--scenes", "5", "--frames", "4", "--scenes-per-shard", "2",
        "--set", "output.split_fractions=0.6,0.2,0.2"]


@pytest.fixture(scope="module")
def fake_ds(tmp_path_factory):
    return generate(
        tmp_path_factory.mktemp("fake") / "ds", *FAKE, "--resolutions", "32", "48", renderer="fake"
    )


def test_layout_and_dataset_json(fake_ds):
    info = Dataset(fake_ds)
    assert info.resolutions == [32, 48]
    assert info.config["num_scenes"] == 5
    for r in (32, 48):
        root = fake_ds / str(r)
        subdirs = sorted(p.name for p in root.iterdir() if p.is_dir())
        assert subdirs == ["0000", "0001", "0002", "0003"]  # nothing partial in a resolution root
        listed = sorted(
            sum((open_resolution_root(root).shards(s) for s in ("train", "val", "test")), [])
        )
        assert listed == subdirs
        assert info.info["counts"][str(r)] == {"scenes": 5, "shards": 4, "frames": 20,
                                               "split_scenes": {"train": 3, "val": 1, "test": 1}}
        assert [len(open_resolution_root(root).sequences(s)) for s in ("train", "val", "test")
                ] == [3, 1, 1]
    assert not any((fake_ds / ".stillbox" / "partial").rglob("*.jpg"))


def test_same_scenes_at_every_resolution(fake_ds):
    a = open_resolution_root(fake_ds / "32").sequences()
    b = open_resolution_root(fake_ds / "48").sequences()
    assert [s.scene_index for s in a] == [s.scene_index for s in b]
    for s, t in zip(a, b, strict=True):
        assert s.scene == t.scene
        np.testing.assert_array_equal(s.poses, t.poses)
        assert s.load_image(0).shape == (32, 32, 3) and t.load_image(0).shape == (48, 48, 3)
        assert s.intrinsics[0, 2] == 16 and t.intrinsics[0, 2] == 24


def test_reader_opens_original_format(fake_ds, tmp_path):
    """Strip our additions: poses and K are rebuilt from speed/orientation/fov."""
    import shutil

    root = tmp_path / "orig"
    shutil.copytree(fake_ds / "32", root)
    ours = {(s.shard, s.position): s for s in open_resolution_root(fake_ds / "32").sequences()}
    for meta_path in root.glob("*/metadata.json"):
        meta = json.loads(meta_path.read_text())
        keep = {"imgs", "depth", "speed", "time_step", "length", "orientation"}
        meta["scenes"] = [{k: v for k, v in s.items() if k in keep} for s in meta["scenes"]]
        meta["args"] = {"fov": meta["args"]["fov"], "resolution": meta["args"]["resolution"]}
        meta_path.write_text(json.dumps(meta))
    for seq in open_resolution_root(root).sequences():
        ref = ours[(seq.shard, seq.position)]
        np.testing.assert_allclose(seq.poses, ref.poses, atol=1e-9)
        np.testing.assert_allclose(seq.intrinsics, ref.intrinsics)
        assert seq.scene is None and seq.seed is None


def test_exr_depth_round_trip(tmp_path):
    out = generate(tmp_path / "exr", *FAKE, "--depth-format", "exr", renderer="fake")
    npy = generate(tmp_path / "npy", *FAKE, renderer="fake")
    a = open_resolution_root(out / "64").sequences()[0]
    b = open_resolution_root(npy / "64").sequences()[0]
    assert a.depth_files[0].suffix == ".exr"
    np.testing.assert_array_equal(a.load_depth(1), b.load_depth(1))


def test_exr_compressions_are_what_they_say(tmp_path):
    """zip is lossless; pxr24 rounds to 15 mantissa bits (relative error < 2^-16);
    the reader reads each without being told; the choice is in the saved config."""
    from stillbox_gen.dataset.exr import MAX_RELATIVE_ERROR, read_exr_depth, write_exr_depth

    rng = np.random.default_rng(0)
    depth = np.exp(rng.uniform(np.log(0.05), np.log(500.0), (48, 64))).astype(np.float32)
    for comp in ("zip", "pxr24"):
        write_exr_depth(tmp_path / f"{comp}.exr", depth, comp)
        back = read_exr_depth(tmp_path / f"{comp}.exr")
        rel = np.abs(back.astype(np.float64) - depth) / depth
        assert back.dtype == np.float32 and back.shape == depth.shape
        assert rel.max() <= MAX_RELATIVE_ERROR[comp], (comp, rel.max())
        if comp == "pxr24":
            assert rel.max() > 0  # lossy, as documented
    with pytest.raises(ValueError, match="unknown EXR compression"):
        write_exr_depth(tmp_path / "x.exr", depth, "b44")
    out = generate(tmp_path / "pxr", *FAKE, "--depth-format", "exr", "--exr-compression",
                   "pxr24", renderer="fake")
    npy = generate(tmp_path / "npy", *FAKE, renderer="fake")
    assert Dataset(out).config["output"]["exr_compression"] == "pxr24"
    a = open_resolution_root(out / "64").sequences()[0].load_depth(1)
    b = open_resolution_root(npy / "64").sequences()[0].load_depth(1)
    assert (np.abs(a.astype(np.float64) - b) / b).max() <= 2.0**-16


def test_reader_errors(tmp_path):
    with pytest.raises(DatasetError, match="not a resolution root"):
        open_resolution_root(tmp_path)
    with pytest.raises(DatasetError, match="not a directory"):
        open_resolution_root(tmp_path / "missing")


def test_the_old_reader_path_still_imports():
    """Dataset cards written before the rooms say ``from stillbox_gen.index import
    open_resolution_root``: the old path gives the same objects as the new one."""
    import stillbox_gen.dataset.index as new
    import stillbox_gen.index as old

    assert old.open_resolution_root is new.open_resolution_root
    assert old.DatasetError is new.DatasetError
