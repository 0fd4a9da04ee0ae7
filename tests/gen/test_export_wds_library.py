"""The WebDataset export as the libraries users already have read it: the README's snippet,
copied out of the README and run as it stands with the real ``webdataset`` package (``pipe:``
URL, ``decode("rgb8")``, ``WebLoader`` batching), and Hugging Face
``datasets.load_dataset("webdataset")``. Both packages are in the dev extra."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
from fixtures import generate

from stillbox_gen.cli import main
from stillbox_gen.dataset.index import open_resolution_root

README = Path(__file__).resolve().parents[2] / "README.md"
MARK = "<!-- webdataset-snippet"


def readme_snippet() -> str:
    text = README.read_text()
    assert MARK in text, "the README lost its webdataset snippet"
    block = re.search(r"```python\n(.*?)\n```", text.split(MARK, 1)[1], re.S)
    return block.group(1)


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    """8 scenes x 3 frames at 64 px (train 4 scenes in 2 tars, val 2, test 2), from the
    folder the snippet runs in: ``sb64/`` is the export, ``ds/`` the dataset."""
    here = tmp_path_factory.mktemp("wdslib")
    ds = generate(here / "ds", "--preset", "tiny", "--scenes", "8", "--frames", "3",
                  "--scenes-per-shard", "2", "--set", "output.split_fractions=0.5,0.25,0.25",
                  renderer="fake")
    assert main(["export", str(ds), "--to", str(here / "sb64"), "--format", "webdataset",
                 "--samples-per-tar", "6"]) == 0
    assert sorted(p.name for p in (here / "sb64").glob("train-*.tar")) == \
        ["train-000000.tar", "train-000001.tar"]
    return here


def expected(ds: Path, split: str) -> dict[str, tuple]:
    """key -> (rgb, depth, pose, K, scene_index) read through our own reader."""
    out = {}
    for seq in open_resolution_root(ds / "64").sequences(split):
        for k in range(seq.length):
            key = f"{seq.shard}_{seq.position:04d}_{k:03d}"
            out[key] = (seq.load_image(k), seq.load_depth(k), seq.poses[k], seq.intrinsics,
                        seq.scene_index)
    return out


def test_the_readme_snippet_runs_with_the_webdataset_package(export, monkeypatch, capsys):
    monkeypatch.chdir(export)
    scope: dict = {}
    exec(compile(readme_snippet(), "README.md", "exec"), scope)
    want = expected(export / "ds", "train")
    printed = capsys.readouterr().out.splitlines()
    # 12 train frames in batches of 4 over 2 workers (one tar each): 4 batches (4, 2, 4, 2)
    assert len(printed) == 4, printed
    assert all(line.startswith("torch.Size([") for line in printed)
    assert sum(int(re.match(r"torch.Size\(\[(\d+),", line).group(1)) for line in printed) == 12
    rgb, depth, pose, K = (np.asarray(scope[n]) for n in ("rgb", "depth", "pose", "K"))
    assert rgb.dtype == np.uint8 and rgb.shape[1:] == (64, 64, 3)
    assert depth.dtype == np.float32 and depth.shape[1:] == (64, 64)
    assert pose.shape[1:] == (4, 4) and K.shape[1:] == (3, 3)
    # every sample the snippet's dataset yields is exactly the dataset's frame
    seen = 0
    for s_rgb, s_depth, s_pose, s_K, meta in scope["ds"]:
        key = f"{meta['shard']}_{meta['position']:04d}_{meta['frame']:03d}"
        e_rgb, e_depth, e_pose, e_K, scene = want[key]
        np.testing.assert_array_equal(s_rgb, e_rgb)
        np.testing.assert_array_equal(s_depth, e_depth)
        np.testing.assert_array_equal(s_pose, e_pose)
        np.testing.assert_array_equal(s_K, e_K)
        assert meta["scene_index"] == scene
        seen += 1
    assert seen == len(want) == 12


def test_hugging_face_datasets_reads_the_export(export, monkeypatch, tmp_path):
    import datasets  # the dev extra (not skipped when missing: a missing one is a failure)

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.chdir(export)
    d = datasets.load_dataset("webdataset", data_files={"train": "sb64/train-*.tar",
                                                        "val": "sb64/val-*.tar"},
                              cache_dir=str(tmp_path / "hf"))
    assert d["train"].num_rows == 12 and d["val"].num_rows == 6
    want = {**expected(export / "ds", "train"), **expected(export / "ds", "val")}
    for split in ("train", "val"):
        for row in d[split]:
            e_rgb, e_depth, e_pose, e_K, scene = want[row["__key__"]]
            np.testing.assert_array_equal(np.asarray(row["jpg"].convert("RGB")), e_rgb)
            np.testing.assert_array_equal(np.asarray(row["depth.npy"], np.float32), e_depth)
            np.testing.assert_array_equal(np.asarray(row["pose.npy"]), e_pose)
            np.testing.assert_array_equal(np.asarray(row["intrinsics.npy"]), e_K)
            assert row["json"]["scene_index"] == scene and row["json"]["split"] == split


def test_format_1_members_are_still_read(tmp_path):
    """A format 1 tar (``<key>.K.npy``) reads back with ``intrinsics.npy``."""
    import tarfile

    from stillbox_gen.tools.export_wds import iter_samples

    K = np.diag([32.0, 32.0, 1.0])
    buf = io.BytesIO()
    np.save(buf, K)
    members = [("0000_0000_000.K.npy", buf.getvalue()),
               ("0000_0000_000.json", json.dumps({"frame": 0}).encode())]
    path = tmp_path / "train-000000.tar"
    with tarfile.open(path, "w") as tar:
        for name, data in members:
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    (sample,) = list(iter_samples([path]))
    assert set(sample) == {"__key__", "intrinsics.npy", "json"}
    np.testing.assert_array_equal(np.load(io.BytesIO(sample["intrinsics.npy"])), K)
