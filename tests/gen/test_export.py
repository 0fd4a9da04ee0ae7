"""`stillbox-gen export` to SfMLearner sequence folders, read back by the trainer's reader."""

from __future__ import annotations

import numpy as np
import pytest
from fixtures import generate

from stillbox_gen.cli import main
from stillbox_gen.dataset.index import open_resolution_root
from stillbox_gen.world.geometry import matrix_from_quat


def test_sfmlearner_layout_round_trip(tiny_dataset, tmp_path, capsys):
    from trainer.data.sequences import FolderSequences, read_folder_scene

    dst = tmp_path / "sfm"
    assert main(["export", str(tiny_dataset), "--to", str(dst)]) == 0
    assert "exported 96 frames (train 13, val 2, test 1 scenes)" in capsys.readouterr().out
    root = open_resolution_root(tiny_dataset / "64")
    for split in ("train", "val", "test"):
        text = (dst / f"{split}.txt").read_text()
        assert text.endswith("\n") and "\n\n" not in text
        want = [f"{s.shard}_{s.position:04d}" for s in root.sequences(split)]
        assert text.splitlines() == want
    for seq in root.sequences():
        d = dst / f"{seq.shard}_{seq.position:04d}"
        sc = read_folder_scene(d)
        assert len(sc.frames) == seq.length
        np.testing.assert_allclose(sc.K, seq.intrinsics, rtol=1e-11)
        np.testing.assert_allclose(sc.rotations, seq.poses[:, :3, :3], atol=1e-11)
        np.testing.assert_allclose(sc.translations, seq.poses[:, :3, 3], atol=1e-11)
        np.testing.assert_array_equal(sc.translations[0], 0)  # world = first frame
        q = np.loadtxt(d / "orientation.txt")
        np.testing.assert_allclose(
            [matrix_from_quat(x) for x in q], seq.poses[:, :3, :3], atol=1e-10
        )
        for k in (0, seq.length - 1):
            assert sc.frames[k].read_bytes() == seq.image_files[k].read_bytes()  # not re-encoded
            np.testing.assert_array_equal(np.load(d / f"{k:06d}.npy"), seq.load_depth(k))
    ds = FolderSequences(dst, "train", seq_length=3)
    assert len(ds) == 13 * (6 - 2) and ds[0].imgs.shape == (3, 3, 64, 64)


def test_exr_depth_becomes_npy_and_hard_links(tmp_path, capsys):
    src = generate(
        tmp_path / "exr", "--scenes", "2", "--frames", "2", "--depth-format", "exr",
        "--set", "output.split_fractions=1,0,0", renderer="fake")
    dst = tmp_path / "sfm"
    assert main(["export", str(src), "--to", str(dst), "--link", "hard"]) == 0
    seq = open_resolution_root(src / "64").sequences()[0]
    d = dst / f"{seq.shard}_{seq.position:04d}"
    np.testing.assert_array_equal(np.load(d / "000001.npy"), seq.load_depth(1))
    assert (d / "000000.jpg").stat().st_ino == seq.image_files[0].stat().st_ino


def test_bad_destinations_and_interrupted_export(tiny_dataset, tmp_path, capsys, monkeypatch):
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "x").write_text("mine")
    for args, why in (
        (["--to", str(busy)], "not empty"),
        (["--to", str(tiny_dataset / "64" / "sfm")], "inside the dataset"),
        (["--to", str(tmp_path / "o"), "--resolution", "512"], "resolution 512"),
    ):
        assert main(["export", str(tiny_dataset), *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and why in err[0]
    assert sorted(p.name for p in busy.iterdir()) == ["x"] and not (tmp_path / "o").exists()
    assert not (tiny_dataset / "64" / "sfm").exists()

    import stillbox_gen.tools.export as ex

    calls = []

    def boom(seq, d, link):
        calls.append(d)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        return real(seq, d, link)

    real = ex._write_scene
    monkeypatch.setattr(ex, "_write_scene", boom)
    with pytest.raises(OSError):
        ex.export_sfmlearner(tiny_dataset, tmp_path / "cut")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["busy"]  # no half export, no staging
