"""Checkpoints written before the Method/eval refactor (CHANGELOG.md) still load, and new ones keep
their layout.

``assets/checkpoint_layout_v1.json`` was recorded from checkpoints that the code BEFORE the
refactor wrote (``fit``'s config of each method, ``save_checkpoint`` with optimiser state):
top-level keys, the whole saved run config, every model's tensor names and shapes. A
checkpoint is rebuilt from it byte for byte in that layout and must load into the current
methods' models (strictly), give the same run config back, and evaluate; a checkpoint saved
now must have exactly the recorded layout.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
import torch

from trainer.checkpoint import config_from_checkpoint, load_checkpoint, load_models, save_checkpoint
from trainer.methods import get_method


def _json(x):
    """As JSON holds it (tuples become lists)."""
    return json.loads(json.dumps(x))


LAYOUT = json.loads((Path(__file__).parent / "assets" / "checkpoint_layout_v1.json").read_text())

# Config fields added after v1, with the value a v1 run gets when loaded (the behaviour it had:
# every one is "off"), and values whose JSON form changed (docs/training.md, "Data": the supervised
# `stabilize` boolean became auto|on|off; false = "off", true = "on"). Nothing else may differ.
ADDED_SINCE_V1 = {
    "optim": {"depthnet_lr_scale": 1.0, "warmup_posenet": 0,
              # the speed-run options (docs/speedrun.md): SGD options, weight EMA (off), no
              # named recipe
              "dampening": 0.0, "nesterov": False, "ema_decay": 0.0},
    # a time budget (none); the schedule's own length (0 = max_steps: a v1 run's schedule)
    "train": {"time_budget_min": 0.0, "schedule_steps": 0},
    # the heads' activation (docs/speedrun.md): ELU + 1, the only one before
    "model": {"depth_activation": "elu"},
    "options": {"unsupervised": {"supervise_depth": False, "depth_loss_weight": 1.0},
                # exact training gaps (docs/speedrun.md): off, the 2017 draw
                "supervised": {"min_gap": 0, "max_gap": 0}},
    "top": {"recipe": ""},
}
UPGRADED_SINCE_V1 = {"supervised": {"stabilize": {False: "off", True: "on"}}}


def _as_loaded_now(config: dict, method: str) -> dict:
    """A v1 config as the current code loads it back (see ADDED_SINCE_V1)."""
    cfg = copy.deepcopy(config)
    cfg["optim"].update(ADDED_SINCE_V1["optim"])
    cfg["train"].update(ADDED_SINCE_V1["train"])
    cfg["model"].update(ADDED_SINCE_V1["model"])
    cfg.update(ADDED_SINCE_V1["top"])
    if isinstance(cfg.get("options"), dict):
        cfg["options"].update(ADDED_SINCE_V1["options"].get(method, {}))
        for key, values in UPGRADED_SINCE_V1.get(method, {}).items():
            cfg["options"][key] = values[cfg["options"][key]]
    return cfg


def _old_checkpoint(path: Path, method: str, root: Path, options="as saved") -> dict:
    """Write a checkpoint in the recorded v1 layout (random weights of the recorded shapes)."""
    rec = LAYOUT[method]
    cfg = copy.deepcopy(rec["config"])
    cfg["data"]["root"] = str(root)
    cfg["data"]["workers"] = 0
    if options != "as saved":
        cfg["options"] = options
    gen = torch.Generator().manual_seed(0)
    models = {n: {k: (torch.zeros(s, dtype=torch.int64) if k.endswith("num_batches_tracked")
                      else torch.randn(s, generator=gen) * 0.01) for k, s in sd.items()}
              for n, sd in rec["models"].items()}
    for sd in models.values():  # positive variances, as BatchNorm keeps them
        for k in sd:
            if k.endswith("running_var"):
                sd[k] = sd[k].abs() + 1.0
    state = {"format": rec["format"], "method": rec["method"], "config": cfg,
             "step": rec["step"], "best": 0.5, "models": models, "optimizer": None,
             "scheduler": None, "extra": {}}
    assert sorted(state) == rec["keys"]
    torch.save(state, path)
    return state


@pytest.mark.parametrize("method", ["supervised", "unsupervised"])
def test_a_v1_checkpoint_loads_into_the_current_models(tmp_path, fake_root, method):
    saved = _old_checkpoint(tmp_path / "old.pt", method, fake_root)
    state = load_checkpoint(tmp_path / "old.pt")
    cfg = config_from_checkpoint(state)
    assert cfg.method == method
    # nothing dropped or renamed; new fields only at the values that mean the old behaviour
    assert _json(cfg.to_dict()) == _as_loaded_now(saved["config"], method)
    models = get_method(method).build_models(cfg)
    assert load_models(state, models) == sorted(LAYOUT[method]["models"])
    for name, model in models.items():
        for k, v in model.state_dict().items():
            assert torch.equal(v, saved["models"][name][k].to(v.dtype)), (name, k)


def test_a_v1_checkpoint_evaluates(tmp_path, fake_root):
    from trainer.eval.evaluate import evaluate

    _old_checkpoint(tmp_path / "old.pt", "supervised", fake_root)
    res = evaluate(tmp_path / "old.pt", fake_root, "test", device="cpu")
    assert res["method"] == "supervised" and res["pairs"] > 0
    assert res["pose_scale"]["images"] > 0 and res["gt_scale"]["images"] > 0


@pytest.mark.parametrize("method", ["supervised", "unsupervised"])
def test_v1_checkpoints_without_options_get_the_method_defaults(tmp_path, fake_root, method):
    _old_checkpoint(tmp_path / "old.pt", method, fake_root, options=None)
    cfg = config_from_checkpoint(load_checkpoint(tmp_path / "old.pt"))
    assert cfg.options == get_method(method).options_class()


@pytest.mark.parametrize("method", ["supervised", "unsupervised"])
def test_checkpoints_saved_now_keep_the_v1_layout(tmp_path, fake_root, method):
    rec = LAYOUT[method]
    _old_checkpoint(tmp_path / "old.pt", method, fake_root)
    cfg = config_from_checkpoint(load_checkpoint(tmp_path / "old.pt"))
    models = get_method(method).build_models(cfg)
    opt = torch.optim.Adam([p for m in models.values() for p in m.parameters()])
    save_checkpoint(tmp_path / "new.pt", cfg=cfg, models=models, step=5, best=0.5,
                    optimizer=opt)
    raw = torch.load(tmp_path / "new.pt", weights_only=True)
    assert sorted(raw) == rec["keys"] and raw["format"] == rec["format"]
    expected = _as_loaded_now(rec["config"], method)
    expected["data"].update(root=str(fake_root), workers=0)
    assert _json(raw["config"]) == expected
    assert {n: {k: list(v.shape) for k, v in sd.items()} for n, sd in raw["models"].items()} \
        == rec["models"]
    assert sorted(raw["optimizer"]) == rec["optimizer_keys"]


@pytest.mark.parametrize("saved", [False, True])
def test_a_v1_stabilize_boolean_means_what_it_meant(tmp_path, fake_root, saved):
    """v1 supervised runs saved `stabilize` as a boolean: false = raw pairs, true = GT-
    stabilised pairs, for training (options.stabilized) and for eval --stabilize auto."""
    options = {**LAYOUT["supervised"]["config"]["options"], "stabilize": saved}
    state = _old_checkpoint(tmp_path / "old.pt", "supervised", fake_root, options=options)
    cfg = config_from_checkpoint(load_checkpoint(tmp_path / "old.pt"))
    assert cfg.options.stabilize == ("on" if saved else "off")
    assert cfg.options.stabilized is saved
    ev = get_method("supervised").eval_models(load_checkpoint(tmp_path / "old.pt"), cfg,
                                              torch.device("cpu"))
    assert ev.stabilize is saved and state["config"]["options"]["stabilize"] is saved
