"""RunConfig: JSON round trip, CLI flags derived from the dataclasses, resume overrides."""

from __future__ import annotations

import json

import pytest

from trainer.config import ConfigError, RunConfig
from trainer.fit_args import build_fit_config
from trainer.methods.supervised import SupervisedOptions


def test_json_round_trip():
    cfg = RunConfig(options=SupervisedOptions(stabilize=True, loss_weights=(1, 0, 0, 0, 0)))
    back = RunConfig.from_dict(json.loads(cfg.to_json()))
    assert back == cfg and isinstance(back.options.loss_weights, tuple)
    with pytest.raises(ConfigError, match="unknown config key"):
        RunConfig.from_dict({**cfg.to_dict(), "train": {"max_stepz": 3}})


def test_configs_saved_before_a_field_existed_keep_what_they_ran_with():
    saved = RunConfig(options=SupervisedOptions(loss="log_l1")).to_dict()
    del saved["options"]["loss"]  # a run saved before --loss existed trained with L1
    assert RunConfig.from_dict(saved).options.loss == "l1"
    assert RunConfig.from_dict({"method": "supervised"}).options == SupervisedOptions()
    explicit = RunConfig(options=SupervisedOptions(loss="log_l1")).to_dict()
    assert RunConfig.from_dict(explicit).options.loss == "log_l1"


def test_flags_map_to_fields(fake_root, tmp_path):
    cfg, run, resume = build_fit_config([
        "--data", str(fake_root), "--out", str(tmp_path / "r"), "--max-steps", "7",
        "--no-flips", "--stabilize", "--betas", "0.8", "0.9", "--optimizer", "sgd", "--bf16",
        "--frame-shift", "2", "--no-batch-norm"])
    assert (cfg.train.max_steps, cfg.train.bf16, cfg.optim.optimizer) == (7, True, "sgd")
    assert cfg.optim.betas == (0.8, 0.9) and cfg.data.frame_shift == 2
    assert cfg.options.flips is False and cfg.options.stabilize == "on"  # bare --stabilize
    assert cfg.options.stabilized is True
    assert cfg.model.batch_norm is False and cfg.train.batch_size == 32  # untouched default
    assert run == tmp_path / "r" and resume is False


def test_resume_keeps_saved_config_and_applies_given_flags(fake_root, tmp_path):
    run = tmp_path / "r"
    run.mkdir()
    saved = RunConfig(options=SupervisedOptions(flips=False))
    saved = saved.replace(data=saved.data.__class__(root=str(fake_root), frame_shift=2))
    (run / "config.json").write_text(saved.to_json())
    cfg, _, resume = build_fit_config(["--out", str(run), "--resume", "--max-steps", "9"])
    assert resume and cfg.train.max_steps == 9
    assert cfg.data.frame_shift == 2 and cfg.options.flips is False
