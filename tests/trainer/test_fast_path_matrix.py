"""Every method's fit -> eval -> infer and each study's smallest run, with the fast path forced
on and forced off (the ``fast_path`` fixture: ``STILLBOX_FAST_PATH``), on any CPU: the suite
does not depend on which precision the machine's "auto" would pick. Forced bf16 is emulated
and slow on a CPU without native bf16, so every run here is two steps on 32 px data."""

from __future__ import annotations

import json

import pytest
from fixtures import run, write_box_root

from trainer.checkpoint import load_checkpoint
from trainer.cli import main as cli_main
from trainer.finite import all_finite

TINY = ["--max-steps", "2", "--batch-size", "2", "--workers", "0", "--threads", "1",
        "--val-every", "2", "--image-every", "0", "--device", "cpu"]


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/fixtures.py


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    """3 rendered box scenes (2 train, 1 val) of 5 frames at 32 px, rotating."""
    return write_box_root(tmp_path_factory.mktemp("matrix") / "32", n_scenes=3, n_frames=5,
                          size=32)


def _finite_checkpoint(path):
    state = load_checkpoint(path)  # refuses NaN / inf
    assert all(all_finite(sd.values()) for sd in state["models"].values())
    return state


@pytest.mark.parametrize("method", ["supervised", "unsupervised", "sfmlearner"])
def test_fit_eval_infer(method, fast_path, box, frames, tmp_path, capsys):
    run_dir = tmp_path / "run"
    rc, out, err = run(cli_main, ["fit", "--method", method, "--data", box, "--out", run_dir,
                                  *TINY], capsys)
    assert rc == 0, err
    precision = next(ln for ln in out.splitlines() if ln.startswith("fit: precision:"))
    assert ("bf16 autocast" in precision) is fast_path, precision
    saved = json.loads((run_dir / "config.json").read_text())["train"]
    assert saved["bf16"] is saved["channels_last"] is fast_path
    state = _finite_checkpoint(run_dir / "last.pt")
    assert state["config"]["train"]["bf16"] is fast_path
    rc, out, err = run(cli_main, ["eval", "--checkpoint", run_dir / "last.pt", "--data", box,
                                  "--split", "val", "--device", "cpu", "--json",
                                  tmp_path / "e.json"], capsys)
    assert rc == 0, err
    res = json.loads((tmp_path / "e.json").read_text())
    assert res["pairs"] > 0 and res["pose_scale"]["abs_rel"] > 0
    rc, out, err = run(cli_main, ["infer", "--checkpoint", run_dir / "last.pt", "--images",
                                  frames, "--displacement", "0.1", "--out", tmp_path / "inf",
                                  "--device", "cpu"], capsys)
    assert rc == 0, err
    assert json.loads((tmp_path / "inf" / "infer.json").read_text())["outputs"]  # 64 px frames


def test_study_rotation_train(fast_path, tmp_path, capsys):
    out = tmp_path / "rot"
    rc, _, err = run(cli_main, [
        "study", "rotation", "--train", "--levels", "0", "--scenes", "1", "--train-scenes",
        "10", "--max-steps", "2", "--preset", "tiny", "--renderer", "fake", "--device", "cpu",
        "--frames", "4", "--resolution", "32", "--max-pairs", "2", "--out", out, "--fit-args",
        "--batch-size 2 --workers 0 --frame-shift 1 --val-every 2 --image-every 0"], capsys)
    assert rc == 0, err
    state = _finite_checkpoint(out / "runs" / "w0" / "last.pt")
    assert state["step"] == 2 and state["config"]["train"]["bf16"] is fast_path


def test_study_compare(fast_path, box, tmp_path, capsys):
    out = tmp_path / "cmp"
    rc, _, err = run(cli_main, [
        "study", "compare", "--out", out, "--rows", "sfmlearner", "--train-data", box,
        "--test-data", box, "--test-split", "val", "--steps", "2", "--batch-size", "2",
        "--frame-gap", "1", "--device", "cpu", "--max-pairs", "2",
        "--fit-args", "--workers 0 --val-every 2 --val-max-pairs 2 --image-every 0"], capsys)
    assert rc == 0, err
    state = _finite_checkpoint(out / "runs" / "sfmlearner" / "last.pt")
    assert state["config"]["train"]["bf16"] is fast_path


@pytest.mark.parametrize("fast_path", ["on"], indirect=True)  # off: the suite's default, run
def test_study_transfer(fast_path, tmp_path):  # by test_transfer.py's study test (45 s here)
    from trainer.studies import transfer

    argv = ["--out", str(tmp_path / "s"), "--renderer", "fake", "--source-scenes", "6",
            "--target-scenes", "10", "--frames", "4", "--source-resolution", "32",
            "--target-resolution", "32", "--pretrain-steps", "1", "--steps", "1",
            "--eval-every", "1", "--batch-size", "2"]
    res = transfer.run_study(transfer.parse_args(argv))
    assert res["rows"] and all(r["abs_rel"] > 0 for r in res["rows"])
    for last in (tmp_path / "s" / "runs").glob("*/last.pt"):
        assert _finite_checkpoint(last)["config"]["train"]["bf16"] is fast_path
