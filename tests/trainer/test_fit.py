"""Training end to end: loss goes down, checkpoints, exact resume, --init, eval, infer."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from trainer.checkpoint import load_checkpoint
from trainer.cli import main
from trainer.data.pairs import TrainPairs, batch_to, load_sequences
from trainer.loop import build_optimizer
from trainer.methods import config_from_dict, run_config
from trainer.methods.supervised import SupervisedMethod, SupervisedOptions

FAST = ["--batch-size", "2", "--workers", "0", "--val-max-pairs", "4", "--log-every", "1",
        "--threads", "1"]


@pytest.fixture(scope="module")
def tiny_run(tiny_root, tmp_path_factory):
    run = tmp_path_factory.mktemp("runs") / "tiny"
    assert main(["fit", "--data", str(tiny_root), "--out", str(run), "--max-steps", "3",
                 "--val-every", "3", *FAST]) == 0
    return run


@pytest.mark.parametrize("head_init_depth,loss", [(0.0, "l1"), (10.0, "l1"), (10.0, "log_l1")])
def test_few_steps_decrease_the_loss(tiny_root, head_init_depth, loss):
    from trainer.config import ModelConfig

    cfg = run_config(model=ModelConfig(head_init_depth=head_init_depth),
                    options=SupervisedOptions(loss=loss))
    method = SupervisedMethod()
    torch.manual_seed(0)
    models = method.build_models(cfg)
    ds = TrainPairs(load_sequences(str(tiny_root), "train"), seed=0)
    batch = torch.utils.data.default_collate([ds[k] for k in (0, 7, 13, 21)])
    batch = batch_to(batch, torch.device("cpu"))
    opt = build_optimizer(models["depthnet"].parameters(), cfg.optim.__class__(lr=3e-3),
                          torch.device("cpu"))
    losses = []
    for _ in range(8):
        loss, _logs = method.training_step(models, batch, cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    # measured: 24.7 -> 17.8 (He init), 24.1 -> 20.0 (head init, monotone)
    assert losses[-1] < 0.9 * losses[0], losses


def test_run_folder(tiny_run):
    for name in ("config.json", "last.pt", "best.pt", "metrics.csv"):
        assert (tiny_run / name).is_file(), name
    assert list((tiny_run / "tb").glob("events.*"))
    cfg = config_from_dict(json.loads((tiny_run / "config.json").read_text()))
    assert cfg.train.max_steps == 3 and cfg.train.batch_size == 2
    state = load_checkpoint(tiny_run / "last.pt")
    assert state["step"] == 3 and set(state["models"]) == {"depthnet"}
    assert config_from_dict(state["config"]) == cfg
    rows = (tiny_run / "metrics.csv").read_text().splitlines()
    assert rows[0] == "step,tag,value,wall_time"
    tags = {r.split(",")[1] for r in rows[1:]}
    assert {"train/loss", "train/lr", "val/abs_rel", "val/mae"} <= tags


def test_resume_continues_exactly(fake_root, tmp_path):
    common = ["--data", str(fake_root), "--val-every", "100", *FAST]
    assert main(["fit", "--out", str(tmp_path / "a"), "--max-steps", "4", *common]) == 0
    assert main(["fit", "--out", str(tmp_path / "b"), "--max-steps", "2", *common]) == 0
    # a second start into the same folder without --resume is refused
    assert main(["fit", "--out", str(tmp_path / "b"), "--max-steps", "4", *common]) == 2
    assert main(["fit", "--out", str(tmp_path / "b"), "--resume", "--max-steps", "4"]) == 0
    a, b = (load_checkpoint(tmp_path / r / "last.pt") for r in "ab")
    assert a["step"] == b["step"] == 4
    for k, v in a["models"]["depthnet"].items():
        torch.testing.assert_close(b["models"]["depthnet"][k], v, rtol=1e-5, atol=1e-6,
                                   msg=lambda m, k=k: f"{k}: {m}")


def test_init_fine_tunes_from_checkpoint(fake_root, tiny_run, tmp_path):
    run = tmp_path / "ft"
    assert main(["fit", "--data", str(fake_root), "--out", str(run), "--init",
                 str(tiny_run / "last.pt"), "--max-steps", "1", "--lr", "1e-12", *FAST]) == 0
    src = load_checkpoint(tiny_run / "last.pt")["models"]["depthnet"]
    dst = load_checkpoint(run / "last.pt")["models"]["depthnet"]
    w = "conv1.0.weight"
    assert torch.allclose(src[w], dst[w], atol=1e-6)  # started from the 64 px weights


@pytest.mark.parametrize("freeze", [False, True])
def test_freeze_bn_keeps_running_statistics_when_fine_tuning(fake_root, tiny_run, tmp_path,
                                                             freeze):
    run = tmp_path / "ft"
    extra = ["--freeze-bn"] if freeze else []
    assert main(["fit", "--data", str(fake_root), "--out", str(run), "--init",
                 str(tiny_run / "last.pt"), "--max-steps", "2", *extra, *FAST]) == 0
    src = load_checkpoint(tiny_run / "last.pt")["models"]["depthnet"]
    dst = load_checkpoint(run / "last.pt")["models"]["depthnet"]
    stats = [k for k in src if k.endswith(("running_mean", "running_var"))]
    assert stats
    same = all(torch.equal(src[k], dst[k]) for k in stats)
    assert same == freeze
    w = "conv1.0.weight"  # the weights train either way
    assert not torch.allclose(src[w], dst[w])
    assert json.loads((run / "config.json").read_text())["model"]["freeze_bn"] is freeze


def test_eval_both_scales_and_rotation_bins(tiny_run, tiny_root, tmp_path, capsys):
    out = tmp_path / "eval.json"
    rc = main(["eval", "--checkpoint", str(tiny_run / "best.pt"), "--data", str(tiny_root),
               "--split", "test", "--json", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    for scale in ("pose_scale", "gt_scale"):
        assert set(res[scale]) >= {"abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3",
                                   "mae", "images"}
        assert 0 < res[scale]["abs_rel"] < 100 and 0 <= res[scale]["a1"] <= 1
    assert res["pose_scale"] != res["gt_scale"]
    assert res["rotation_bins"] and sum(b["pose_scale"]["images"]
                                        for b in res["rotation_bins"]) == res["pairs"]
    table = capsys.readouterr().out
    assert "pose_scale" in table and "Abs Rel" in table


def test_infer_writes_metric_depth(tiny_run, tiny_root, tmp_path):
    seq = load_sequences(str(tiny_root), "test")[0]
    frames = tmp_path / "frames"
    frames.mkdir()
    for k, f in enumerate(seq.image_files):
        shutil.copy(f, frames / f"frame_{k:03d}.jpg")
    ckpt = str(tiny_run / "last.pt")
    for disp, name in ((0.1, "o1"), (0.2, "o2")):
        assert main(["infer", "--checkpoint", ckpt, "--images", str(frames),
                     "--displacement", str(disp), "--out", str(tmp_path / name)]) == 0
    npys = sorted((tmp_path / "o1").glob("*.npy"))
    assert [p.stem for p in npys] == [f"frame_{k:03d}" for k in range(3, seq.length)]
    assert len(list((tmp_path / "o1").glob("*.png"))) == len(npys)
    d1, d2 = np.load(npys[0]), np.load(tmp_path / "o2" / npys[0].name)
    assert d1.shape == (64, 64) and d1.dtype == np.float32 and (d1 >= 0).all()
    np.testing.assert_allclose(d2, 2 * d1, rtol=1e-5)  # metric scale follows displacement


def test_resume_after_kill(fake_root, tmp_path):
    """SIGKILL a training process once it has saved a checkpoint; --resume finishes the run."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    run = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    cmd = [sys.executable, "-m", "trainer", "fit", "--data", str(fake_root), "--out", str(run),
           "--max-steps", "400", "--ckpt-every", "1", "--val-every", "1000", *FAST]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 120
        while not (run / "last.pt").is_file() and time.time() < deadline:
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    saved = load_checkpoint(run / "last.pt")["step"]
    assert 1 <= saved < 400
    assert main(["fit", "--out", str(run), "--resume", "--max-steps", str(saved + 2)]) == 0
    assert load_checkpoint(run / "last.pt")["step"] == saved + 2


def test_validation_runs_without_autograd_and_restores_train_mode():
    from trainer.loop import validate

    seen = []

    class Probe:
        def validation_step(self, models, batch, cfg):
            seen.append((torch.is_grad_enabled(), models["net"].training))
            return {"x": torch.ones(2)}

    net = torch.nn.Linear(2, 2).train()
    res, _ = validate(Probe(), {"net": net}, [torch.zeros(1)], run_config(),
                      torch.device("cpu"))
    assert seen == [(False, False)] and res == {"x": 1.0}
    assert net.training


def test_best_pt_is_weights_only_and_export_weights(tiny_run, tmp_path, capsys):
    """best.pt carries no optimiser state (eval / infer / --init read only the models and the
    config); export-weights makes the same from a last.pt; neither can be resumed."""
    last, best = (load_checkpoint(tiny_run / n) for n in ("last.pt", "best.pt"))
    assert last["optimizer"] is not None and last["scheduler"] is not None
    assert best["optimizer"] is None and best["scheduler"] is None
    assert best["config"] == last["config"] and set(best["models"]) == {"depthnet"}
    size = {n: (tiny_run / n).stat().st_size for n in ("last.pt", "best.pt")}
    assert size["best.pt"] < 0.45 * size["last.pt"], size  # Adam keeps two moments per weight
    out = tmp_path / "weights.pt"
    assert main(["export-weights", str(tiny_run / "last.pt"), str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    exported = load_checkpoint(out)
    assert exported["optimizer"] is None and exported["step"] == last["step"]
    for k, v in last["models"]["depthnet"].items():
        assert torch.equal(v, exported["models"]["depthnet"][k])
    assert out.stat().st_size < 0.45 * size["last.pt"]
    # a weights-only last.pt is refused by --resume with one line
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    shutil.copy(out, run / "last.pt")
    assert main(["fit", "--out", str(run), "--resume", "--max-steps", "5"]) == 2
    assert "holds weights only" in capsys.readouterr().err
    assert main(["export-weights", str(out), str(out)]) == 2  # would overwrite its input


def test_fit_config_repeats_a_run(tiny_run, tmp_path, capsys):
    """``fit --config RUN/config.json``: a new run with the run's settings (its config.json is
    the same config, its relative paths relative to its own folder, and, seeded and
    single-threaded, it trains the same weights); flags given
    override; a different --method, or --resume beside it, is refused in one line."""
    saved = tiny_run / "config.json"
    again = tmp_path / "again"
    assert main(["fit", "--config", str(saved), "--out", str(again)]) == 0
    # the same config; only the paths relative to each run folder differ (trainer.run_paths)
    a_cfg, b_cfg = (json.loads(p.read_text()) for p in (saved, again / "config.json"))
    a_rel, b_rel = a_cfg.pop("relative_paths"), b_cfg.pop("relative_paths")
    assert a_cfg == b_cfg and a_rel.keys() == b_rel.keys() == {"data.root"}
    assert (tiny_run / a_rel["data.root"]).resolve() == (again / b_rel["data.root"]).resolve()
    a, b = (load_checkpoint(r / "last.pt")["models"]["depthnet"] for r in (tiny_run, again))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    more = tmp_path / "more"
    assert main(["fit", "--config", str(saved), "--out", str(more), "--max-steps", "1",
                 "--no-flips"]) == 0
    got, want = (json.loads((r / "config.json").read_text()) for r in (more, tiny_run))
    want["train"]["max_steps"], want["options"]["flips"] = 1, False
    got.pop("relative_paths"), want.pop("relative_paths")
    assert got == want
    capsys.readouterr()
    assert main(["fit", "--config", str(saved), "--out", str(tmp_path / "x"), "--method",
                 "unsupervised"]) == 2
    assert "is a supervised config" in capsys.readouterr().err
    assert main(["fit", "--config", str(saved), "--out", str(again), "--resume"]) == 2
    assert "give one of them" in capsys.readouterr().err
    assert main(["fit", "--config", str(tmp_path / "none.json"), "--out",
                 str(tmp_path / "y")]) == 2
    assert "cannot read the run config" in capsys.readouterr().err
