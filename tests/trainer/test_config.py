"""RunConfig: JSON round trip, CLI flags derived from the dataclasses, resume overrides."""

from __future__ import annotations

import json

import pytest

from stillbox_gen.boundary import UsageError
from trainer.config import ConfigError
from trainer.fit_args import build_fit_config
from trainer.methods import config_from_dict, run_config
from trainer.methods.supervised import SupervisedOptions


def test_json_round_trip():
    cfg = run_config(options=SupervisedOptions(stabilize=True, loss_weights=(1, 0, 0, 0, 0)))
    back = config_from_dict(json.loads(cfg.to_json()))
    assert back == cfg and isinstance(back.options.loss_weights, tuple)
    with pytest.raises(ConfigError, match="unknown config key"):
        config_from_dict({**cfg.to_dict(), "train": {"max_stepz": 3}})


def test_configs_saved_before_a_field_existed_keep_what_they_ran_with():
    saved = run_config(options=SupervisedOptions(loss="log_l1")).to_dict()
    del saved["options"]["loss"]  # a run saved before --loss existed trained with L1
    assert config_from_dict(saved).options.loss == "l1"
    assert config_from_dict({"method": "supervised"}).options == SupervisedOptions()
    explicit = run_config(options=SupervisedOptions(loss="log_l1")).to_dict()
    assert config_from_dict(explicit).options.loss == "log_l1"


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
    saved = run_config(options=SupervisedOptions(flips=False))
    saved = saved.replace(data=saved.data.__class__(root=str(fake_root), frame_shift=2))
    (run / "config.json").write_text(saved.to_json())
    cfg, _, resume = build_fit_config(["--out", str(run), "--resume", "--max-steps", "9"])
    assert resume and cfg.train.max_steps == 9
    assert cfg.data.frame_shift == 2 and cfg.options.flips is False


def test_fast_path_auto_by_default_fp32_flag_and_old_configs_keep_fp32(fake_root, tmp_path,
                                                                        monkeypatch):
    import torch

    from trainer import precision

    monkeypatch.delenv(precision.FAST_PATH_ENV, raising=False)  # the policy table decides
    out = ["--data", str(fake_root), "--out", str(tmp_path / "r")]
    cfg, _, _ = build_fit_config(out)
    assert (cfg.train.bf16, cfg.train.channels_last) == (None, None)  # auto
    assert config_from_dict(json.loads(cfg.to_json())) == cfg  # null round-trips
    cpu = torch.device("cpu")
    for flags, native in ((frozenset({"avx512f", "avx512_bf16"}), True),
                          (frozenset({"avx512f", "avx2"}), False)):  # whatever this CPU has
        monkeypatch.setattr(precision, "cpu_flags", lambda f=flags: f)
        auto, why = precision.resolve_fast_path(cfg.train, cpu, "supervised")
        assert auto.bf16 is auto.channels_last is native, why
    cfg, _, _ = build_fit_config([*out, "--fp32"])
    assert (cfg.train.bf16, cfg.train.channels_last) == (False, False)
    assert precision.resolve_fast_path(cfg.train, cpu, "supervised")[0] == cfg.train  # kept
    cfg, _, _ = build_fit_config([*out, "--bf16", "--no-channels-last"])
    assert (cfg.train.bf16, cfg.train.channels_last) == (True, False)
    with pytest.raises(UsageError, match="--fp32"):
        build_fit_config([*out, "--fp32", "--bf16"])
    # a config saved before "auto" existed has no such keys: it meant fp32
    old = run_config().to_dict()
    del old["train"]["bf16"], old["train"]["channels_last"]
    assert (config_from_dict(old).train.bf16, config_from_dict(old).train.channels_last) \
        == (False, False)
    (tmp_path / "old.json").write_text(json.dumps(old))
    cfg, _, _ = build_fit_config([*out, "--config", str(tmp_path / "old.json")])
    assert cfg.train.bf16 is False
    with pytest.raises(ConfigError, match="bf16"):
        config_from_dict({**run_config().to_dict(), "train": {"bf16": "maybe"}})
