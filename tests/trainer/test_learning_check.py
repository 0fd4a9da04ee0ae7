"""The learning check's fresh-scene option streams the generated dataset's world (same
preset, resolution and settings, another seed) and never a test scene; its stability measure
(the largest validation jump in the last half of a run) on known curves."""

import argparse
import importlib.util
from pathlib import Path

import pytest

from stillbox_gen.core.presets import preset_config
from trainer.data.streaming import parse_stream_spec

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def learning_check():
    spec = importlib.util.spec_from_file_location("learning_check",
                                                  ROOT / "bench" / "learning_check.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("data_seed,seed", [(0, 0), (0, 2), (5, 1)])
def test_stream_is_the_datasets_world_under_another_seed(learning_check, data_seed, seed):
    a = argparse.Namespace(data_seed=data_seed, seed=seed, stream_chunk_scenes=32,
                           stream_samples_per_scene=40)
    spec = parse_stream_spec(learning_check.stream_spec(a))
    assert (spec.resolution, spec.chunk_scenes, spec.samples_per_scene) == \
        (learning_check.RESOLUTION, 32, 40)
    streamed = spec.generator.to_dict()
    generated = preset_config(learning_check.PRESET).to_dict()  # what generate() renders
    assert streamed["seed"] != data_seed  # scene rngs come from (seed, index): no test scene
    for key in ("scene", "trajectory", "materials"):
        assert streamed[key] == generated[key], key
    assert streamed["render"]["resolutions"] == (learning_check.RESOLUTION,) == \
        tuple(generated["render"]["resolutions"])
    out_s, out_g = streamed["output"], generated["output"]
    assert {k: v for k, v in out_s.items() if k != "split_fractions"} == \
        {k: v for k, v in out_g.items() if k != "split_fractions"}


def test_max_jump_reads_only_the_last_half(learning_check):
    curve = [(0, 1.0), (250, 2.0), (500, 1.0), (750, 1.1), (1000, 0.88)]
    assert learning_check.max_jump(curve) == pytest.approx(0.2)  # 1.1 -> 0.88; 2.0 is early
    assert learning_check.max_jump([(100, 1.0)]) is None
    assert learning_check.max_jump([]) is None


def test_goal_needs_all_three_metrics(learning_check):
    constant = {"abs_rel": 1.35, "rmse": 20.8, "a1": 0.29}
    good = {"abs_rel": 0.7, "rmse": 16.0, "a1": 0.35}
    assert learning_check.beats_goal(good, constant)
    # a network that shrinks every depth: Abs Rel far below, the other two worse than the constant
    assert not learning_check.beats_goal({"abs_rel": 0.76, "rmse": 28.4, "a1": 0.10}, constant)
    assert not learning_check.beats_goal({**good, "abs_rel": 0.9}, constant)
    assert not learning_check.beats_goal({**good, "rmse": 20.8}, constant)
    assert not learning_check.beats_goal({**good, "a1": 0.29}, constant)
