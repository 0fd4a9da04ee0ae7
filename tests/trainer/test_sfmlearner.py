"""SfMLearner (`--method sfmlearner`): model shapes and ranges, the loss going down on a tiny
set, the P scale on a known answer, and eval / infer / study rotation on its checkpoints."""

from __future__ import annotations

import csv
import json
import math
import shutil

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from tests.fixtures import write_box_root
from trainer.checkpoint import save_checkpoint
from trainer.cli import main as cli_main
from trainer.config import DataConfig
from trainer.eval.bootstrap import bootstrap_ci, overlaps
from trainer.loop import build_optimizer
from trainer.methods import get_method, run_config
from trainer.methods.sfmlearner import SfMLearnerOptions, poses_to_window, predictor
from trainer.metrics import scaled_metrics
from trainer.models.dispnet import DispNet
from trainer.models.posexpnet import PoseExpNet


@pytest.fixture(scope="module")
def box_root(tmp_path_factory):
    """3 rendered box scenes (2 train, 1 val), 5 frames, 64 px, rotating at 0.3 rad/s."""
    return write_box_root(tmp_path_factory.mktemp("sfm") / "64", n_scenes=3, n_frames=5)


def _cfg(root, **opts):
    return run_config(method="sfmlearner", data=DataConfig(root=str(root), workers=0),
                     options=SfMLearnerOptions(**opts)).validate()


@pytest.fixture(scope="module")
def sfm_ckpt(tmp_path_factory, box_root):
    cfg = _cfg(box_root)
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("sfmckpt") / "sfm.pt"
    save_checkpoint(path, cfg=cfg, models=get_method("sfmlearner").build_models(cfg), step=0)
    return path


def test_model_shapes_and_output_range():
    torch.manual_seed(0)
    net = DispNet()
    with torch.no_grad():
        disps = net(torch.rand(2, 3, 64, 96))
    assert [tuple(d.shape) for d in disps] == [(2, 1, 64 // 2**s, 96 // 2**s) for s in range(4)]
    for d in disps:  # bounded sigmoid: 10 * sigmoid + 0.01
        assert float(d.min()) > 0.01 and float(d.max()) < 10.01
    # saturated inputs push the sigmoid to its ends: depth stays inside (1/10.01, 1/0.01]
    with torch.no_grad():
        for m in net.heads:
            m.bias.fill_(50.0)
    depth = net.predict(torch.rand(1, 3, 64, 64))
    assert depth.shape == (1, 64, 64) and torch.allclose(depth, torch.full_like(depth, 1 / 10.01))
    pe = PoseExpNet(5, exp=True)
    with torch.no_grad():
        masks, vec = pe(torch.rand(2, 3, 64, 64), torch.rand(2, 4, 3, 64, 64))
    assert vec.shape == (2, 4, 6)
    assert [tuple(m.shape) for m in masks] == [(2, 4, 64 // 2**s, 64 // 2**s) for s in range(4)]
    assert all(float(m.min()) > 0 and float(m.max()) < 1 for m in masks)
    assert PoseExpNet(3)(torch.rand(1, 3, 64, 64), torch.rand(1, 2, 3, 64, 64))[0] is None
    with pytest.raises(ValueError, match="expects"):
        pe(torch.rand(1, 3, 64, 64), torch.rand(1, 2, 3, 64, 64))


@pytest.fixture
def one_thread():
    """Torch on one thread: on the shared 2-core machine two threads ran this test 5x slower."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_loss_decreases_on_a_tiny_set(box_root, one_thread):
    cfg = _cfg(box_root, exp_weight=0.2, image_height=32, image_width=32)
    m = get_method("sfmlearner")
    train, _ = m.train_datasets(cfg)
    batch = next(iter(DataLoader(train, batch_size=2, shuffle=True,
                                 generator=torch.Generator().manual_seed(0))))
    torch.manual_seed(0)
    models = m.build_models(cfg)
    opt = build_optimizer([p for x in models.values() for p in x.parameters()], cfg.optim,
                          torch.device("cpu"))  # fit's Adam (fused: the plain one is slow here)
    photo, exp = [], []
    for _ in range(6):
        loss, logs = m.training_step(models, batch, cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
        photo.append(float(logs["photo"]))
        exp.append(float(logs["exp_loss"]))
        total = photo[-1] + 0.2 * exp[-1] + 0.1 * float(logs["smooth"])
        assert math.isclose(float(loss.detach()), total, rel_tol=1e-5)
    # the photometric term itself goes down (not only the masks' regulariser)
    assert photo[-1] < 0.95 * photo[0] and exp[-1] < exp[0], (photo, exp)


def test_p_scale_is_true_over_predicted_displacement():
    gt = 2.0 + 30.0 * torch.rand(3, 8, 8, generator=torch.Generator().manual_seed(1))
    d_true = torch.tensor([0.3, 0.2, 0.45])
    c = torch.tensor([0.1, 7.0, 0.5])  # a monocular net: depth and pose share one unknown scale
    out = gt * c[:, None, None]
    right = scaled_metrics(out, gt, d_true, output_displacement=d_true * c)
    assert torch.allclose(right["pose_scale"]["abs_rel"], torch.zeros(3, dtype=torch.float64),
                          atol=1e-6)
    half = scaled_metrics(out, gt, d_true, output_displacement=2 * d_true * c)  # PoseNet 2x long
    assert torch.allclose(half["pose_scale"]["abs_rel"], torch.full((3,), 0.5,
                                                                    dtype=torch.float64))
    assert float(half["pose_scale"]["a1"].max()) == 0.0
    assert float(half["gt_scale"]["abs_rel"].max()) < 1e-6  # the median removes any scale


class _Stub(torch.nn.Module):
    """DispNet / PoseExpNet stand-ins with known outputs."""

    def __init__(self, vec=None):
        super().__init__()
        self.vec = vec

    def predict(self, img):
        return torch.full(img.shape[:1] + img.shape[2:], 4.0)

    def forward(self, tgt, srcs):
        return None, self.vec.expand(tgt.shape[0], -1, -1)


def test_predictor_scales_by_the_reference_translation(box_root):
    from stillbox_gen.dataset.index import open_resolution_root
    from trainer.data.streaming import sequence_windows

    vec = torch.tensor([[[0.3, 0.0, 0.4, 0.0, 0.0, 0.0], [0.0, 1.2, 0.0, 0.0, 0.1, 0.0]]])
    predict = predictor({"dispnet": _Stub(), "posexpnet": _Stub(vec)})

    ds = sequence_windows(open_resolution_root(box_root).sequences(None), 3, 1, with_depth=True)
    batch = next(iter(DataLoader(ds, batch_size=2)))
    for ref, norm in ((0, 0.5), (2, 1.2)):  # sources in window order: frame 0, then frame 2
        p = predict(batch, torch.full((2,), ref), "single_frame")
        assert torch.allclose(p.output_displacement, torch.full((2,), norm))
        assert torch.equal(p.depth, torch.full((2, 64, 64), 4.0))
    assert torch.equal(p.T_pred[:, 1], torch.eye(4).expand(2, 4, 4))  # target: identity
    T = poses_to_window(vec.expand(2, -1, -1), p.others, 3)
    assert torch.equal(T, p.T_pred)


def test_eval_and_infer_on_a_sfmlearner_checkpoint(sfm_ckpt, box_root, tmp_path, capsys):
    rc = cli_main([str(x) for x in ["eval", "--checkpoint", sfm_ckpt, "--data", box_root,
                                     "--split", "val", "--device", "cpu", "--json",
                                     tmp_path / "e.json"]])
    assert rc == 0, capsys.readouterr().err
    res = json.loads((tmp_path / "e.json").read_text())
    assert res["mode"] == "single_frame" and res["pairs"] == 3 * 2  # 3 windows x 2 references
    assert res["gt_scale"]["abs_rel"] < res["pose_scale"]["abs_rel"]  # untrained pose scale
    assert res["posenet"]["depth"]["single_frame/pose_scale"]["images"] == 6
    frames = tmp_path / "frames"
    frames.mkdir()
    for p in sorted((box_root / "0000").glob("RGB_*")):
        shutil.copy(p, frames / p.name)
    rc = cli_main([str(x) for x in ["infer", "--checkpoint", sfm_ckpt, "--images", frames,
                                     "--displacement", "0.1", "--out", tmp_path / "inf",
                                     "--device", "cpu"]])
    assert rc == 0
    info = json.loads((tmp_path / "inf" / "infer.json").read_text())
    assert info["method"] == "sfmlearner" and len(info["outputs"]) == 3  # 5 frames, no ends
    d = np.load(tmp_path / "inf" / info["outputs"][0])
    assert d.shape == (64, 64) and np.isfinite(d).all() and (d > 0).all()


def test_study_rotation_accepts_a_sfmlearner_checkpoint(sfm_ckpt, tmp_path):
    out = tmp_path / "rot"
    assert cli_main(["study", "rotation", "--checkpoint", f"sfm={sfm_ckpt}", "--levels", "0,1",
                     "--scenes", "2", "--preset", "tiny", "--frames", "4", "--device", "cpu",
                     "--renderer", "fake", "--max-pairs", "4", "--out", str(out)]) == 0
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert {(r["stabilization"], r["scale"]) for r in rows} == {
        ("single_frame", "pose_scale"), ("single_frame", "gt_scale")}
    for r in rows:
        lo, hi = float(r["abs_rel_ci95_lo"]), float(r["abs_rel_ci95_hi"])
        assert lo <= float(r["abs_rel"]) <= hi and int(r["scenes"]) == 2
        assert float(r["posenet_rot_err_deg"]) >= 0
    assert "Intervals: percentile bootstrap over the test scenes" in (out / "report.md").read_text()


def test_bootstrap_interval_covers_the_mean_and_shrinks_with_scenes():
    rng = np.random.default_rng(0)
    few = rng.normal(1.0, 0.5, size=(5, 1))
    many = rng.normal(1.0, 0.5, size=(200, 1))
    lo5, hi5 = bootstrap_ci(few, np.ones(5))
    lo200, hi200 = bootstrap_ci(many, np.ones(200))
    assert lo5[0] <= few.mean() <= hi5[0] and lo200[0] <= many.mean() <= hi200[0]
    assert hi200[0] - lo200[0] < hi5[0] - lo5[0]
    assert math.isclose(hi200[0] - lo200[0], 2 * 1.96 * 0.5 / math.sqrt(200), rel_tol=0.25)
    one = bootstrap_ci(np.array([[3.0]]), np.array([2]))
    assert one[0][0] == one[1][0] == 1.5  # one scene: the interval is the point
    assert overlaps({"m": [0, 1]}, {"m": [0.5, 2]}, "m")
    assert not overlaps({"m": [0, 1]}, {"m": [1.5, 2]}, "m")


def test_study_compare_tiny_budget_writes_everything_and_reuses_runs(box_root, tmp_path,
                                                                     capsys, one_thread):
    """One row given (a random supervised DepthNet), one trained (SfMLearner, 1 step)."""
    cfg = run_config(method="supervised", options=get_method("supervised").options_class())
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "dn.pt", cfg=cfg, step=0,
                    models=get_method("supervised").build_models(cfg))
    out = tmp_path / "cmp"
    test = write_box_root(tmp_path / "test" / "64", n_scenes=2, n_frames=4, seed=5)
    argv = ["study", "compare", "--out", out, "--rows", "depthnet,sfmlearner",
            "--checkpoint", f"depthnet={tmp_path / 'dn.pt'}", "--train-data", box_root,
            "--test-data", test, "--test-split", "train", "--steps", "1", "--batch-size", "2",
            "--frame-gap", "1", "--device", "cpu", "--max-pairs", "4",
            "--fit-args", "--workers 0 --val-every 1 --val-max-pairs 2 --image-every 0 "
                          "--image-height 32 --image-width 32"]
    assert cli_main([str(x) for x in argv]) == 0, capsys.readouterr().err
    for name in ("results.csv", "results.json", "compare.md", "compare.png",
                 "study_config.json", "eval/depthnet.json", "eval/sfmlearner.json"):
        assert (out / name).is_file(), name
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    got = [(r["row"], r["scale"], r["in_paper_table"]) for r in rows]
    assert got == [("depthnet", "P", "True"), ("depthnet", "GT", "False"),
                   ("sfmlearner", "GT", "True"), ("sfmlearner", "P", "True")]
    for r in rows:  # the test split: 1 scene of 4 frames = 2 windows x 2 references
        assert int(r["pairs"]) == 4 and float(r["abs_rel_ci95_lo"]) <= float(r["abs_rel"])
    assert rows[2]["paper_abs_rel"] == "0.5005" and rows[3]["mode"] == "single_frame"
    md = (out / "compare.md").read_text()
    for text in ("| Zhou et al. | GT | – | ours |", "| Zhou et al. | GT | – | paper | 0.5005",
                 "1 optimiser steps, batch 2", "intervals", "compare.png"):
        assert text in md, text
    # --steps alone: exactly that many steps (the default budget's time limit turned off),
    # recorded; every row beside its constant; the paper's orderings judged
    cfg = json.loads((out / "study_config.json").read_text())["setup"]["budget"]
    assert cfg["record"]["name"] == "default" and cfg["time_budget_min"] == 0.0
    assert "steps" in cfg["record"]["overridden"] and "--time-budget" not in " ".join(
        cfg["fit"]["sfmlearner"])
    assert all(float(r["constant_abs_rel"]) > 0 for r in rows) and rows[2]["recipe"]
    assert "beats the constant?" in md and "the unsupervised method beats Zhou et al. (P " \
        "scale): not tested" in md and "GT scale than with P scale: Abs Rel **" in md
    last = out / "runs" / "sfmlearner" / "last.pt"
    assert torch.load(last, weights_only=True)["step"] == 1
    stamps = [p.stat().st_mtime_ns for p in (last, out / "eval" / "sfmlearner.json")]
    first = json.loads((out / "results.json").read_text())
    assert cli_main([str(x) for x in argv]) == 0  # finished runs and evaluations are reused
    assert [p.stat().st_mtime_ns for p in (last, out / "eval" / "sfmlearner.json")] == stamps
    assert json.loads((out / "results.json").read_text())["rows"] == first["rows"]
    capsys.readouterr()
    changed = [str(x) for x in argv]
    changed[changed.index("--batch-size") + 1] = "4"
    assert cli_main(changed) == 2  # a finished run is never silently reused for other settings
    assert "other settings" in capsys.readouterr().err
