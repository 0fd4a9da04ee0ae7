"""Checkpoint round trips: identical outputs from plain, DataParallel and DDP-style dicts."""

from __future__ import annotations

import pytest
import torch
import torch.nn as nn

from trainer.checkpoint import (
    CheckpointError,
    clean_state_dict,
    config_from_checkpoint,
    load_checkpoint,
    load_models,
    save_checkpoint,
)
from trainer.methods import run_config
from trainer.methods.supervised import SupervisedOptions
from trainer.models import DepthNet


@pytest.fixture(scope="module")
def trained_net():
    torch.manual_seed(0)
    net = DepthNet(batch_norm=True)
    net.train()
    with torch.no_grad():  # move BN running stats away from their init values
        net(torch.rand(4, 6, 64, 64))
    return net.eval()


def _out(net, x):
    with torch.no_grad():
        return net(x)[0]


def test_round_trip_identical_outputs(tmp_path, trained_net):
    cfg = run_config(options=SupervisedOptions(stabilize=True))
    path = tmp_path / "c.pt"
    save_checkpoint(path, cfg=cfg, models={"depthnet": nn.DataParallel(trained_net)}, step=7)
    state = load_checkpoint(path)
    assert state["step"] == 7 and not any(k.startswith("module.")
                                          for k in state["models"]["depthnet"])
    assert config_from_checkpoint(state) == cfg
    fresh = DepthNet(batch_norm=True).eval()
    load_models(state, {"depthnet": fresh})
    x = torch.rand(2, 6, 64, 64)
    assert torch.equal(_out(fresh, x), _out(trained_net, x))


@pytest.mark.parametrize("prefix", ["module.", "module._orig_mod."])
def test_prefixed_raw_state_dicts_load(tmp_path, trained_net, prefix):
    sd = {prefix + k: v for k, v in trained_net.state_dict().items()}
    torch.save({"state_dict": sd, "epoch": 3}, tmp_path / "old.pt")  # 2017-code layout
    state = load_checkpoint(tmp_path / "old.pt")
    assert state["config"]["model"]["batch_norm"] is True
    fresh = DepthNet(batch_norm=True).eval()
    load_models(state, {"depthnet": fresh})
    x = torch.rand(1, 6, 64, 64)
    assert torch.equal(_out(fresh, x), _out(trained_net, x))
    assert clean_state_dict({"module.a": 1}) == {"a": 1}


def test_bad_checkpoints(tmp_path, trained_net):
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save(trained_net.state_dict(), tmp_path / "bn.pt")
    with pytest.raises(CheckpointError, match="does not fit"):
        load_models(load_checkpoint(tmp_path / "bn.pt"), {"depthnet": DepthNet(batch_norm=False)})
