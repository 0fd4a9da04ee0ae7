"""The studies' named budgets (trainer.studies.budgets), the per-image-median constant scored
beside every row, the 95 % intervals against an independent bootstrap, and the ordering
verdicts (trainer.studies.verdicts). No study is run here (the study tests run theirs)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from fixtures import write_box_root

from trainer.checkpoint import save_checkpoint
from trainer.cli import main as cli_main
from trainer.errors import ConfigError
from trainer.eval.bootstrap import bootstrap_ci
from trainer.methods import get_method, run_config
from trainer.studies import compare, rotation, transfer
from trainer.studies.budgets import BUDGETS, budget_line
from trainer.studies.verdicts import (
    FAILS,
    HOLDS,
    OVERLAP,
    interval_table,
    ordering_lines,
    ordering_records,
    verdict,
    vs_constant,
)

# ----------------------------------------------------------------------------- budgets


def test_compare_budget_resolution_flags_override_and_are_recorded(tmp_path, capsys):
    out = ["--out", str(tmp_path / "c")]
    a = compare.parse_args(out)  # no flag: the default budget
    d = BUDGETS["compare"]["default"]
    assert a.budget == "default" and a.budget_record["overridden"] == []
    assert (a.train_scenes, a.test_scenes, a.steps, a.time_budget_min, a.batch_size) == (
        d.train_scenes, d.test_scenes, None, d.time_budget_min, d.batch_size)
    assert a.time_budget_min > 0 and a.steps is None  # a time budget, no step cap
    q = compare.parse_args([*out, "--budget", "quick", "--test-scenes", "5"])
    assert (q.train_scenes, q.test_scenes, q.steps) == (6, 5, 2)
    assert q.budget_record["overridden"] == ["test_scenes"]
    assert q.budget_record["values"]["test_scenes"] == 5
    # --steps alone keeps its old meaning (exactly N steps): the time budget is turned off
    s = compare.parse_args([*out, "--steps", "300"])
    assert (s.steps, s.time_budget_min) == (300, 0.0)
    assert s.budget_record["derived"] == {"time_budget_min": 0.0}
    # --time-budget alone: that many minutes, no step cap (even under quick's 2 steps)
    t = compare.parse_args([*out, "--budget", "quick", "--time-budget", "3"])
    assert (t.steps, t.time_budget_min) == (None, 3.0)
    both = compare.parse_args([*out, "--steps", "50", "--time-budget", "2"])
    assert (both.steps, both.time_budget_min) == (50, 2.0) and not both.budget_record["derived"]
    assert compare.fit_argv(both, "depthnet", tmp_path, tmp_path / "r")[6:10] == [
        "--max-steps", "50", "--time-budget", "2"]
    assert "--max-steps" not in compare.fit_argv(a, "depthnet", tmp_path, tmp_path / "r")
    line = budget_line(s.budget_record)
    assert "Budget `default`" in line and "--steps" in line and "turned off" in line
    with pytest.raises(ConfigError, match="--time-budget"):
        compare.parse_args([*out, "--time-budget", "0"])  # neither limit left
    assert cli_main(["study", "compare", *out, "--budget", "huge"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'huge'" in err[0] and "quick" in err[0]
    assert not (tmp_path / "c").exists()


def test_transfer_budget_resolution(tmp_path):
    a = transfer.parse_args(["--out", str(tmp_path / "t"), "--budget", "quick", "--steps", "7"])
    q = BUDGETS["transfer"]["quick"]
    assert (a.steps, a.pretrain_steps, a.source_scenes, a.batch_size) == (
        7, q.pretrain_steps, q.source_scenes, q.batch_size)
    assert a.budget_record == {"name": "quick", "values": {**vars(q), "steps": 7},
                               "overridden": ["steps"], "derived": {}}
    paper = transfer.parse_args(["--out", str(tmp_path / "t"), "--budget", "paper"])
    assert paper.pretrain_steps == 200_000 and paper.source_scenes == 1500


def test_rotation_budget_is_saved_unresolved_so_a_rerun_resolves_it_again(tmp_path):
    ck = tmp_path / "sup.pt"
    cfg = run_config(method="supervised", options=get_method("supervised").options_class())
    save_checkpoint(ck, cfg=cfg, models=get_method("supervised").build_models(cfg), step=0)
    a = rotation.parse_args(["--checkpoint", str(ck), "--out", str(tmp_path / "o"),
                             "--budget", "quick", "--scenes", "3"])
    assert (a.scenes, a.resolution, a.frames) == (3, 32, 5)
    assert a.raw_args["scenes"] == 3 and a.raw_args["resolution"] is None
    saved = tmp_path / "study_config.json"
    saved.write_text(json.dumps({"args": a.raw_args}))
    again = rotation.parse_args(["--config", str(saved), "--out", str(tmp_path / "o")])
    assert (again.budget, again.scenes, again.resolution) == ("quick", 3, 32)
    # a budget given beside --config resolves the fields the first run left to its budget
    other = rotation.parse_args(["--config", str(saved), "--out", str(tmp_path / "o"),
                                 "--budget", "default"])
    assert (other.scenes, other.resolution) == (3, BUDGETS["rotation"]["default"].resolution)


# ----------------------------------------------------------------------------- intervals


def test_bootstrap_interval_matches_scipy_on_a_known_sample():
    """Per-scene sums and image counts of 40 scenes: the percentile interval of the
    image-weighted mean, resampling scenes, against scipy.stats.bootstrap's."""
    from scipy.stats import bootstrap

    rng = np.random.default_rng(42)
    counts = rng.integers(4, 30, size=40).astype(float)
    means = rng.gamma(4.0, 0.1, size=40)
    sums = (means * counts)[:, None]
    lo, hi = bootstrap_ci(sums, counts, resamples=20000, seed=1)

    def weighted(s, n, axis=-1):
        return s.sum(axis=axis) / n.sum(axis=axis)

    ref = bootstrap((sums[:, 0], counts), weighted, paired=True, vectorized=True,
                    n_resamples=20000, method="percentile", confidence_level=0.95,
                    random_state=np.random.default_rng(2)).confidence_interval
    width = ref.high - ref.low
    assert lo[0] < sums.sum() / counts.sum() < hi[0]
    assert abs(lo[0] - ref.low) < 0.05 * width and abs(hi[0] - ref.high) < 0.05 * width
    # scenes, not pixels: the interval is that of 40 units, far wider than if every image
    # of a scene were an independent draw of the scene's mean
    assert hi[0] - lo[0] > 2.0 * 1.96 * np.std(means) / math.sqrt(counts.sum())


def test_constant_is_each_images_median_gt_on_the_rows_pairs(tmp_path):
    """evaluate_windows(constant=True) against a numpy computation of the same windows:
    every valid pixel of the target predicted at that image's (lower) median GT depth."""
    from stillbox_gen.dataset.index import open_resolution_root
    from trainer.data.streaming import sequence_windows
    from trainer.eval.windows import CONSTANT, evaluate_windows
    from trainer.studies.common import load_model

    root = write_box_root(tmp_path / "b" / "32", n_scenes=2, n_frames=4, size=32)
    ck = tmp_path / "sup.pt"
    cfg = run_config(method="supervised", options=get_method("supervised").options_class())
    torch.manual_seed(0)
    save_checkpoint(ck, cfg=cfg, models=get_method("supervised").build_models(cfg), step=0)
    m = load_model(f"s={ck}", torch.device("cpu"), 1)
    seqs = open_resolution_root(root).sequences(None)
    got = evaluate_windows(m.models, seqs, 4, torch.device("cpu"), constant=True).result(
        CONSTANT, "gt_scale")
    ds = sequence_windows(seqs, m.models.frames, m.models.gap, with_depth=True,
                          image_size=m.models.image_size)
    n = m.models.frames
    per = []
    for i in range(len(ds)):
        s = ds[i]
        t = n // 2
        gt = s.depth[t, 0].double().numpy()
        for r in (r for r in range(n) if r != t):
            d = np.linalg.norm(s.poses[r, :3, 3].double().numpy() - s.poses[t, :3, 3].double()
                               .numpy())
            g = gt[(gt > 0) & (gt * 0.3 / d <= 100.0)]
            med = np.sort(g)[(len(g) - 1) // 2]  # torch's median: the lower middle value
            per.append((np.mean(np.abs(med - g) / g), np.sqrt(np.mean((med - g) ** 2)),
                        np.mean(np.maximum(med / g, g / med) < 1.25)))
    want = np.mean(per, axis=0)
    assert got["images"] == len(per) > 0
    np.testing.assert_allclose([got["abs_rel"], got["rmse"], got["a1"]], want, rtol=1e-5)
    lo, hi = got["ci95"]["abs_rel"]
    assert lo <= got["abs_rel"] <= hi and got["scenes"] == 2


# ----------------------------------------------------------------------------- verdicts


def _row(**ci):
    return {k: (lo + hi) / 2 for k, (lo, hi) in ci.items()} | {"ci95": ci}


def test_verdicts_on_constructed_rows():
    good = _row(abs_rel=(0.20, 0.25), rmse=(7.0, 8.0), a1=(0.70, 0.75))
    bad = _row(abs_rel=(0.40, 0.50), rmse=(15.0, 16.0), a1=(0.40, 0.45))
    close = _row(abs_rel=(0.24, 0.30), rmse=(7.5, 9.0), a1=(0.74, 0.80))
    assert [verdict(good, bad, m) for m in ("abs_rel", "rmse", "a1")] == [HOLDS] * 3
    assert [verdict(bad, good, m) for m in ("abs_rel", "rmse", "a1")] == [FAILS] * 3
    assert [verdict(good, close, m) for m in ("abs_rel", "rmse", "a1")] == [OVERLAP] * 3
    touching = _row(abs_rel=(0.25, 0.26))  # a shared end point is an overlap
    assert verdict(good, touching, "abs_rel") == OVERLAP
    assert verdict(good, {"abs_rel": 0.3}, "abs_rel") == OVERLAP  # no interval: no claim
    nan = _row(abs_rel=(float("nan"), float("nan")))
    assert verdict(good, nan, "abs_rel") == OVERLAP
    # the constant column and the orderings say the same
    assert vs_constant({**good, "constant": bad}) == ("Abs Rel holds, RMSE holds, δ<1.25 "
                                                      "holds")
    assert vs_constant(good) == "–"
    lines = ordering_lines([("A beats B", good, bad), ("B beats A", bad, good),
                            ("A beats C", good, close), ("A beats D", good, None)])
    assert "Abs Rel **holds**" in lines[0] and "δ<1.25 **holds**" in lines[0]
    assert "Abs Rel **does not hold**" in lines[1]
    assert lines[2].count("**not separated**") == 3
    assert lines[3] == "- A beats D: not tested (a row is missing)"
    recs = ordering_records([("A beats B", good, bad), ("A beats D", good, None)])
    assert recs[0]["verdicts"] == {"abs_rel": HOLDS, "rmse": HOLDS, "a1": HOLDS}
    assert recs[1] == {"claim": "A beats D", "tested": False}


def test_interval_table_lists_each_constant_once():
    const = _row(abs_rel=(1.2, 1.4), rmse=(19.0, 22.0), a1=(0.25, 0.32)) | {"scenes": 20}
    other = _row(abs_rel=(1.0, 1.1), rmse=(18.0, 20.0), a1=(0.3, 0.35)) | {"scenes": 20}
    a = _row(abs_rel=(0.2, 0.3), rmse=(7.0, 9.0), a1=(0.6, 0.7)) | {"constant": const}
    b = _row(abs_rel=(1.3, 1.5), rmse=(20.0, 21.0), a1=(0.1, 0.2)) | {"constant": dict(const)}
    c = _row(abs_rel=(0.5, 0.6), rmse=(9.0, 10.0), a1=(0.5, 0.6)) | {"constant": other}
    lines = interval_table([("a", a), ("b", b), ("c", c)])
    assert len(lines) == 2 + 3 + 2  # header, rows, two distinct constants
    assert lines[2].startswith("| a | 0.250 [0.200, 0.300] | 8.000 [7.000, 9.000] |")
    assert "Abs Rel holds, RMSE holds, δ<1.25 holds" in lines[2]
    assert "Abs Rel not separated" in lines[3] and "δ<1.25 does not hold" in lines[3]
    assert lines[3].endswith("(vs pair set 1) |") and lines[4].endswith("(vs pair set 2) |")
    assert lines[5].startswith("| *constant (each image's median GT depth), pair set 1* | 1.300 ")
    assert lines[6].startswith("| *constant (each image's median GT depth), pair set 2* | 1.050 ")
