"""Same config + seed -> byte-identical files under the resolution roots, whatever the worker
count or shard layout; another seed -> other data."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from fixtures import generate

from stillbox_gen.dataset.index import open_resolution_root

# 6 scenes split by scene 3 / 2 / 1, then 2 per shard: train 2 shards, val 1, test 1.
SMALL = ["--preset", "tiny", "--scenes", "6", "--frames", "3", "--scenes-per-shard", "2",
         "--set", "output.split_fractions=0.5,0.25,0.25"]


def tree_digest(out: Path) -> dict[str, str]:
    """sha256 of every file under the resolution roots (dataset.json may carry run facts)."""
    return {
        str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(out.rglob("*"))
        if p.is_file() and p.relative_to(out).parts[0].isdigit()
    }


def test_byte_identical_across_worker_counts(tmp_path):
    a = tree_digest(generate(tmp_path / "w1", *SMALL, "--workers", "1"))
    b = tree_digest(generate(tmp_path / "w2", *SMALL, "--workers", "2"))
    assert len(a) == 6 * 3 * 2 + 4 + 3  # frames x (rgb+depth) + metadata per shard + split lists
    assert a == b


def test_scene_independent_of_shard_layout(tmp_path):
    """Scene i is the same whether it sits in shard 0 or shard 1."""
    one = open_resolution_root(
        generate(tmp_path / "s4", *SMALL, "--set", "output.scenes_per_shard=6") / "64"
    )
    two = open_resolution_root(generate(tmp_path / "s2", *SMALL) / "64")
    by_index = {s.scene_index: s for s in two.sequences()}
    for s in one.sequences():
        t = by_index[s.scene_index]
        assert s.scene == t.scene
        np.testing.assert_array_equal(s.poses, t.poses)
        np.testing.assert_array_equal(s.load_image(2), t.load_image(2))
        np.testing.assert_array_equal(s.load_depth(2), t.load_depth(2))


def test_other_seed_gives_other_data(tmp_path):
    a = open_resolution_root(generate(tmp_path / "a", *SMALL, "--seed", "1") / "64").sequences()
    b = open_resolution_root(generate(tmp_path / "b", *SMALL, "--seed", "2") / "64").sequences()
    assert a[0].scene != b[0].scene
    assert not np.array_equal(a[0].velocity, b[0].velocity)
    assert not np.array_equal(a[0].load_image(0), b[0].load_image(0))
