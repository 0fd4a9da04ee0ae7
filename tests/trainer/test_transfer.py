"""Pretraining and fine-tuning (docs/transfer.md): supervised --stabilize auto, D+O pretraining
(--supervise-depth), --init of both networks, the fine-tune controls (trainer.finetune) and ``study
transfer``. Tiny 32 px data."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from fixtures import write_box_root, write_footage_folder

from trainer.checkpoint import load_checkpoint
from trainer.config import ConfigError, DataConfig, ModelConfig, OptimConfig, RunConfig, TrainConfig
from trainer.data.pairs import normalized_target
from trainer.finetune import init_models
from trainer.fit_args import build_fit_config
from trainer.loop import fit
from trainer.methods import get_method, run_config
from trainer.methods.depth_supervision import nominal_depth_target
from trainer.methods.unsupervised import UnsupervisedMethod, UnsupervisedOptions

TR = TrainConfig(max_steps=2, batch_size=2, val_every=100, ckpt_every=100, image_every=0,
                 device="cpu", threads=1, log_every=1)


@pytest.fixture(scope="module")
def box32(tmp_path_factory):
    """4 rotating box scenes (3 train, 1 val), 5 frames, 32 px, with depth."""
    return write_box_root(tmp_path_factory.mktemp("box32") / "32", n_scenes=4, size=32)


def _do_cfg(root, **train) -> RunConfig:
    return run_config(method="unsupervised", data=DataConfig(root=str(root), workers=0),
                     train=dataclasses.replace(TR, **train),
                     options=UnsupervisedOptions(supervise_depth=True,
                                                 supervise_rotation=True)).validate()


@pytest.fixture(scope="module")
def do_ckpt(box32, tmp_path_factory):
    """A D+O checkpoint pretrained briefly (20 steps at lr 1e-3: val Abs Rel ~0.05)."""
    run = tmp_path_factory.mktemp("do") / "run"
    fit(_do_cfg(box32, max_steps=20, batch_size=4).replace(optim=OptimConfig(lr=1e-3)), run)
    return run / "last.pt"


# ----------------------------------------------------------------------------- stabilize auto


def test_stabilize_flags_and_auto_resolution(fake_root, fake_rot_root):
    def opts(*flags, root=fake_rot_root):
        cfg, _, _ = build_fit_config(["--out", "/nonexistent/r", "--data", str(root), *flags])
        return cfg

    assert opts().options.stabilize == "auto"  # the default
    assert opts("--stabilize").options.stabilize == "on"  # the old bare flag keeps its meaning
    assert opts("--no-stabilize").options.stabilize == "off"
    assert opts("--stabilize", "off").options.stabilized is False
    said = []
    m = get_method("supervised")
    on = m.resolve_config(opts(), say=said.append)
    off = m.resolve_config(opts(root=fake_root), say=said.append)
    assert (on.options.stabilize, off.options.stabilize) == ("on", "off")
    assert len(said) == 2 and "has rotation" in said[0] and "has no rotation" in said[1]
    assert m.resolve_config(opts("--no-stabilize"), say=said.append).options.stabilize == "off"
    assert len(said) == 2  # said only when auto was resolved


def test_fit_saves_the_resolved_stabilize(fake_rot_root, tmp_path, capsys):
    cfg = run_config(data=DataConfig(root=str(fake_rot_root), workers=0, val_max_pairs=2),
                    train=dataclasses.replace(TR, max_steps=0)).validate()
    fit(cfg, tmp_path / "r")  # no step: config.json is written before training
    saved = json.loads((tmp_path / "r" / "config.json").read_text())
    assert saved["options"]["stabilize"] == "on"
    assert capsys.readouterr().out.count("--stabilize auto") == 1


# ----------------------------------------------------------------------------- D+O


def test_depth_target_is_the_supervised_target(box32):
    cfg = _do_cfg(box32)
    train, _ = UnsupervisedMethod().train_datasets(cfg)
    s = train[3]
    batch = type(s)(*[x[None] for x in s])
    got = nominal_depth_target(batch, 0.3, 100.0)[0].numpy()
    poses = s.poses.double().numpy()
    disp = np.linalg.norm(poses[int(s.ref), :3, 3] - poses[int(s.tgt), :3, 3])
    want = normalized_target(s.depth[int(s.tgt), 0].numpy(), disp, 0.3, 100.0)
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_supervise_depth_trains_depthnet_on_gt(box32, tmp_path):
    cfg = _do_cfg(box32)
    m = UnsupervisedMethod()
    train, _ = m.train_datasets(cfg)
    batch = next(iter(torch.utils.data.DataLoader(train, batch_size=2)))
    torch.manual_seed(0)
    models = m.build_models(cfg)
    loss, logs = m.training_step(models, batch, cfg)
    plain = dataclasses.replace(cfg.options, supervise_depth=False)
    loss0, _ = m.training_step(models, batch, cfg.replace(options=plain))
    assert float(logs["depth_loss"]) > 0
    total = float(loss0.detach()) + float(logs["depth_loss"])
    assert float(loss.detach()) == pytest.approx(total, rel=1e-4)
    footage = write_footage_folder(tmp_path / "f", box32)
    with pytest.raises(ConfigError, match="supervise-depth needs GT depth"):
        m.train_datasets(_do_cfg(footage))


# ----------------------------------------------------------------------------- --init, fine-tune


def test_init_from_a_do_checkpoint_restores_both_networks_exactly(do_ckpt, box32):
    state = load_checkpoint(do_ckpt)
    cfg = _do_cfg(box32)
    torch.manual_seed(123)  # another init than the checkpoint's
    models = UnsupervisedMethod().build_models(cfg)
    said = []
    assert init_models(models, do_ckpt, say=said.append) == ["depthnet", "posenet"]
    assert "random" not in said[0]
    for name in ("depthnet", "posenet"):
        sd = models[name].state_dict()
        assert sd.keys() == state["models"][name].keys()
        for k, v in sd.items():
            assert torch.equal(v, state["models"][name][k]), (name, k)


def test_warmup_keeps_depthnet_exactly_and_trains_posenet(do_ckpt, box32, tmp_path):
    footage = write_footage_folder(tmp_path / "f", box32)
    cfg = run_config(method="unsupervised", data=DataConfig(root=str(footage), workers=0),
                    model=ModelConfig(freeze_bn=True), optim=OptimConfig(warmup_posenet=2),
                    train=TR, init=str(do_ckpt)).validate()
    fit(cfg, tmp_path / "ft")
    before, after = load_checkpoint(do_ckpt)["models"], load_checkpoint(tmp_path / "ft" /
                                                                          "last.pt")["models"]
    for k, v in before["depthnet"].items():  # weights AND BatchNorm statistics
        assert torch.equal(v, after["depthnet"][k]), k
    assert any(not torch.equal(v, after["posenet"][k]) for k, v in before["posenet"].items())


def _val_abs_rel(ckpt, root) -> tuple[float, float]:
    """(GT-median, pose-scale) Abs Rel on every scene of ``root`` (PoseNet-stabilised), by
    the study's scoring (trainer.studies.transfer.score)."""
    import argparse

    from stillbox_gen.dataset.index import open_resolution_root
    from trainer.studies.transfer import score

    seqs = open_resolution_root(root).sequences(None)
    r = score(f"x={ckpt}", seqs, argparse.Namespace(device="cpu", batch_size=4),
              ("posenet_stabilized",))["aggregate"]["posenet_stabilized"]
    return r["gt_scale"]["abs_rel"], r["pose_scale"]["abs_rel"]


def test_first_fine_tune_steps_keep_the_pretrained_depth(do_ckpt, tmp_path):
    """Fine-tuning the D+O checkpoint on footage of other scenes with the study's recipe
    (--freeze-bn --warmup-posenet --depthnet-lr-scale 0.1): after 6 steps the target's Abs Rel
    moved by < 15 % under both scales. (Measured on this set, 10 steps from a 60-step
    pretraining: plain fine-tuning doubled the pose-scale Abs Rel, 0.037 -> 0.075; the recipe
    0.037 -> 0.042.)"""
    target = write_box_root(tmp_path / "t" / "32", n_scenes=3, size=32, seed=5, rotation=0.2)
    footage = write_footage_folder(tmp_path / "f", target)
    start = _val_abs_rel(do_ckpt, target)
    cfg = run_config(method="unsupervised", data=DataConfig(root=str(footage), workers=0),
                    model=ModelConfig(freeze_bn=True),
                    optim=OptimConfig(warmup_posenet=2, depthnet_lr_scale=0.1),
                    train=dataclasses.replace(TR, max_steps=6, batch_size=4),
                    init=str(do_ckpt)).validate()
    fit(cfg, tmp_path / "ft")
    after = _val_abs_rel(tmp_path / "ft" / "last.pt", target)
    assert 0 < start[1] < 0.5, start  # the checkpoint is a usable DepthNet
    for s, a in zip(start, after, strict=True):
        assert abs(a - s) < 0.15 * s, (start, after)
    moved = load_checkpoint(tmp_path / "ft" / "last.pt")["models"]["depthnet"]["conv1.0.weight"]
    assert not torch.equal(moved, load_checkpoint(do_ckpt)["models"]["depthnet"][
        "conv1.0.weight"])  # DepthNet did train after the warm-up


def test_depthnet_lr_scale_makes_two_groups():
    from trainer.finetune import param_groups

    models = UnsupervisedMethod().build_models(run_config(method="unsupervised"))
    flat = param_groups(models, OptimConfig())
    groups = param_groups(models, OptimConfig(lr=1e-3, depthnet_lr_scale=0.1))
    assert isinstance(flat, list) and not isinstance(flat[0], dict)
    assert [g["lr"] for g in groups] == pytest.approx([1e-4, 1e-3])
    assert len(groups[0]["params"]) == len(list(models["depthnet"].parameters()))
    with pytest.raises(ConfigError, match="warmup_posenet"):
        run_config(optim=OptimConfig(warmup_posenet=-1)).validate()


# ----------------------------------------------------------------------------- study transfer


def test_transfer_study_writes_everything_and_reuses_finished_runs(tmp_path, monkeypatch):
    from trainer import loop
    from trainer.studies import transfer, transfer_report

    # the quick budget: 6 source / 10 target scenes of 4 frames at 32 px, 1 pretraining step,
    # 2 steps per row, curve every 2, batch 2
    argv = ["--out", str(tmp_path / "s"), "--renderer", "fake", "--budget", "quick",
            "--finetune-args", "--freeze-bn --warmup-posenet 1"]
    res = transfer.run_study(transfer.parse_args(argv))
    out = tmp_path / "s"
    assert res["setup"]["budget"]["name"] == "quick" and res["setup"]["steps"] == 2
    saved = json.loads((out / "study_config.json").read_text())["args"]
    assert saved["budget"] == "quick" and saved["source_scenes"] == 6
    for f in ("study_config.json", "results.json", "results.csv", "report.md",
              "transfer_curves.png"):
        assert (out / f).stat().st_size > 0, f
    rows = {(r["row"], r["stabilization"], r["scale"]) for r in res["rows"]}
    assert len(rows) == len(res["rows"]) == 12  # 5 rows, source-only in both modes, 2 scales
    assert all(r["images"] > 0 and r["abs_rel"] > 0 for r in res["rows"])
    assert set(res["per_scene"]) == {r.name for r in transfer.ROWS}
    assert len(res["per_scene"]["t"]) == res["setup"]["test_scenes"] >= 1
    steps = {n: [p["step"] for p in c] for n, c in res["curves"].items()}
    assert steps == {"s_t": [0, 2], "s_t_o": [0, 2], "t": [2], "t_o": [2]}
    footage = out / "target_footage"
    assert not list(footage.glob("*/*.npy")) and not list(footage.glob("*/poses.txt"))
    assert list(footage.glob("*/orientation.txt")) and not (footage / "test.txt").exists()
    report = (out / "report.md").read_text()
    assert "| S (D+O) → T (O) |" in report and "95 % intervals" in report
    for r in res["rows"]:  # a bootstrap interval over the test scenes, around the estimate
        lo, hi = r["ci95"]["abs_rel"]
        assert 0 < lo <= hi
        assert lo - 1e-9 <= r["abs_rel"] <= hi + 1e-9
    for n in ("s_t", "t_o"):  # every trained row ran the same budget
        assert load_checkpoint(out / "runs" / n / "last.pt")["step"] == 2
    # every row names its checkpoint's recipe, in results.csv and in the report's tables
    recipes = {n: load_checkpoint(out / "runs" / ("pretrain" if n == "source_only" else n) /
                                  "last.pt")["config"]["recipe"] for n in res["per_scene"]}
    assert all(recipes.values())
    with open(out / "results.csv", newline="") as f:
        import csv

        table = list(csv.DictReader(f))
    assert all(r["recipe"] == recipes[r["row"]] for r in table)
    assert f"| S (D+O) → T (O) | {recipes['s_t_o']} | IMU (GT) |" in report
    # the constant beside each row, and the intervals over scenes (not images): the 95 %
    # interval of the constant, from the per-image-median constant of each row's pairs
    for r in res["rows"]:
        c = r["constant"]
        assert c["images"] == r["images"] and c["ci95"]["abs_rel"][0] <= c["abs_rel"]
        line = next(t for t in table if (t["row"], t["stabilization"], t["scale"]) ==
                    (r["row"], r["stabilization"], r["scale"]))
        assert float(line["constant_abs_rel"]) == c["abs_rel"]
        assert float(line["constant_abs_rel_ci95_hi"]) == c["ci95"]["abs_rel"][1]
    assert "beats the constant?" in report and "*constant (each image's median GT depth)*" \
        in report
    # one ordering line per claim and scale, each judged on the three metrics
    assert len(res["orderings"]) == 2 * len(transfer_report.ORDERINGS)
    assert all(set(o["verdicts"]) == {"abs_rel", "rmse", "a1"} for o in res["orderings"])
    # the row's interval is a bootstrap over the test scenes: within the per-scene extremes
    t = next(r for r in res["rows"] if r["row"] == "t" and r["scale"] == "gt_scale")
    scene_means = [p["posenet_stabilized"]["gt_scale"]["abs_rel"] for p in res["per_scene"]["t"]]
    lo, hi = t["ci95"]["abs_rel"]
    assert min(scene_means) - 1e-9 <= lo <= hi <= max(scene_means) + 1e-9

    def no_training(*a, **k):
        raise AssertionError("a finished run was trained again")

    monkeypatch.setattr(loop, "fit", no_training)
    again = transfer.run_study(transfer.parse_args(argv + ["--threads", "1"]))
    assert again["rows"] == res["rows"] and again["curves"] == res["curves"]
    with pytest.raises(ConfigError, match="--steps 2, not 3"):
        transfer.run_study(transfer.parse_args([*argv, "--steps", "3"]))
