"""No non-finite checkpoint, ever (trainer/finite.py, trainer/step.py, trainer/checkpoint.py):
the guard after every optimiser step stops a run at once (one line, exit code 3, the last good
last.pt / best.pt untouched), save_checkpoint refuses NaN, and every command that reads a
checkpoint (eval, infer, fit --init, the studies' --checkpoint) refuses one with exit 2.

The NaN is injected (a gradient set to NaN after backward), so this runs the same on any CPU."""

from __future__ import annotations

import pytest
import torch
from fixtures import one_line, run, write_box_root

from trainer import step as step_mod
from trainer.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from trainer.cli import main as cli_main
from trainer.errors import EXIT_NONFINITE, NonFiniteError
from trainer.finite import all_finite, first_non_finite
from trainer.methods import get_method, run_config

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/fixtures.py


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    return write_box_root(tmp_path_factory.mktemp("nf") / "32", n_scenes=2, n_frames=5,
                          size=32)


@pytest.fixture(scope="module")
def nan_ckpt(tmp_path_factory):
    """A supervised checkpoint with one NaN weight, written behind save_checkpoint's back
    (what a diverged run saved before the guard existed)."""
    path = tmp_path_factory.mktemp("nanckpt") / "nan.pt"
    cfg = run_config()
    save_checkpoint(path, cfg=cfg, models=get_method("supervised").build_models(cfg), step=9)
    state = torch.load(path, weights_only=True)
    state["models"]["depthnet"]["conv6.0.weight"][0, 0, 0, 0] = float("nan")
    torch.save(state, path)
    return path


def test_one_fused_check_names_the_first_bad_tensor_and_ignores_norm_overflow():
    good = [("a", torch.ones(3)), ("steps", torch.tensor(7)), ("big", torch.full((4,), 1e25))]
    assert first_non_finite(good) is None  # the 2-norm of "big" overflows: rechecked, finite
    bad = [*good, ("b", torch.tensor([1.0, float("inf")])), ("c", torch.tensor(float("nan")))]
    assert first_non_finite(bad) == "b" and not all_finite(t for _, t in bad)


def _inject_nan_at(monkeypatch, at_step: int):
    """Make the gradient of DepthNet's first weight NaN in optimiser step ``at_step`` (0-based)."""
    real = step_mod.drop_frozen_grads

    def drop_frozen_grads(models, step, optim):
        real(models, step, optim)
        if step == at_step:
            next(models["depthnet"].parameters()).grad.fill_(float("nan"))

    monkeypatch.setattr(step_mod, "drop_frozen_grads", drop_frozen_grads)


def test_a_nan_gradient_stops_fit_at_once_and_keeps_the_last_good_checkpoints(
        box, tmp_path, monkeypatch, capsys):
    _inject_nan_at(monkeypatch, 4)  # the 5th step
    run_dir = tmp_path / "r"
    argv = ["fit", "--data", box, "--out", run_dir, "--max-steps", "8", "--batch-size", "2",
            "--workers", "0", "--threads", "1", "--ckpt-every", "2", "--val-every", "2",
            "--image-every", "0", "--log-every", "100"]
    rc, out, err = run(cli_main, argv, capsys)
    line = one_line(err, rc, EXIT_NONFINITE, "step 5", "gradient of depthnet.conv1.0.weight",
                    "is nan", "last.pt holds step 4", "--lr")
    assert "unexpected" not in line
    for name in ("last.pt", "best.pt"):
        state = load_checkpoint(run_dir / name)  # refuses NaN: these are the good ones
        assert state["step"] <= 4 and all_finite(state["models"]["depthnet"].values())
    assert load_checkpoint(run_dir / "last.pt")["step"] == 4


def test_a_diverging_lr_stops_with_one_line_and_leaves_no_non_finite_checkpoint(
        box, tmp_path, capsys):
    run_dir = tmp_path / "div"
    rc, _, err = run(cli_main, ["fit", "--data", box, "--out", run_dir, "--lr", "1e30",
                                "--ckpt-every", "3", "--log-every", "10", "--max-steps", "20",
                                "--batch-size", "2", "--workers", "0", "--threads", "1",
                                "--image-every", "0"], capsys)
    one_line(err, rc, EXIT_NONFINITE, "fit stopped at step", "is nan", "a lower --lr",
             "1e+30")
    for p in run_dir.glob("*.pt"):
        load_checkpoint(p)  # CheckpointError if it held NaN


def test_the_guard_names_a_weight_when_no_gradient_is_bad():
    net = torch.nn.Sequential(torch.nn.Linear(2, 2))
    guard = step_mod.FiniteGuard({"m": net})
    guard.check(1)
    with torch.no_grad():
        net[0].bias[1] = float("inf")
    with pytest.raises(NonFiniteError, match=r"^step 3: the weight of m\.0\.bias is inf$"):
        guard.check(3)


def test_save_checkpoint_refuses_non_finite_weights_and_optimiser_state(tmp_path):
    cfg = run_config()
    models = {"net": torch.nn.Linear(2, 2)}
    path = tmp_path / "c.pt"
    save_checkpoint(path, cfg=cfg, models=models, step=1)
    before = path.read_bytes()
    opt = torch.optim.Adam(models["net"].parameters())
    models["net"](torch.ones(1, 2)).sum().backward()
    opt.step()
    opt.state[models["net"].weight]["exp_avg"][0, 0] = float("nan")
    with pytest.raises(NonFiniteError, match="optimizer.state.0.exp_avg holds NaN"):
        save_checkpoint(path, cfg=cfg, models=models, step=2, optimizer=opt)
    with torch.no_grad():
        models["net"].weight[0, 0] = float("nan")
    with pytest.raises(NonFiniteError, match=r"models\.net\.weight holds NaN or inf"):
        save_checkpoint(path, cfg=cfg, models=models, step=2)
    assert path.read_bytes() == before and list(tmp_path.iterdir()) == [path]


def test_load_checkpoint_refuses_nan(nan_ckpt, tmp_path):
    with pytest.raises(CheckpointError, match="depthnet.conv6.0.weight holds NaN or inf"):
        load_checkpoint(nan_ckpt)
    bare = tmp_path / "bare.pt"  # a 2017-style bare state dict with a NaN
    torch.save(torch.load(nan_ckpt, weights_only=True)["models"]["depthnet"], bare)
    with pytest.raises(CheckpointError, match="conv6.0.weight holds NaN"):
        load_checkpoint(bare)


def test_every_command_refuses_a_nan_checkpoint_with_exit_2(nan_ckpt, box, frames, tmp_path,
                                                            capsys):
    commands = {
        "eval": ["eval", "--checkpoint", nan_ckpt, "--data", box, "--split", "val",
                 "--device", "cpu"],
        "infer": ["infer", "--checkpoint", nan_ckpt, "--images", frames, "--displacement",
                  "0.1", "--out", tmp_path / "inf", "--device", "cpu"],
        "fit --init": ["fit", "--data", box, "--out", tmp_path / "ft", "--init", nan_ckpt],
        "study rotation": ["study", "rotation", "--checkpoint", nan_ckpt, "--levels", "0",
                           "--scenes", "1", "--preset", "tiny", "--renderer", "fake",
                           "--out", tmp_path / "rot"],
        "study compare": ["study", "compare", "--out", tmp_path / "cmp", "--rows", "depthnet",
                          "--checkpoint", f"depthnet={nan_ckpt}", "--test-data", box,
                          "--test-split", "val", "--device", "cpu"],
    }
    for what, argv in commands.items():
        rc, out, err = run(cli_main, argv, capsys)
        one_line(err, rc, 2, "refused checkpoint", "NaN or inf", "--fp32")
        assert "nan" not in out.lower(), what  # no NaN metrics printed
    assert not (tmp_path / "inf").exists() and not (tmp_path / "ft" / "last.pt").exists()


def test_the_nan_exit_code_is_distinct_and_documented():
    from pathlib import Path

    assert EXIT_NONFINITE not in (0, 1, 2, 130)  # ok, failed, bad input, interrupted
    safety = (Path(__file__).resolve().parents[2] / "docs" / "safety.md").read_text()
    assert f"| {EXIT_NONFINITE} |" in safety
