"""The plan of a generation run (stillbox_gen.pipeline): counted by arithmetic and walked
lazily, never listed, so its memory does not grow with the scene count."""

from __future__ import annotations

import tracemalloc
from itertools import islice

import pytest

from stillbox_gen.core.config import GeneratorConfig
from stillbox_gen.dataset.index import METADATA_FILE, shard_name
from stillbox_gen.pipeline import (
    all_shards,
    pending_shards,
    plan_counts,
    shard_resolutions,
    shard_scene_count,
    shard_scenes,
)
from stillbox_gen.preflight import remaining_bytes


def _cfg(scenes: int, counts=(), fractions=(0.8, 0.1, 0.1), per: int = 7) -> GeneratorConfig:
    return GeneratorConfig(num_scenes=scenes).override({
        "render.resolutions": [32, 64], "scene_counts": list(counts),
        "output.split_fractions": list(fractions), "output.scenes_per_shard": per})


def _publish(out, shard: int, r: int) -> None:
    d = out / str(r) / shard_name(shard)
    d.mkdir(parents=True)
    (d / METADATA_FILE).write_text("{}")


def _plan_once(cfg: GeneratorConfig, out) -> int:
    """Peak bytes traced while planning: the counts, the space estimate of a resumed run, and
    the first shards drawn from the pending ones (what a run does before its first shard)."""
    tracemalloc.start()
    try:
        plan_counts(cfg, out)
        remaining_bytes(cfg, out, fresh=False)
        assert len(list(islice(pending_shards(cfg, out), 5))) == 5
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_planning_memory_does_not_grow_with_the_scene_count(tmp_path):
    peaks = {}
    for n in (10**6, 10**12):
        out = tmp_path / str(n)
        _publish(out, 0, 64)  # a resumed run: the folder is read too
        cfg = _cfg(n, counts=(n // 2, n))
        _plan_once(cfg, out)  # warm-up: first-call caches (imports, Fraction) are not the plan
        peaks[n] = _plan_once(cfg, out)
        assert plan_counts(cfg, out).shards >= n // 7
    # 10**12 scenes are ~1.4 * 10**11 shards: a listed plan would need terabytes
    assert peaks[10**12] < 64_000, peaks
    assert peaks[10**12] < 2 * peaks[10**6] + 4_000, peaks


@pytest.mark.parametrize("counts,fractions", [
    ((), (0.8, 0.1, 0.1)), ((40, 100), (0.8, 0.1, 0.1)), ((100, 13), (0.9, 0.1, 0.0)),
    ((3, 100), (1.0, 0.0, 0.0)), ((), (0.34, 0.33, 0.33))])
def test_the_counted_plan_is_the_listed_one(tmp_path, counts, fractions):
    cfg = _cfg(100, counts, fractions)
    listed = list(all_shards(cfg))
    for s, res in listed:
        assert shard_resolutions(cfg, s) == res
        for r in (32, 64):
            assert shard_scene_count(cfg, s, r) == len(shard_scenes(cfg, s, r))
    assert shard_scene_count(cfg, len(listed) + 3, 64) == 0 == len(shard_scenes(cfg, 10**9, 64))
    fresh = plan_counts(cfg, tmp_path / "none")
    assert (fresh.shards, fresh.complete) == (len(listed), 0)
    assert fresh.frames == sum(shard_scene_count(cfg, s, r) for s, res in listed for r in res) \
        * cfg.trajectory.num_frames
    # a resumed run: some shards complete at one resolution, some at all of theirs
    out = tmp_path / "out"
    for s, res in listed[::3]:
        for r in res:
            _publish(out, s, r)
    for s, res in listed[1::3]:
        _publish(out, s, res[0])
    (out / "64" / "notes").mkdir()  # not a shard name: ignored
    (out / "64" / "00001").mkdir()  # not ours either (names have 4 digits)
    todo = list(pending_shards(cfg, out))
    plan = plan_counts(cfg, out)
    assert plan.complete == len(listed) - len(todo) == plan.shards - plan.pending
    assert plan.frames == sum(shard_scene_count(cfg, s, r) for s, res in todo for r in res) \
        * cfg.trajectory.num_frames
