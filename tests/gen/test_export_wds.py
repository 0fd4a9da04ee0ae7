"""`stillbox-gen export --format webdataset`: tar shards of per-frame samples (RGB, depth,
pose, K, metadata), whole scenes per tar, read back in stream order."""

from __future__ import annotations

import hashlib
import io
import json
import tarfile

import numpy as np
from fixtures import generate

from stillbox_gen.cli import main
from stillbox_gen.dataset.index import open_resolution_root
from stillbox_gen.tools.export_wds import iter_samples


def test_webdataset_shards_round_trip(tmp_path, capsys):
    ds = generate(tmp_path / "ds", "--preset", "tiny", "--scenes", "6", "--frames", "3",
                  "--scenes-per-shard", "2", "--set", "output.split_fractions=0.34,0.33,0.33",
                  "--depth-format", "exr", renderer="fake")
    dst = tmp_path / "wds"
    assert main(["export", str(ds), "--to", str(dst), "--format", "webdataset",
                 "--samples-per-tar", "4"]) == 0
    assert "exported 18 frames" in capsys.readouterr().out
    index = json.loads((dst / "index.json").read_text())
    assert index["format_version"] == 2  # lower-case member names
    root = open_resolution_root(ds / "64")
    for split in ("train", "val", "test"):
        seqs = root.sequences(split)
        tars = [dst / t for t in index["splits"][split]["tars"]]
        assert index["splits"][split]["samples"] == 3 * len(seqs)
        assert len(tars) == len(seqs)  # 3-frame scenes, 4 per tar: one whole scene per tar
        samples = list(iter_samples(tars))
        assert len(samples) == 3 * len(seqs)
        for seq in seqs:
            for k in range(seq.length):
                s = samples.pop(0)
                assert s["__key__"] == f"{seq.shard}_{seq.position:04d}_{k:03d}"
                assert set(s) == {"__key__", "jpg", "depth.npy", "pose.npy", "intrinsics.npy",
                                  "json"}
                assert s["jpg"] == seq.image_files[k].read_bytes()
                depth = np.load(io.BytesIO(s["depth.npy"]))
                assert depth.dtype == np.float32
                np.testing.assert_array_equal(depth, seq.load_depth(k))
                np.testing.assert_array_equal(np.load(io.BytesIO(s["pose.npy"])), seq.poses[k])
                np.testing.assert_array_equal(np.load(io.BytesIO(s["intrinsics.npy"])),
                                              seq.intrinsics)
                meta = json.loads(s["json"])
                assert meta["frame"] == k and meta["split"] == split
                assert meta["scene_index"] == seq.scene_index
    # deterministic tars: a second export is byte-identical; larger tars hold several scenes
    again = tmp_path / "wds2"
    assert main(["export", str(ds), "--to", str(again), "--format", "webdataset",
                 "--samples-per-tar", "4"]) == 0
    big = tmp_path / "wds3"
    assert main(["export", str(ds), "--to", str(big), "--format", "webdataset"]) == 0
    assert sorted(p.name for p in big.glob("*.tar")) == ["test-000000.tar", "train-000000.tar",
                                                         "val-000000.tar"]
    for t in dst.glob("*.tar"):
        assert hashlib.sha256(t.read_bytes()).digest() == \
            hashlib.sha256((again / t.name).read_bytes()).digest()
        with tarfile.open(t) as tar:
            assert all(m.mtime == 0 and m.uname == "" for m in tar.getmembers())


def test_a_failed_webdataset_export_leaves_nothing_not_even_its_parent_folders(tmp_path,
                                                                              capsys,
                                                                              monkeypatch):
    import stillbox_gen.tools.export_wds as wds

    ds = generate(tmp_path / "ds", "--preset", "tiny", "--scenes", "4", "--frames", "2",
                  "--scenes-per-shard", "2", "--set", "output.split_fractions=1,0,0",
                  renderer="fake")
    tars = []

    def full_disk_on_the_second_tar(path, members):
        tars.append(path)
        if len(tars) == 2:
            raise OSError(28, "No space left on device", str(path))
        real(path, members)

    real = wds._write_tar
    monkeypatch.setattr(wds, "_write_tar", full_disk_on_the_second_tar)
    before = sorted(p.name for p in tmp_path.iterdir())
    rc = main(["export", str(ds), "--to", str(tmp_path / "new" / "deeper" / "wds"),
               "--format", "webdataset", "--samples-per-tar", "2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "No space left" in err[0], err
    assert len(tars) == 2  # the first tar was written into the stage, then the disk filled
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no stage, no "new/"
