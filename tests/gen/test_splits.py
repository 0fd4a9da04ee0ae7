"""Splits by scene (stillbox_gen.core.splits), then shards within each split (pipeline)."""

from __future__ import annotations

import json

import pytest
from fixtures import generate

from stillbox_gen.cli import main
from stillbox_gen.core.config import GeneratorConfig
from stillbox_gen.core.splits import SPLITS, SceneSplits
from stillbox_gen.dataset.index import open_resolution_root
from stillbox_gen.pipeline import all_shards, shard_scenes, split_shards

FRACTIONS = [(0.9, 0.1, 0.0), (0.8, 0.1, 0.1), (1.0, 0.0, 0.0), (0.5, 0.0, 0.5),
             (0.7, 0.2, 0.1), (0.33, 0.33, 0.34), (0.999, 0.001, 0.0)]


@pytest.mark.parametrize("fractions", FRACTIONS)
def test_counts_and_nth_agree_with_the_labels_brute_force(fractions):
    s = SceneSplits(fractions)
    labels = [s.split_of(i) for i in range(2000)]
    for n in list(range(60)) + [97, 500, 1999, 2000]:
        assert s.counts(n) == {k: labels[:n].count(k) for k in SPLITS}, n
        for k, f in zip(SPLITS, fractions, strict=True):
            assert abs(s.counts(n)[k] - f * n) <= 1.5  # as even as rounding allows
    for k in SPLITS:
        idx = [i for i, lab in enumerate(labels) if lab == k]
        assert [s.nth(k, j) for j in range(len(idx))] == idx
        if not idx:
            with pytest.raises(IndexError):
                s.nth(k, 0)


def test_sixty_scenes_at_90_10_give_54_6_whatever_the_shard_size():
    for per in (1, 7, 50, 100):
        cfg = GeneratorConfig(num_scenes=60).override(
            {"output.split_fractions": (0.9, 0.1, 0.0), "output.scenes_per_shard": per})
        cfg.validate()
        got = {k: sum(len(shard_scenes(cfg, i, 64)) for i in rg)
               for k, rg in split_shards(cfg).items()}
        assert got == {"train": 54, "val": 6, "test": 0}, per
        every = sorted(i for sh, _ in all_shards(cfg) for i in shard_scenes(cfg, sh, 64))
        assert every == list(range(60))  # each scene in exactly one shard


def test_a_scene_keeps_its_split_and_shard_at_every_resolution():
    cfg = GeneratorConfig(num_scenes=400).override(
        {"render.resolutions": (64, 128), "scene_counts": (400, 90),
         "output.scenes_per_shard": 20}).validate()
    s = SceneSplits(cfg.output.split_fractions)
    for split, rg in split_shards(cfg).items():
        for shard in rg:
            big, small = shard_scenes(cfg, shard, 64), shard_scenes(cfg, shard, 128)
            assert small == big[:len(small)]  # a prefix: same names, same scenes
            assert all(s.split_of(i) == split for i in big)
    assert sum(len(shard_scenes(cfg, sh, 128)) for sh, _ in all_shards(cfg)) == 90
    assert s.counts(90) == {"train": 72, "val": 9, "test": 9}


def test_generated_lists_hold_whole_splits_of_scenes(tmp_path):
    out = generate(tmp_path / "ds", "--preset", "tiny", "--scenes", "20",
                   "--scenes-per-shard", "3", "--frames", "2", renderer="fake")
    root = open_resolution_root(out / "64")
    seen = {}
    for split in SPLITS:
        for seq in root.sequences(split):
            assert SceneSplits((0.8, 0.1, 0.1)).split_of(seq.scene_index) == split
            seen[seq.scene_index] = split
    assert sorted(seen) == list(range(20))
    assert [sum(v == k for v in seen.values()) for k in SPLITS] == [16, 2, 2]
    counts = json.loads((out / "dataset.json").read_text())["counts"]["64"]
    assert counts["split_scenes"] == {"train": 16, "val": 2, "test": 2}


def test_a_positive_fraction_with_no_scene_is_refused(tmp_path, capsys):
    out = tmp_path / "ds"
    rc = main(["generate", "--out", str(out), "--renderer", "fake", "--quiet", "--scenes", "10",
               "--frames", "2", "--set", "output.split_fractions=0.9,0.1,0"])
    assert rc == 0 and open_resolution_root(out / "64").shards("val")  # 9 / 1
    capsys.readouterr()
    rc = main(["generate", "--out", str(tmp_path / "b"), "--renderer", "fake", "--quiet",
               "--scenes", "5", "--set", "output.split_fractions=0.9,0.1,0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1  # 90 % of 5 rounds to 5: no val scene
    assert "5 scenes at 64 px give no val scene" in err[0] and "split_fractions" in err[0]
    assert not (tmp_path / "b").exists()
    # per resolution: the smaller count of --full-style scene_counts is checked too
    with pytest.raises(ValueError, match="3 scenes at 128 px give no test scene"):
        GeneratorConfig(num_scenes=40).override(
            {"render.resolutions": (64, 128), "scene_counts": (40, 3)}).validate()
