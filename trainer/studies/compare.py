"""The seed paper's Still Box comparison: ``stillbox-train study compare ...`` (docs/compare.md).

Rows (:data:`ROWS`, the paper's table): supervised DepthNet on GT-stabilised pairs ("D + O"),
SfMLearner (Zhou et al. 2017) under GT and P scale, the unsupervised method without and with
orientation supervision (``--supervise-rotation``, "O"). Each row's model is trained with ONE
shared budget (``--steps`` optimiser steps, ``--batch-size``, ``--resolution``, the same
training scenes, the same frame gap G: the supervised pair gap and the window step of the two
photometric methods), or taken from ``--checkpoint ROW=CKPT``, then every model is evaluated
on the SAME held-out test scenes, the same windows (``--seq-length`` frames G apart, target =
the middle frame, every other frame the reference) and the same pixels
(:func:`trainer.eval.windows.evaluate_windows`, :func:`trainer.metrics.scaled_metrics`), each
metric with a 95 % bootstrap interval over test scenes (:mod:`trainer.eval.bootstrap`).

Scales: P = ``output · |t_r_t^GT| / D0`` for DepthNet (its output is depth for the nominal
displacement D0), ``output · |t_r_t^GT| / |t_r_t^PoseNet|`` for SfMLearner; GT = per-image
median ratio. Every row is evaluated under both; the paper's table shows the rows it reports.

Data: ``--train-data`` / ``--test-data`` resolution roots, or generated into ``OUT/data/``
from ``--preset`` with ``--train-scenes`` (seed ``--seed``) and ``--test-scenes`` (seed
``--test-seed``), reused when the config matches. Runs live in ``OUT/runs/<row>/`` (``fit``;
reused when finished, resumed otherwise; refused when trained with other settings);
evaluations are cached in ``OUT/eval/<row>.json`` (keyed by checkpoint hash, test set and
windows). Outputs: ``study_config.json``, ``results.json``, ``results.csv``, ``compare.md``,
``compare.png`` (:mod:`trainer.studies.compare_report`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stillbox_gen.boundary import OneLineParser
from stillbox_gen.dataset.index import open_resolution_root
from stillbox_gen.factories import RENDERER_CHOICES

from ..device import resolve_device
from ..errors import ConfigError
from ..eval.evaluate import load_for_eval, write_json
from ..fit_args import build_fit_config
from ..metrics import SCALES
from .budgets import add_budget_flag, resolve_budget
from .common import budget_fit_flags, generate, run_finished, study_set_config


@dataclass(frozen=True)
class Row:
    """One trained model of the comparison: the paper's label, the method, its own `fit`
    flags, the scales the paper reports for it (``P`` = pose_scale, ``GT`` = gt_scale) and
    its supervision column."""

    label: str
    method: str
    fit_args: tuple[str, ...]
    scales: tuple[str, ...]
    supervision: str
    #: the method's `fit` flag for the frame gap G; whether it takes --seq-length (windows)
    gap_flag: str = "--frame-gap"
    windows: bool = True


ROWS: dict[str, Row] = {
    "depthnet": Row("DepthNet (Pinard 2017)", "supervised", ("--stabilize",), ("P",), "D + O",
                    gap_flag="--frame-shift", windows=False),
    "sfmlearner": Row("Zhou et al.", "sfmlearner", (), ("GT", "P"), "–"),
    "unsupervised": Row("ours", "unsupervised", (), ("P",), "–"),
    "unsupervised_o": Row("ours", "unsupervised", ("--supervise-rotation",), ("P",), "O"),
}
SCALE_KEYS = {"P": "pose_scale", "GT": "gt_scale"}

#: The paper's Still Box table (rotation version; 1500 training / 100 test scenes, 20 frames).
PAPER: dict[tuple[str, str], dict[str, float]] = {
    ("depthnet", "P"): dict(abs_rel=0.2120, sq_rel=2.0644, rmse=7.0669, rmse_log=0.2959,
                            a1=0.7091, a2=0.8810, a3=0.9460),
    ("sfmlearner", "GT"): dict(abs_rel=0.5005, sq_rel=11.4189, rmse=15.7207, rmse_log=0.6012,
                               a1=0.4969, a2=0.6767, a3=0.7671),
    ("sfmlearner", "P"): dict(abs_rel=0.8109, sq_rel=11.9956, rmse=17.2740, rmse_log=0.6928,
                              a1=0.3475, a2=0.5733, a3=0.7136),
    ("unsupervised", "P"): dict(abs_rel=0.4684, sq_rel=10.9247, rmse=15.7560, rmse_log=0.5440,
                                a1=0.4524, a2=0.6772, a3=0.8037),
    ("unsupervised_o", "P"): dict(abs_rel=0.2970, sq_rel=5.2827, rmse=10.5090,
                                  rmse_log=0.4041, a1=0.6684, a2=0.8405, a3=0.9058),
}


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="stillbox-train study compare", help_hint=True,
                      description="The paper's Still Box table: DepthNet, SfMLearner and the "
                                  "unsupervised method (with / without orientation) trained "
                                  "with one budget and tested on the same scenes.")
    p.add_argument("--out", required=True, help="study folder")
    p.add_argument("--rows", default=",".join(ROWS), help=f"rows, from {', '.join(ROWS)}")
    p.add_argument("--checkpoint", action="append", default=[], metavar="ROW=CKPT",
                   help="use this checkpoint for ROW instead of training it (repeatable)")
    p.add_argument("--train-data", help="training resolution root (default: generated)")
    p.add_argument("--test-data", help="test resolution root (default: generated)")
    p.add_argument("--test-split", default="test", help="split of --test-data to test on")
    p.add_argument("--preset", default="stillbox-rot", help="generator preset of generated sets")
    p.add_argument("--train-scenes", type=int, help="generated training scenes (budget)")
    p.add_argument("--test-scenes", type=int, help="generated test scenes (budget)")
    p.add_argument("--seed", type=int, default=0, help="training-set seed")
    p.add_argument("--test-seed", type=int, default=1, help="test-set seed (!= --seed)")
    p.add_argument("--resolution", type=int, help="square image size, px (budget)")
    p.add_argument("--frames", type=int,
                   help="frames per generated scene (budget; 0: the preset's)")
    p.add_argument("--steps", type=int,
                   help="optimiser steps per row (budget; a cap with a time budget)")
    p.add_argument("--time-budget", type=float, dest="time_budget_min", metavar="MIN",
                   help="minutes of training per row, fit --time-budget (budget; 0 = by "
                        "--steps)")
    p.add_argument("--batch-size", type=int, help="training batch (budget)")
    add_budget_flag(p, "compare")
    p.add_argument("--frame-gap", type=int, default=3,
                   help="G: supervised pair gap, photometric window step, test window step")
    p.add_argument("--seq-length", type=int, default=3, choices=(3, 5),
                   help="frames per photometric sample and per test window")
    p.add_argument("--fit-args", default="", help="extra `fit` flags for every row")
    p.add_argument("--max-pairs", type=int, default=0, help="test pairs per row (0 = all)")
    p.add_argument("--eval-batch-size", type=int, default=8)
    p.add_argument("--device", default="auto")
    p.add_argument("--gen-workers", type=int, help="generator processes (default: auto)")
    p.add_argument("--renderer", default="gl", choices=RENDERER_CHOICES,
                   help=argparse.SUPPRESS)
    return p


def parse_args(argv: list[str]) -> argparse.Namespace:
    a = build_parser().parse_args(argv)
    resolve_budget(a, "compare")
    a.rows = [r.strip() for r in str(a.rows).split(",") if r.strip()]
    bad = [r for r in a.rows if r not in ROWS]
    if bad or not a.rows or len(set(a.rows)) != len(a.rows):
        raise ConfigError(f"study compare: --rows {','.join(a.rows)!r}: choose distinct rows "
                          f"from {', '.join(ROWS)}")
    given = {}
    for spec in a.checkpoint:
        row, eq, path = spec.partition("=")
        if not eq or row not in a.rows:
            raise ConfigError(f"study compare: --checkpoint {spec!r}: expected ROW=CKPT with "
                              f"ROW one of {', '.join(a.rows)}")
        given[row] = path
    a.given = given
    from ..fit_args import check_extra_fit_args

    # the flags must suit every row the study trains (a row given as --checkpoint is not)
    check_extra_fit_args(a.fit_args, tuple(sorted({ROWS[r].method for r in a.rows
                                                   if r not in given})),
                         "study compare: --fit-args")
    checks = [((a.steps is None or a.steps >= 1) and a.batch_size >= 1
               and a.eval_batch_size >= 1,
               "--steps, --batch-size, --eval-batch-size must be >= 1"),
              (a.time_budget_min >= 0 and (a.steps is not None or a.time_budget_min > 0),
               "--time-budget must be >= 0, and > 0 unless --steps is given"),
              (a.train_scenes >= 2 and a.test_scenes >= 1,
               "--train-scenes must be >= 2, --test-scenes >= 1"),
              (a.test_seed != a.seed, "--test-seed must differ from --seed"),
              (a.frame_gap >= 1 and a.max_pairs >= 0, "--frame-gap >= 1, --max-pairs >= 0")]
    for ok, why in checks:
        if not ok:
            raise ConfigError(f"study compare: {why}")
    return a


# ----------------------------------------------------------------------------- data


def data_config(a: argparse.Namespace, seed: int, scenes: int, split: tuple[float, ...]):
    return study_set_config(a, seed, scenes, split, "study compare")


def datasets(a: argparse.Namespace, out: Path) -> tuple[Path | None, Path, str | None, dict]:
    """``(train root or None when every row is given, test root, test split, description)``."""
    info: dict[str, Any] = {}
    if a.test_data:
        test, split = Path(a.test_data), a.test_split
        info["test"] = {"root": str(test), "split": split}
    else:
        cfg = data_config(a, a.test_seed, a.test_scenes, (1.0, 0.0, 0.0))
        test, split = generate(cfg, out / "data" / "test", a), None
        info["test"] = {"generated": cfg.to_dict()}
    train = None
    if any(r not in a.given for r in a.rows):
        if a.train_data:
            train = Path(a.train_data)
            info["train"] = {"root": str(train)}
        else:
            cfg = data_config(a, a.seed, a.train_scenes, (0.9, 0.1, 0.0))
            train = generate(cfg, out / "data" / "train", a)
            info["train"] = {"generated": cfg.to_dict()}
    return train, test, split, info


# ----------------------------------------------------------------------------- training


def fit_argv(a: argparse.Namespace, key: str, train: Path, run: Path) -> list[str]:
    """The `fit` command line of one row (the shared budget + the row's own flags)."""
    row = ROWS[key]
    gap = [row.gap_flag, str(a.frame_gap)] + (["--seq-length", str(a.seq_length)]
                                              if row.windows else [])
    return ["--out", str(run), "--data", str(train), "--method", row.method,
            *budget_fit_flags(a.steps, a.time_budget_min), "--batch-size", str(a.batch_size),
            "--device", a.device, *gap, *row.fit_args, *shlex.split(a.fit_args)]


def train_row(a: argparse.Namespace, key: str, train: Path, out: Path) -> Path:
    """Train (or reuse a finished / resume an unfinished) row run; returns its last.pt."""
    from ..loop import fit

    run = out / "runs" / key
    argv = fit_argv(a, key, train, run)
    spec_file, last = run / "compare_fit.json", run / "last.pt"
    if spec_file.is_file():
        saved = json.loads(spec_file.read_text())["fit"]
        if saved != argv:
            raise ConfigError(f"study compare: {run} was trained with other settings "
                              f"({shlex.join(saved)}); choose another --out")
        if run_finished(last, a.steps, a.time_budget_min):
            return last
        if last.is_file():
            argv = argv + ["--resume"]
    cfg, run_dir, resume = build_fit_config(argv)  # refuses bad flags before writing
    run.mkdir(parents=True, exist_ok=True)
    spec_file.write_text(json.dumps({"fit": fit_argv(a, key, train, run)}, indent=2) + "\n")
    fit(cfg, run_dir, resume=resume)
    return last


# ----------------------------------------------------------------------------- evaluation


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _scenes_hash(root, split: str | None) -> str:
    """sha256 over the test shards' metadata.json (written once per shard, never rewritten)."""
    h = hashlib.sha256()
    for shard in root.shards(split):
        h.update(shard.encode() + b"\0" + (root.path / shard / "metadata.json").read_bytes())
    return h.hexdigest()


def load_row(a: argparse.Namespace, key: str, ckpt: Path | str, device):
    """Row ``key``'s checkpoint ready for evaluation; ConfigError when it is of another method
    or needs other test windows than ``--seq-length`` / ``--frame-gap``."""
    m = load_for_eval(ckpt, device, posenet=True)
    if m.cfg.method != ROWS[key].method:
        raise ConfigError(f"study compare: --checkpoint {key}={ckpt} is a {m.cfg.method!r} "
                          f"checkpoint; row {key} needs {ROWS[key].method!r}")
    if not m.any_window and (m.frames, m.gap) != (a.seq_length, a.frame_gap):
        raise ConfigError(f"study compare: {ckpt} was trained on windows of {m.frames} frames "
                          f"{m.gap} apart; the test windows are {a.seq_length} frames "
                          f"{a.frame_gap} apart (--seq-length / --frame-gap)")
    return m


def evaluate_row(a: argparse.Namespace, key: str, ckpt: Path, test: Path, split: str | None,
                 out: Path, device) -> dict[str, Any]:
    """Both scales (with intervals) of one row's checkpoint on the test windows; cached in
    ``OUT/eval/<row>.json``."""
    from ..data.streaming import sequence_windows
    from ..eval.windows import CONSTANT, evaluate_windows

    m = load_row(a, key, ckpt, device)
    root = open_resolution_root(test)
    ident = {"sha256": _sha256(ckpt), "test": str(test.resolve()), "split": split,
             "test_scenes": _scenes_hash(root, split),
             "windows": [a.seq_length, a.frame_gap], "max_pairs": a.max_pairs,
             "mode": m.modes[0], "constant": True}
    cache = out / "eval" / f"{key}.json"
    if cache.is_file():
        saved = json.loads(cache.read_text())
        if saved.get("ident") == ident:
            return saved["result"]
    seqs = root.sequences(split)
    ds = sequence_windows(seqs, a.seq_length, a.frame_gap, with_depth=True,
                          image_size=m.image_size)
    w = evaluate_windows(m, ds, a.eval_batch_size, device, a.max_pairs, modes=(m.modes[0],),
                         frames=a.seq_length, constant=True)
    res = {"checkpoint": str(ckpt), "sha256": ident["sha256"], "method": m.cfg.method,
           "recipe": m.cfg.recipe, "mode": m.modes[0], "pairs": w.pairs, **w.pose_errors_deg(),
           **{s: w.result(m.modes[0], s) for s in SCALES},
           "constant": w.result(CONSTANT, "gt_scale")}
    cache.parent.mkdir(parents=True, exist_ok=True)
    write_json(cache, {"ident": ident, "result": res})
    return res


# ----------------------------------------------------------------------------- driver


def run_compare(a: argparse.Namespace) -> dict[str, Any]:
    from ..resources import check_writable
    from .compare_report import write_outputs

    out = Path(a.out)
    check_writable(out)  # a read-only --out: one line before any data is generated
    device = resolve_device(a.device)
    for key, path in a.given.items():  # refuse unusable checkpoints before writing anything
        load_row(a, key, path, device)
    out.mkdir(parents=True, exist_ok=True)
    train, test, split, data_info = datasets(a, out)
    ckpts = {key: Path(a.given[key]) if key in a.given else train_row(a, key, train, out)
             for key in a.rows}
    evals = {key: evaluate_row(a, key, ckpts[key], test, split, out, device) for key in a.rows}
    rows = []
    for key in a.rows:
        r, e = ROWS[key], evals[key]
        for tag in r.scales + tuple(t for t in SCALE_KEYS if t not in r.scales):
            scale = SCALE_KEYS[tag]
            rows.append({"row": key, "method": r.label, "scale": tag, "supervision":
                         r.supervision, "in_paper_table": tag in r.scales,
                         "trained": key not in a.given, "checkpoint": e["checkpoint"],
                         "recipe": e.get("recipe", ""),
                         "mode": e["mode"], "pairs": e["pairs"],
                         "posenet_rot_err_deg": e.get("rot_err_deg"), **e[scale],
                         "constant": e["constant"], "paper": PAPER.get((key, tag))})
    budget = {"name": a.budget, "record": a.budget_record, "steps": a.steps,
              "time_budget_min": a.time_budget_min, "batch_size": a.batch_size,
              "resolution": a.resolution,
              "frame_gap": a.frame_gap, "seq_length": a.seq_length, "fit_args": a.fit_args,
              "fit": {k: fit_argv(a, k, train, out / "runs" / k) for k in a.rows
                      if k not in a.given and train is not None}}
    setup = {"data": data_info, "budget": budget, "rows": a.rows,
             "given": {k: str(v) for k, v in a.given.items()}, "device": str(device)}
    args = {k: v for k, v in vars(a).items() if k != "given"}
    (out / "study_config.json").write_text(json.dumps({"study": "compare", "args": args,
                                                       "setup": setup}, indent=2) + "\n")
    results = {"setup": setup, "rows": rows}
    write_outputs(out, results, rows)
    return results


def main(argv: list[str]) -> int:
    """``stillbox-train study compare ...`` (``argv`` after ``compare``)."""
    a = parse_args(argv)
    run_compare(a)
    print(f"wrote {Path(a.out) / 'compare.md'} (results.csv, results.json, compare.png)")
    return 0
