"""`stillbox-train study rotation` on a tiny config: tables, plot and report with a row for
every level x checkpoint x stabilisation x scale; controlled level sets; reuse; --train."""

from __future__ import annotations

import csv
import itertools
import json
import math

import numpy as np
import pytest
import torch
from PIL import Image

from stillbox_gen.dataset.index import open_resolution_root
from trainer.checkpoint import save_checkpoint
from trainer.cli import main as cli_main
from trainer.config import ConfigError
from trainer.methods import get_method, run_config
from trainer.metrics import METRIC_NAMES
from trainer.studies.rotation import main as study_main

LEVELS = (0.0, 0.3, 1.0)
BASE = ["--levels", "0,0.3,1", "--scenes", "2", "--preset", "tiny", "--resolution", "64",
        "--device", "cpu", "--seed", "3", "--frames", "4", "--max-pairs", "4"]


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """Randomly initialised supervised and unsupervised checkpoints."""
    d = tmp_path_factory.mktemp("ckpt")
    paths = {}
    for name in ("supervised", "unsupervised"):
        method = get_method(name)
        cfg = run_config(method=name, options=method.options_class())
        torch.manual_seed(0)
        save_checkpoint(d / f"{name}.pt", cfg=cfg, models=method.build_models(cfg), step=0)
        paths[name] = d / f"{name}.pt"
    return paths


@pytest.fixture(scope="module")
def study(tmp_path_factory, checkpoints):
    out = tmp_path_factory.mktemp("study") / "out"
    rc = cli_main(["study", "rotation", "--checkpoint", f"sup={checkpoints['supervised']}",
                   "--checkpoint", f"unsup={checkpoints['unsupervised']}", *BASE,
                   "--out", str(out)])
    assert rc == 0
    return out


def _csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_tables_plot_and_report_cover_every_level_and_method(study):
    rows = _csv(study / "results.csv")
    modes = {"sup": ("unstabilized", "gt_stabilized"),
             "unsup": ("unstabilized", "gt_stabilized", "posenet_stabilized")}
    want = {(c, m, lv, s) for c, ms in modes.items() for m in ms for lv in LEVELS
            for s in ("pose_scale", "gt_scale")}
    got = [(r["checkpoint"], r["stabilization"], float(r["level"]), r["scale"]) for r in rows]
    assert len(got) == len(want) == 30 and set(got) == want
    for r in rows:
        assert math.isclose(float(r["level_deg_s"]), math.degrees(float(r["level"])))
        assert int(r["pairs"]) > 0 and all(np.isfinite(float(r[k])) for k in METRIC_NAMES)
    res = json.loads((study / "results.json").read_text())
    assert len(res["pose_scale"]) == len(res["gt_scale"]) == 15
    assert res["setup"]["seed"] == 3 and res["setup"]["frames"] == 4
    with Image.open(study / "rotation_study.png") as im:
        assert im.size[0] > 600 and im.size[1] > 400
    md = (study / "report.md").read_text()
    for text in ("![", "rotation_study.png", "seed 3", "2 scenes", "4 frames", "64 x 64",
                 "| sup |", "| unsup |", "rad/s", "°/s", "pose scale", "GT scale"):
        assert text in md, text
    cfg = json.loads((study / "study_config.json").read_text())
    assert sorted(cfg["test_sets"]) == ["w0", "w0.3", "w1"]
    # the budget: default, with the flags given recorded as overriding it
    budget = cfg["setup"]["budget"]
    assert budget["name"] == "default" and {"scenes", "resolution", "frames"} <= set(
        budget["overridden"]) and budget["values"]["scenes"] == 2
    assert "Budget `default`" in md
    # every row beside its constant (same pairs), the orderings judged by the intervals
    assert all(float(r["constant_abs_rel"]) > 0 and r["recipe"] is not None for r in rows)
    # sup's pairs and unsup's windows are other pixels: two constants at each of 3 levels
    assert "beats the constant?" in md and md.count("*constant (each image's median GT") == 6
    claims = [o["claim"] for o in res["orderings"]]
    assert "sup: stabilising by GT rotation beats the raw pair at 1 rad/s" in claims
    assert "unsup: stabilising by PoseNet's rotation beats the raw pair at 0.3 rad/s" in claims
    assert "sup: the raw pair is better at 0 than at 1 rad/s" in claims
    assert all(set(o["verdicts"].values()) <= {"holds", "does not hold", "not separated"}
               for o in res["orderings"])
    assert cfg["test_sets"]["w0.3"]["trajectory"]["angular_speed"] == 0.3


def test_level_sets_differ_only_in_angular_speed(study):
    sets = {lv: sorted(open_resolution_root(study / "levels" / f"w{lv:g}" / "64").sequences(),
                       key=lambda s: s.scene_index) for lv in LEVELS}
    for lv in LEVELS:
        assert len(sets[lv]) == 2
        for a, b in zip(sets[0.0], sets[lv], strict=True):
            assert a.scene == b.scene and a.seed == b.seed == 3
            np.testing.assert_array_equal(a.velocity, b.velocity)
            np.testing.assert_array_equal(a.poses[:, :3, 3], b.poses[:, :3, 3])
            assert math.isclose(b.angular_speed, lv, abs_tol=1e-12)


def test_stabilisation_is_identity_without_rotation_and_posenet_error_grows(study):
    rows = _csv(study / "results.csv")
    pick = {(r["checkpoint"], r["stabilization"], float(r["level"]), r["scale"]): r
            for r in rows}
    for ck in ("sup", "unsup"):
        raw, gt = pick[ck, "unstabilized", 0.0, "pose_scale"], pick[ck, "gt_stabilized", 0.0,
                                                                     "pose_scale"]
        assert math.isclose(float(raw["abs_rel"]), float(gt["abs_rel"]), rel_tol=1e-5)
        fast = [pick[ck, m, 1.0, "pose_scale"]["abs_rel"] for m in ("unstabilized",
                                                                    "gt_stabilized")]
        assert fast[0] != fast[1]  # the warp changes DepthNet's input when the camera turns
    err = [float(pick["unsup", "posenet_stabilized", lv, "pose_scale"]["posenet_rot_err_deg"])
           for lv in LEVELS]
    assert err[0] < err[1] < err[2]  # an untrained PoseNet barely rotates: error ~ true angle
    assert not pick["sup", "unstabilized", 0.0, "pose_scale"]["posenet_rot_err_deg"]


def test_rerun_from_saved_config_reuses_sets_and_reproduces(study):
    meta = study / "levels" / "w0.3" / "64" / "0000" / "metadata.json"
    before = meta.stat().st_mtime_ns
    first = json.loads((study / "results.json").read_text())
    assert study_main(["rotation", "--config", str(study / "study_config.json"),
                       "--out", str(study)]) == 0
    assert meta.stat().st_mtime_ns == before  # not regenerated
    again = json.loads((study / "results.json").read_text())
    assert again["pose_scale"] == first["pose_scale"] and again["gt_scale"] == first["gt_scale"]
    with pytest.raises(ConfigError, match="different config"):
        study_main(["rotation", "--config", str(study / "study_config.json"), "--frames", "5",
                    "--out", str(study)])


def test_bad_study_arguments_exit_2(tmp_path, capsys):
    assert cli_main(["study", "rotation", "--out", str(tmp_path / "x")]) == 2  # no checkpoint
    assert "--checkpoint" in capsys.readouterr().err
    assert cli_main(["study", "speed", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


def test_train_mode_trains_one_model_per_level(tmp_path):
    out = tmp_path / "tr"
    rc = study_main(["rotation", "--train", "--levels", "0,0.5", "--scenes", "1",
                     "--train-scenes", "10", "--max-steps", "2", "--preset", "tiny",
                     "--device", "cpu", "--frames", "4", "--out", str(out),
                     "--fit-args", "--batch-size 2 --workers 0 --frame-shift 1 --val-every 2 "
                                   "--image-every 0 --log-every 1"])
    assert rc == 0
    rows = _csv(out / "results.csv")
    got = {(r["checkpoint"], float(r["train_level"]), float(r["level"])) for r in rows}
    want = set(itertools.product(["trained@0rad/s"], [0.0], [0.0, 0.5])) | \
        set(itertools.product(["trained@0.5rad/s"], [0.5], [0.0, 0.5]))
    assert got == want
    for lv in ("w0", "w0.5"):
        state = torch.load(out / "runs" / lv / "last.pt", weights_only=True)
        assert state["step"] == 2
        assert json.loads((out / "runs" / lv / "config.json").read_text())["data"]["root"] \
            .endswith(f"train_data/{lv}/64")
