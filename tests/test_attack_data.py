"""A hostile dataset, fed to every command that reads one (docs/safety.md).

Names that leave their shard / resolution root (``..``, absolute, symlinks pointing out) are
refused by the reader, fit, eval, export and preview (exit 2, one stderr line naming the file
or field) and reported by verify (exit 1); nothing outside the command's output is written.
Malformed metadata (a speed of ``"fast"``, ``scenes: 5``, ragged poses, ...) is a problem for
verify and a one-line error for the others, never a traceback.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from fixtures import ESCAPES, make_bed, one_line, run, snapshot

from stillbox_gen.cli import main as gen
from stillbox_gen.dataset.index import DatasetError, open_resolution_root
from trainer.cli import main as train


def _fit(root, run_dir, *extra):
    return ["fit", "--data", root, "--out", run_dir, "--max-steps", "1", "--batch-size", "2",
            "--workers", "0", "--val-every", "1", "--val-split", "train", "--threads", "1",
            *extra]


@pytest.mark.parametrize("craft", ESCAPES, ids=[c.__name__ for c in ESCAPES])
def test_names_that_leave_the_dataset_are_refused_everywhere(tmp_path, capsys, ckpt, craft):
    bed = make_bed(tmp_path)
    needle = craft(bed)
    before = snapshot(tmp_path)
    # the reader: every scene and frame of every split
    with pytest.raises(DatasetError) as e:
        for seq in open_resolution_root(bed.root).sequences():
            for k in range(seq.length):
                seq.load_image(k), seq.load_depth(k)
    assert needle in str(e.value) and "\n" not in str(e.value)
    # verify names the problem (exit 1), everything else exits 2 with one line
    rc, out, err = run(gen, ["verify", bed.root], capsys)
    assert rc == 1 and any(needle in line for line in out.splitlines()), out
    assert "OK" not in err
    outputs = {"export": tmp_path / "exp", "preview": tmp_path / "prev", "fit": tmp_path / "run",
               "eval": tmp_path / "e.json", "wds": tmp_path / "wds"}
    for cmd, argv in [
        ("export", ["export", bed.root, "--to", outputs["export"]]),
        ("wds", ["export", bed.root, "--to", outputs["wds"], "--format", "webdataset"]),
        ("preview", ["preview", bed.root, "--out", outputs["preview"], "--scenes", "4"]),
    ]:
        rc, _, err = run(gen, argv, capsys)
        one_line(err, rc, 2, needle)
        assert not outputs[cmd].exists() or cmd == "preview", cmd
    for argv in (_fit(bed.root, outputs["fit"]),
                 ["eval", "--checkpoint", ckpt, "--data", bed.root, "--split", "train",
                  "--json", outputs["eval"], "--batch-size", "2"]):
        rc, _, err = run(train, argv, capsys)
        one_line(err, rc, 2, needle)
    assert not outputs["eval"].exists()
    after = snapshot(tmp_path, skip=tuple(outputs.values()))
    assert after == before, "a command wrote or changed something outside its output"
    for p in outputs["preview"].glob("*") if outputs["preview"].exists() else ():
        assert p.suffix in (".png", ".gif")


def test_export_never_creates_folders_outside_to(tmp_path, capsys):
    """The old export followed a listed ``../escaped`` shard and mkdir'ed outside ``--to``."""
    bed = make_bed(tmp_path)
    bed.add_to_split("../../escaped")
    rc, _, err = run(gen, ["export", bed.root, "--to", tmp_path / "x" / "exp"], capsys)
    one_line(err, rc, 2, "../../escaped")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "escaped", "outside.jpg",
                                                          "outside.npy"]


BAD_SCENES = [
    ("speed", "fast", "speed must be numbers"),
    ("speed", [1.0, 2.0], "speed must have shape (3,)"),
    ("time_step", float("inf"), "time_step must be a number"),
    ("time_step", True, "time_step must be a number"),
    ("imgs", "RGB_0000_00.jpg", "imgs must be a non-empty list"),
    ("depth", ["Depth_0000_00.txt"] * 5, "is not a .npy or .exr file"),
    ("depth", ["Depth_0000_00.npy"], "5 imgs but 1 depth"),
    ("poses", [[[1, 0, 0, 0]] * 4] * 4 + [[[1, 0]]], "ragged"),
    ("poses", [[[float("nan")] * 4] * 4] * 5, "poses holds non-finite"),
    ("intrinsics", [[1, 0], [0, 1]], "intrinsics must have shape (3, 3)"),
    ("orientation", [[1, 0, 0, 0]], "orientation must have shape (5, 4)"),
    ("scene_index", "seven", "scene_index must be an integer"),
]


@pytest.mark.parametrize("key,value,why", BAD_SCENES, ids=[f"{k}={v!r}"[:40]
                                                           for k, v, _ in BAD_SCENES])
def test_malformed_scene_fields(tmp_path, capsys, key, value, why):
    bed = make_bed(tmp_path)
    bed.edit_meta(lambda m: m["scenes"][0].__setitem__(key, value))
    rc, out, _ = run(gen, ["verify", bed.root], capsys)
    assert rc == 1 and any(why in line and "scene 0" in line for line in out.splitlines()), out
    rc, _, err = run(gen, ["export", bed.root, "--to", tmp_path / "exp"], capsys)
    one_line(err, rc, 2, str(bed.meta), why)
    rc, _, err = run(train, _fit(bed.root, tmp_path / "run"), capsys)
    one_line(err, rc, 2, why)
    assert not (tmp_path / "exp").exists() and not (tmp_path / "run").exists()


@pytest.mark.parametrize("meta,why", [
    ({"args": {"fov": 90, "resolution": [64, 64]}, "scenes": 5}, "scenes must be a list"),
    ([1, 2, 3], "must hold a JSON object"),
    ({"args": {"fov": "wide", "resolution": [64, 64]}, "scenes": []}, "args.fov"),
    ({"args": {"fov": 90, "resolution": [64, True]}, "scenes": []}, "args.resolution"),
    ({"args": [], "scenes": []}, "args must be an object"),
], ids=["scenes=5", "a list", "fov", "resolution", "args"])
def test_malformed_metadata(tmp_path, capsys, meta, why):
    bed = make_bed(tmp_path)
    bed.meta.write_text(json.dumps(meta))
    rc, out, _ = run(gen, ["verify", bed.root], capsys)
    assert rc == 1 and any(why in line for line in out.splitlines()), out
    rc, _, err = run(gen, ["preview", bed.root, "--out", tmp_path / "p", "--scenes", "4"],
                     capsys)
    one_line(err, rc, 2, why)


@pytest.mark.parametrize("content", [b"\xff\xfe not utf-8", b"[" * 100_000, b"{"],
                         ids=["not-utf8", "deep", "truncated"])
def test_unreadable_metadata_and_split_lists(tmp_path, capsys, content):
    bed = make_bed(tmp_path)
    bed.meta.write_bytes(content)
    rc, out, _ = run(gen, ["verify", bed.root], capsys)
    assert rc == 1 and any(str(bed.meta) in line for line in out.splitlines())
    rc, _, err = run(gen, ["export", bed.root, "--to", tmp_path / "e"], capsys)
    one_line(err, rc, 2, str(bed.meta))
    (bed.root / "train.txt").write_bytes(b"\xff\xfe\n")
    rc, _, err = run(train, _fit(bed.root, tmp_path / "run"), capsys)
    one_line(err, rc, 2, "train.txt")


def test_depth_files_that_are_not_arrays(tmp_path, capsys):
    bed = make_bed(tmp_path)
    d = bed.root / "0000"
    np.savez(d / "Depth_0000_00.npy", z=np.ones((64, 64), np.float32))  # an archive
    (d / "Depth_0000_00.npy.npz").rename(d / "Depth_0000_00.npy")
    np.save(d / "Depth_0000_01.npy", np.array([{"evil": 1}], dtype=object), allow_pickle=True)
    np.save(d / "Depth_0000_02.npy", np.ones((8, 8), np.float32))  # wrong shape
    rc, out, _ = run(gen, ["verify", bed.root], capsys)
    lines = out.splitlines()
    assert rc == 1 and len([ln for ln in lines if "Depth_0000_0" in ln]) == 3, lines
    seq = open_resolution_root(bed.root).sequences("train")[0]
    for k, why in ((0, "expected numbers"), (1, "does not decode"), (2, "(64, 64)")):
        with pytest.raises(DatasetError, match="Depth_0000_0") as e:
            seq.load_depth(k)
        assert why in str(e.value)


def test_images_of_the_wrong_size_are_refused_before_decoding(tmp_path, capsys):
    from PIL import Image

    bed = make_bed(tmp_path)
    big = bed.root / "0000" / "RGB_0000_00.jpg"
    Image.new("RGB", (4000, 3000)).save(big)  # the header says so: never decoded
    seq = open_resolution_root(bed.root).sequences("train")[0]
    with pytest.raises(DatasetError, match="4000x3000, expected 64x64"):
        seq.load_image(0)
    rc, out, _ = run(gen, ["verify", bed.root], capsys)
    assert rc == 1 and any("4000x3000" in line for line in out.splitlines())


@pytest.mark.parametrize("info,why", [
    ({"resolutions": ["../x"]}, "resolutions must be a list"),
    ({"resolutions": 64}, "resolutions must be a list"),
    ({"resolutions": [64], "splits": [1]}, "splits must map"),
    ({"resolutions": [64], "counts": {"64": 3}}, "counts must map"),
    ([64], "must hold a JSON object"),
])
def test_malformed_dataset_json(tmp_path, capsys, info, why):
    bed = make_bed(tmp_path)
    (bed.root.parent / "dataset.json").write_text(json.dumps(info))
    for argv in (["verify", bed.root.parent], ["preview", bed.root.parent],
                 ["export", bed.root.parent, "--to", tmp_path / "e"]):
        rc, _, err = run(gen, argv, capsys)
        one_line(err, rc, 2, "dataset.json", why)


def test_a_symlinked_dataset_folder_is_fine(tmp_path, capsys):
    """Containment follows symlinks on BOTH sides: a dataset reached through a link reads."""
    bed = make_bed(tmp_path)
    (tmp_path / "link").symlink_to(bed.root)
    rc, _, err = run(gen, ["verify", tmp_path / "link"], capsys)
    assert rc == 0, err
    assert len(open_resolution_root(tmp_path / "link").sequences()) == 4


# ----------------------------------------------------------------------------- export, boundary


def test_export_hard_links_across_filesystems_and_stale_stages(tmp_path, capsys, monkeypatch):
    import errno
    import os

    from fixtures import dead_pid

    bed = make_bed(tmp_path)
    dst = tmp_path / "exp"
    stale = tmp_path / f"exp.partial-{dead_pid()}"
    (stale / "0000_0000").mkdir(parents=True)  # what a killed export leaves
    live = tmp_path / f"exp.partial-{os.getpid()}x"  # not a pid suffix: never touched
    live.mkdir()

    def exdev(src, dst_):
        raise OSError(errno.EXDEV, os.strerror(errno.EXDEV), str(src), str(dst_))

    monkeypatch.setattr(os, "link", exdev)
    rc, _, err = run(gen, ["export", bed.root, "--to", dst, "--link", "hard"], capsys)
    one_line(err, rc, 2, "different filesystems")
    assert not dst.exists() and not stale.exists() and live.is_dir()
    monkeypatch.undo()
    assert run(gen, ["export", bed.root, "--to", dst], capsys)[0] == 0
    (dst / "0000_0000" / "my_notes.md").write_text("mine")
    rc, _, err = run(gen, ["export", bed.root, "--to", dst, "--overwrite"], capsys)
    one_line(err, rc, 2, "my_notes.md", "no export wrote")
    assert (dst / "0000_0000" / "my_notes.md").read_text() == "mine"


def test_unexpected_errors_are_one_line_too(tmp_path, capsys, monkeypatch):
    import stillbox_gen.tools.verify as verify_module
    import trainer.infer as infer_module

    def boom(*a, **k):
        raise ZeroDivisionError("boom")

    bed = make_bed(tmp_path)
    monkeypatch.setattr(verify_module, "verify", boom)
    rc, _, err = run(gen, ["verify", bed.root], capsys)
    one_line(err, rc, 1, "unexpected ZeroDivisionError: boom", str(bed.root))
    monkeypatch.setattr(infer_module, "check_inputs", boom)
    rc, _, err = run(train, ["infer", "--checkpoint", "x", "--images", "y", "--displacement",
                             "1", "--out", "z"], capsys)
    one_line(err, rc, 1, "unexpected ZeroDivisionError: boom", "--images y")
    monkeypatch.setenv("STILLBOX_TRACEBACK", "1")
    with pytest.raises(ZeroDivisionError):
        gen(["verify", str(bed.root)])
