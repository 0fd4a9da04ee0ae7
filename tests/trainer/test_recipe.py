"""The speed-run machinery: schedules fitted to steps or a time budget, the budget clock, weight
EMA (and its checkpoints), recipes, the log_l1_si loss, AdamW / SGD options, the validation pick
and ``fit --time-budget`` end to end."""

from __future__ import annotations

import json
import math

import pytest
import torch
import torch.nn as nn

from trainer.checkpoint import load_checkpoint
from trainer.cli import main
from trainer.config import ConfigError, OptimConfig
from trainer.ema import WeightEMA
from trainer.loop import build_optimizer, validation_line
from trainer.methods import config_from_dict, get_method, run_config
from trainer.methods.losses import multiscale_log_l1, multiscale_log_l1_si
from trainer.metrics import JOINT_DEPTH_SCORE, joint_depth_score
from trainer.recipes import DEFAULT_RECIPES, RECIPES, apply_recipe
from trainer.schedule import BudgetClock, lr_factor

FAST = ["--batch-size", "2", "--workers", "0", "--val-max-pairs", "4", "--log-every", "1",
        "--threads", "1"]


def test_schedules_fit_steps_and_time():
    cos = OptimConfig(schedule="cosine", warmup_steps=10)
    assert lr_factor(0, cos, 110) == pytest.approx(0.1)  # warm-up, in steps
    assert lr_factor(10, cos, 110) == pytest.approx(1.0)
    assert lr_factor(60, cos, 110) == pytest.approx(0.5)  # half way after warm-up
    assert lr_factor(110, cos, 110) == pytest.approx(0.0)
    lin = OptimConfig(schedule="linear", warmup_steps=10)
    assert lr_factor(60, lin, 110) == pytest.approx(0.5)
    # a budgeted run: the time fraction drives the decay when it is ahead of the steps
    assert lr_factor(20, lin, 10**9, time_fraction=0.75) == pytest.approx(0.25)
    assert lr_factor(20, cos, 10**9, time_fraction=1.0) == pytest.approx(0.0)
    assert lr_factor(20, OptimConfig(), 10**9, time_fraction=0.9) == 1.0  # constant stays


def test_budget_clock_counts_across_resumes():
    now = [100.0]
    clock = BudgetClock(60.0, already_s=20.0, now=lambda: now[0])
    assert clock.elapsed() == 20.0 and not clock.spent()  # not started: the saved part only
    clock.start()
    now[0] += 30.0
    assert clock.fraction() == pytest.approx(50 / 60) and not clock.spent()
    now[0] += 10.0
    assert clock.spent()
    none = BudgetClock(0.0, now=lambda: now[0])
    none.start()
    now[0] += 1e6
    assert not none.spent() and none.fraction() == 0.0


def test_ema_averages_weights_and_copies_counters():
    net = nn.Sequential(nn.Linear(2, 2), nn.BatchNorm1d(2))
    ema = WeightEMA({"n": net}, decay=0.5)
    before = ema.models["n"][0].weight.clone()
    with torch.no_grad():
        net[0].weight.add_(1.0)
        net[1].num_batches_tracked.fill_(7)
    assert ema.decay_at(1) == pytest.approx(2 / 11)  # the warm-up decay, below 0.5
    ema.update({"n": net}, step=100)  # decay 0.5 by then
    torch.testing.assert_close(ema.models["n"][0].weight, before + 0.5)
    assert int(ema.models["n"][1].num_batches_tracked) == 7
    assert not any(p.requires_grad for p in ema.models["n"].parameters())
    with pytest.raises(ValueError):
        WeightEMA({"n": net}, decay=1.0)


def test_log_l1_si_adds_the_spread_that_no_scale_removes():
    t = torch.full((2, 8, 8), 10.0)
    t[:, :4] = 20.0
    preds = [t * 1.5]  # right up to a scale: no spread, so the same as log L1
    same = multiscale_log_l1_si(preds, t, (1.0,))
    assert same == pytest.approx(float(multiscale_log_l1(preds, t, (1.0,))), abs=1e-4)
    bent = [torch.where(t > 15, t * 2.0, t * 1.0)]  # right in one half, wrong in the other
    assert float(multiscale_log_l1_si(bent, t, (1.0,))) > float(
        multiscale_log_l1(bent, t, (1.0,))) + 0.1


def test_optimizers():
    p = [nn.Parameter(torch.ones(3))]
    assert isinstance(build_optimizer(p, OptimConfig(optimizer="adamw", weight_decay=0.1),
                                      torch.device("cpu")), torch.optim.AdamW)
    sgd = build_optimizer(p, OptimConfig(optimizer="sgd", nesterov=True), torch.device("cpu"))
    assert sgd.param_groups[0]["nesterov"] is True
    with pytest.raises(ConfigError, match="nesterov"):
        run_config(optim=OptimConfig(optimizer="sgd", nesterov=True, dampening=0.9)).validate()
    with pytest.raises(ConfigError, match="ema_decay"):
        run_config(optim=OptimConfig(ema_decay=1.0)).validate()


def test_recipes_apply_record_and_round_trip():
    for method, names in RECIPES.items():
        assert "original" in names and DEFAULT_RECIPES[method] in names
        for name in names:
            cfg = apply_recipe(run_config(method), name)
            assert cfg.recipe == name
            assert config_from_dict(json.loads(cfg.to_json())) == cfg
    # sr4 is sr3 with log-depth heads, nothing else
    sr3, sr4 = (apply_recipe(run_config("supervised"), n) for n in ("sr3", "sr4"))
    assert (sr3.model.depth_activation, sr4.model.depth_activation) == ("elu", "exp")
    assert sr4.replace(recipe="sr3", model=sr3.model) == sr3
    orig = apply_recipe(run_config("supervised"), "original")
    assert (orig.optim.optimizer, orig.optim.lr, orig.options.loss,
            orig.model.head_init_depth) == ("sgd", 0.01, "l1", 0.0)
    # the project's own first recipe is the config defaults
    assert apply_recipe(run_config("supervised"), "v1") == run_config("supervised").replace(
        recipe="v1")
    with pytest.raises(ConfigError, match="nope"):
        apply_recipe(run_config(), "nope")
    # configs saved before recipes existed read as "" (no named recipe)
    old = run_config().to_dict()
    del old["recipe"]
    assert config_from_dict(old).recipe == ""


def test_validation_picks_on_the_three_metrics_together():
    for name in ("supervised", "unsupervised", "sfmlearner"):
        assert get_method(name).best_metric == JOINT_DEPTH_SCORE == "abs_rel_rmse_per_a1"
    # the sr3 seed-0 record run's val metrics at steps 1000 and 2037: RMSE log all but level
    # (0.6505 vs 0.6510), Abs Rel better at 1000, RMSE and d<1.25 better at the end
    mid = {"abs_rel": 0.668, "rmse": 17.26, "a1": 0.284}
    end = {"abs_rel": 0.735, "rmse": 16.90, "a1": 0.324}
    assert joint_depth_score(end) < joint_depth_score(mid)
    # a lower Abs Rel bought by shrinking far depths: RMSE and d<1.25 much worse
    shrunk = {"abs_rel": 0.40, "rmse": 30.0, "a1": 0.05}
    assert joint_depth_score(shrunk) > joint_depth_score(mid)
    # no pixel within 25 % still ranks by the other two (a best.pt early in a run)
    none_close = joint_depth_score({"abs_rel": 0.5, "rmse": 9.0, "a1": 0.0})
    assert none_close == pytest.approx(0.5 * 9.0 / 1e-3)
    assert none_close < joint_depth_score({"abs_rel": 0.5, "rmse": 10.0, "a1": 0.0})
    assert joint_depth_score({"abs_rel": 0.5, "photo": 0.1}) is None
    assert joint_depth_score(mid) == pytest.approx(0.668 * 17.26 / 0.284)
    line = validation_line(5, {"mae": 3.0, "rmse_log": 0.5, "a1": 0.4, "rmse": 9.0,
                               "abs_rel": 0.3}, "rmse_log")
    assert line.startswith("val step 5: abs_rel 0.3, rmse 9, a1 0.4, rmse_log 0.5, mae 3")


def test_fit_recipe_flag_and_resume_refusal(fake_root, tmp_path, capsys):
    run = tmp_path / "orig"
    assert main(["fit", "--data", str(fake_root), "--out", str(run), "--recipe", "original",
                 "--lr", "0.005", "--max-steps", "1", "--val-every", "1", *FAST]) == 0
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["recipe"] == "original" and cfg["optim"]["optimizer"] == "sgd"
    assert cfg["optim"]["lr"] == 0.005  # a flag wins over the recipe
    assert main(["fit", "--out", str(run), "--resume", "--recipe", "v1"]) == 2
    assert "--recipe starts a new run" in capsys.readouterr().err
    fresh = tmp_path / "v1"
    assert main(["fit", "--data", str(fake_root), "--out", str(fresh), "--max-steps", "1",
                 "--val-every", "1", *FAST]) == 0
    assert json.loads((fresh / "config.json").read_text())["recipe"] == DEFAULT_RECIPES[
        "supervised"]


def test_time_budget_stops_cleanly_with_ema_and_resumes(fake_root, tmp_path, capsys):
    run = tmp_path / "budget"
    # a budget of 0.6 s: a few steps at most, whatever the machine; without --max-steps the
    # budget alone ends the run
    argv = ["fit", "--data", str(fake_root), "--out", str(run), "--time-budget", "0.01",
            "--val-every", "100000", "--ckpt-every", "100000",
            "--ema-decay", "0.9", "--schedule", "cosine", "--warmup-steps", "0", *FAST]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "time budget 0.01 min" in out and "val step" in out and "rmse_log" in out
    assert json.loads((run / "config.json").read_text())["train"]["max_steps"] == 10**9
    last, best = (load_checkpoint(run / n) for n in ("last.pt", "best.pt"))
    steps = last["step"]
    assert 1 <= steps < 100000 and best["step"] == steps
    assert last["extra"]["train_seconds"] >= 0.6
    raw = last["extra"]["raw_models"]["depthnet"]  # trained weights beside the EMA ones
    w = "conv1.0.weight"
    assert not torch.equal(raw[w], last["models"]["depthnet"][w])
    rows = (run / "metrics.csv").read_text()
    for tag in ("val/abs_rel", "val/rmse", "val/a1", "val/rmse_log"):
        assert tag in rows
    val = {r.split(",")[1][4:]: float(r.split(",")[2]) for r in rows.splitlines()
           if r.split(",")[1].startswith("val/")}
    # best.pt's score is the product of the validation MEANS (a1 may be 0 on this fake data)
    want = val["abs_rel"] * val["rmse"] / max(val["a1"], 1e-3)
    assert val[JOINT_DEPTH_SCORE] == pytest.approx(want, rel=1e-5)
    lr = [float(r.split(",")[2]) for r in rows.splitlines() if ",train/lr," in r]
    assert lr[-1] < lr[0] or len(lr) == 1  # the cosine decays with the time used
    # a resumed run whose budget is spent stops at once (and says where it is)
    assert main(["fit", "--out", str(run), "--resume"]) == 0
    assert load_checkpoint(run / "last.pt")["step"] == steps
    assert math.isfinite(load_checkpoint(run / "best.pt")["best"])


def test_ema_run_resumes_exactly(fake_root, tmp_path):
    common = ["--data", str(fake_root), "--val-every", "100", "--ema-decay", "0.9", *FAST]
    assert main(["fit", "--out", str(tmp_path / "a"), "--max-steps", "4", *common]) == 0
    assert main(["fit", "--out", str(tmp_path / "b"), "--max-steps", "2", *common]) == 0
    assert main(["fit", "--out", str(tmp_path / "b"), "--resume", "--max-steps", "4"]) == 0
    a, b = (load_checkpoint(tmp_path / r / "last.pt") for r in "ab")
    w = "conv1.0.weight"
    for sa, sb in ((a["models"], b["models"]),  # the EMA weights
                   (a["extra"]["raw_models"], b["extra"]["raw_models"])):  # the trained ones
        torch.testing.assert_close(sb["depthnet"][w], sa["depthnet"][w], rtol=1e-5, atol=1e-6)
    assert not torch.equal(a["models"]["depthnet"][w], a["extra"]["raw_models"]["depthnet"][w])


def test_chunked_run_keeps_one_schedule_with_schedule_steps(fake_root, tmp_path):
    """Chunks of --resume with a rising --max-steps and --schedule-steps set to the total give
    the LRs of one unchunked run; without it, each chunk's cosine ends at LR 0."""
    common = ["--data", str(fake_root), "--val-every", "100", "--schedule", "cosine",
              "--warmup-steps", "0", "--lr", "1e-3", *FAST]

    def lrs(run):
        rows = (run / "metrics.csv").read_text().splitlines()
        return [float(r.split(",")[2]) for r in rows if ",train/lr," in r]

    one, chunked, naive = (tmp_path / n for n in ("one", "chunked", "naive"))
    assert main(["fit", "--out", str(one), "--max-steps", "4", *common]) == 0
    for out, extra in ((chunked, ["--schedule-steps", "4"]), (naive, [])):
        assert main(["fit", "--out", str(out), "--max-steps", "2", *common, *extra]) == 0
        assert main(["fit", "--out", str(out), "--resume", "--max-steps", "4"]) == 0
    assert len(lrs(one)) == 4
    assert lrs(chunked) == pytest.approx(lrs(one))
    assert lrs(naive) != pytest.approx(lrs(one))  # the old behaviour: the cosine restarted
    a, b = (load_checkpoint(r / "last.pt") for r in (one, chunked))
    w = "conv1.0.weight"
    torch.testing.assert_close(b["models"]["depthnet"][w], a["models"]["depthnet"][w])
