"""`stillbox-gen verify`: an intact dataset passes (reprojection included); each kind of damage
is reported as one line naming the file, with exit code 1; bad input exits 2."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from stillbox_gen.cli import main


def run_verify(capsys, *args: str) -> tuple[int, list[str], str]:
    rc = main(["verify", *map(str, args)])
    cap = capsys.readouterr()
    return rc, cap.out.strip().splitlines(), cap.err


@pytest.fixture
def ds(tiny_dataset, tmp_path) -> Path:
    """A private copy of the session's real tiny dataset, to damage."""
    return Path(shutil.copytree(tiny_dataset, tmp_path / "ds"))


def test_intact_dataset_passes_with_reprojection(tiny_dataset, capsys):
    rc, out, err = run_verify(capsys, tiny_dataset, "--reproject", "8")
    assert (rc, out) == (0, [])
    # 8 picks spread over the 6 shards (13 train scenes in 0000-0003, 2 val in 0004, 1 test in
    # 0005): 0000 and 0003 get two each, but 0003 holds one scene, so 7 are reprojected
    assert "verified 6 shards, 16 scenes, 96 frames, 7 scenes reprojected: OK" in err


def test_a_bare_resolution_root_and_parallel_checking(tiny_dataset, capsys):
    rc, out, err = run_verify(capsys, tiny_dataset / "64", "--workers", "2")
    assert (rc, out) == (0, []) and "16 scenes" in err


def test_truncated_image(ds, capsys):
    img = ds / "64" / "0001" / "RGB_0002_03.jpg"
    img.write_bytes(img.read_bytes()[: img.stat().st_size // 2])
    rc, out, _ = run_verify(capsys, ds)
    assert rc == 1 and len(out) == 1
    assert out[0].startswith(f"{img}: image does not decode")


def test_missing_depth_and_wrong_depth_values(ds, capsys):
    gone = ds / "64" / "0000" / "Depth_0001_02.npy"
    gone.unlink()
    bad = ds / "64" / "0003" / "Depth_0000_00.npy"
    z = np.load(bad)
    z[0, 0], z[1, 1] = np.nan, -1.0
    np.save(bad, z)
    wrong = ds / "64" / "0002" / "Depth_0003_05.npy"
    np.save(wrong, np.load(wrong).astype(np.float64))
    rc, out, _ = run_verify(capsys, ds)
    assert rc == 1
    assert sorted(out) == sorted(
        [
            f"{gone}: missing depth file",
            f"{bad}: depth has 1 non-finite pixels",
            f"{wrong}: depth is float64 (64, 64), expected float32 (64, 64)",
        ]
    )


def test_bad_split_lists_orphans_and_strays(ds, capsys):
    train = ds / "64" / "train.txt"
    train.write_text(train.read_text().rstrip("\n"))  # last line without its newline
    shutil.copytree(ds / "64" / "0000", ds / "64" / "0099")  # an orphan shard
    (ds / "64" / "0100").mkdir()  # an orphan, partial shard (no metadata)
    (ds / "64" / ".val.txt.tmp-77").write_text("x")  # a stray temp file
    rc, out, _ = run_verify(capsys, ds)
    assert rc == 1
    why = "last line is not newline-terminated (the original loaders drop its last character)"
    assert f"{train}: {why}" in out
    assert f"{ds / '64' / '0099'}: orphan folder, in no split list" in out
    assert f"{ds / '64' / '0100'}: orphan folder, in no split list" in out
    assert f"{ds / '64' / '.val.txt.tmp-77'}: unexpected file in a resolution root" in out
    assert any("8 shard folders, dataset.json says 6" in line for line in out)


def test_listed_but_missing_shard_and_unlisted_file(ds, capsys):
    shutil.rmtree(ds / "64" / "0002")
    (ds / "64" / "0001" / "notes.txt").write_text("hi")
    rc, out, _ = run_verify(capsys, ds)
    assert rc == 1
    split = next(
        s for s in ("train", "val", "test") if "0002" in (ds / "64" / f"{s}.txt").read_text()
    )
    assert f"{ds / '64' / '0002'}: listed in {split}.txt but missing" in out
    assert f"{ds / '64' / '0001' / 'notes.txt'}: not listed in metadata.json" in out


def test_reprojection_catches_wrong_poses(tmp_path, capsys):
    """Reversed translations in one shard (a sign-convention bug) fail the photometric check;
    the pose checks alone cannot see it (pose 0 is still the identity). The tiny world at
    0.3 m per frame: enough parallax at 64 px for the translation's sign to show."""
    from fixtures import generate

    from stillbox_gen.tools.verify import verify

    ds = generate(tmp_path / "ds", "--preset", "tiny", "--displacement", "0.3")
    capsys.readouterr()  # generate's summary line
    meta_path = ds / "64" / "0001" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    for e in meta["scenes"]:
        e["poses"] = [[row[:3] + [-row[3]] for row in T[:3]] + [T[3]] for T in e["poses"]]
    meta_path.write_text(json.dumps(meta))
    rc, out, _ = run_verify(capsys, ds)
    assert (rc, out) == (0, [])  # without --reproject: structurally fine
    rep = verify(ds, reproject=16)
    checked = {name for name, _, _ in rep.reprojected if name.startswith("0001/")}
    assert len(checked) >= 2 and len(rep.reprojected) > len(checked)
    assert all(line.startswith(f"{meta_path} scene ") and "than the opposite translation" in line
               for line in rep.problems)
    assert {f"0001/{line.split(' scene ')[1].split(':')[0]}" for line in rep.problems} == checked
    rc, out, _ = run_verify(capsys, ds, "--reproject", "16")
    assert rc == 1 and sorted(out) == sorted(rep.problems)


def test_bad_input_exits_2(tmp_path, capsys):
    rc, out, err = run_verify(capsys, tmp_path / "missing")
    assert rc == 2 and out == [] and len(err.strip().splitlines()) == 1
    rc, _, err = run_verify(capsys, tmp_path)
    assert rc == 2 and "neither a dataset" in err
    rc, _, err = run_verify(capsys, tmp_path, "--reproject", "-1")
    assert rc == 2
