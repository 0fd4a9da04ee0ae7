"""Controlled rotation-speed studies: ``stillbox-train study rotation ...`` (docs/studies.md).

How fast does depth from motion degrade as the camera turns faster, and how much does
stabilisation recover? For each rotation speed level ``w`` (rad/s) one test set is generated
with ``--rotation fixed --angular-speed w`` and the SAME seed: scene ``i`` has the same box,
objects, textures and translation at every level (the motion stream draws the translation
first, :func:`stillbox_gen.world.trajectory.sample_motion`); only the angular speed differs (fixed
magnitude, random axis). Sets live in ``OUT/levels/w<level>/`` and are reused when the config
matches (:func:`stillbox_gen.run.run_generation` resumes, skips, refuses a mismatch).

Every checkpoint is evaluated on every level with its DepthNet input:

- ``unstabilized``: the raw pair (reference, target);
- ``gt_stabilized``: the reference warped by the ground-truth rotation, ``K R_ref_tgt K^-1``
  (:func:`trainer.geometry.rotation_warp`), so only translation is left;
- ``posenet_stabilized`` (checkpoints with a rotation-predicting PoseNet): the same warp with
  PoseNet's rotation, as the unsupervised method does at inference;
- ``single_frame`` (SfMLearner checkpoints): the depth of the target alone, "P" scale from
  its pose network's displacement.

Pairs: supervised checkpoints ``(i, i + frame_shift)`` (as ``stillbox-train eval``);
unsupervised ones windows of the run's ``seq_length`` / ``frame_gap``, target = the middle
frame, every other frame in turn the reference (as
:func:`trainer.eval.posenet.evaluate_posenet_checkpoint`): whatever the checkpoint's method
says (:class:`trainer.methods.EvalModels`). Metrics by :func:`trainer.metrics.scaled_metrics`
under ``pose_scale`` (``output * d / D0`` with the real displacement d; SfMLearner: ``output *
d / |t_pred|``) and ``gt_scale`` (per-image median ratio), through the one window evaluation
(:mod:`trainer.eval.windows`), each with a 95 % interval from a bootstrap over the test scenes
(:mod:`trainer.eval.bootstrap`).

``--train`` also trains one model per level (``fit``, small budget) on a training set of that
level (seed ``--train-seed``, never the test seed) and evaluates those models on every level.
Outputs: ``study_config.json`` (rerun with ``--config``), ``results.json``, ``results.csv``,
``rotation_study.png``, ``report.md`` (:mod:`trainer.studies.rotation_report`).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
from pathlib import Path
from typing import Any

from stillbox_gen.boundary import OneLineParser
from stillbox_gen.core.config import GeneratorConfig
from stillbox_gen.dataset.index import open_resolution_root
from stillbox_gen.factories import RENDERER_CHOICES

from ..device import resolve_device
from ..errors import ConfigError
from ..fit_args import build_fit_config
from ..methods import DEFAULT_METHOD, METHODS
from ..metrics import SCALES
from .budgets import add_budget_flag, resolve_budget
from .common import (
    budget_fit_flags,
    evaluate_model,
    generate,
    load_model,
    run_finished,
    study_set_config,
)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="stillbox-train study rotation", help_hint=True,
                      description="Depth error vs rotation speed, with and without "
                                  "stabilisation.")
    p.add_argument("--checkpoint", action="append", default=[], metavar="[LABEL=]CKPT",
                   help="checkpoint to evaluate (repeatable); optional LABEL= names it")
    p.add_argument("--levels", default="0,0.1,0.3,1.0",
                   help="angular speeds, rad/s, comma-separated")
    p.add_argument("--scenes", type=int, help="test scenes per level (budget)")
    p.add_argument("--out", required=True, help="study folder")
    p.add_argument("--preset", default="stillbox-rot", help="generator preset of the test sets")
    p.add_argument("--resolution", type=int, help="square image size, px (budget)")
    p.add_argument("--frames", type=int, help="frames per scene (budget; 0: the preset's)")
    p.add_argument("--seed", type=int, default=1, help="test-set seed (same at every level)")
    p.add_argument("--frame-shift", type=int, help="supervised pair gap (default: the run's)")
    p.add_argument("--max-pairs", type=int, default=0,
                   help="pairs per level and checkpoint (0 = all)")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--device", default="auto")
    p.add_argument("--gen-workers", type=int, help="generator processes (default: auto)")
    p.add_argument("--renderer", default="gl", choices=RENDERER_CHOICES,
                   help=argparse.SUPPRESS)
    p.add_argument("--train", action="store_true", help="also train one model per level")
    p.add_argument("--train-method", default=DEFAULT_METHOD, choices=sorted(METHODS))
    p.add_argument("--train-scenes", type=int, help="training scenes per level (budget)")
    p.add_argument("--train-seed", type=int, default=0, help="training-set seed (!= --seed)")
    p.add_argument("--max-steps", type=int,
                   help="optimiser steps per trained model (budget; a cap with a time budget)")
    p.add_argument("--time-budget", type=float, dest="time_budget_min", metavar="MIN",
                   help="minutes of training per trained model, fit --time-budget (budget; "
                        "0 = by --max-steps)")
    add_budget_flag(p, "rotation")
    p.add_argument("--fit-args", default="",
                   help="extra `fit` flags, e.g. \"--lr 1e-3 --workers 0\"")
    p.add_argument("--config", help="study_config.json of an earlier study: its settings are "
                   "the defaults (flags given here override)")
    return p


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = build_parser()
    first = p.parse_args(argv)
    if first.config:
        try:
            saved = json.loads(Path(first.config).read_text(encoding="utf-8"))["args"]
            if not isinstance(saved, dict):
                raise TypeError("args is not an object")
        except (OSError, ValueError, KeyError, TypeError, RecursionError) as e:
            why = (str(e).splitlines() or [type(e).__name__])[0]
            raise ConfigError(f"cannot read --config {first.config}: {why}") from None
        saved = {k: v for k, v in saved.items() if k not in ("out", "config")}
        if isinstance(saved.get("levels"), list):
            saved["levels"] = ",".join(repr(float(x)) for x in saved["levels"])
        p.set_defaults(**{**saved, "checkpoint": []})  # given --checkpoint flags replace
        a = p.parse_args(argv)
        a.checkpoint = a.checkpoint or list(saved.get("checkpoint", []))
    else:
        a = first
    try:
        a.levels = sorted({float(x) for x in str(a.levels).split(",") if x.strip()})
    except ValueError:
        raise ConfigError(f"--levels {a.levels!r}: expected numbers like 0,0.1,0.3") from None
    raw = dict(vars(a))
    resolve_budget(a, "rotation")
    a.raw_args = raw  # what study_config.json saves: a rerun resolves the same budget again
    checks = [(len(a.levels) >= 1 and min(a.levels) >= 0 and all(map(math.isfinite, a.levels)),
               "--levels needs finite values >= 0"),
              (a.scenes >= 1 and a.train_scenes >= 1, "--scenes / --train-scenes must be >= 1"),
              (a.checkpoint or a.train, "give at least one --checkpoint, or --train"),
              (not a.train or a.train_seed != a.seed, "--train-seed must differ from --seed"),
              ((a.max_steps is None or a.max_steps >= 1) and a.batch_size >= 1
               and a.max_pairs >= 0, "--max-steps, --batch-size >= 1, --max-pairs >= 0"),
              (a.time_budget_min >= 0 and (a.max_steps is not None or a.time_budget_min > 0),
               "--time-budget must be >= 0, and > 0 unless --max-steps is given"),
              (a.frame_shift is None or a.frame_shift >= 1, "--frame-shift must be >= 1")]
    for ok, why in checks:
        if not ok:
            raise ConfigError(f"study: {why}")
    return a


# ----------------------------------------------------------------------------- data


def level_name(level: float) -> str:
    return f"w{level:g}"


def level_config(a: argparse.Namespace, level: float, seed: int, scenes: int,
                 split: tuple[float, float, float]) -> GeneratorConfig:
    """The generator config of one level (rotation fixed at ``level`` rad/s)."""
    return study_set_config(a, seed, scenes, split, extra={
        "trajectory.rotation": "fixed", "trajectory.angular_speed": float(level)})


# ----------------------------------------------------------------------------- checkpoints


# ----------------------------------------------------------------------------- training


def train_level(a: argparse.Namespace, level: float, root: Path, run_dir: Path) -> Path:
    """Train (or reuse / resume) one model on ``root`` with ``fit``; returns its last.pt."""
    from ..loop import fit

    last = run_dir / "last.pt"
    argv = ["--out", str(run_dir), "--data", str(root), "--method", a.train_method,
            *budget_fit_flags(a.max_steps, a.time_budget_min), "--device", a.device,
            *shlex.split(a.fit_args)]
    if last.is_file():
        if run_finished(last, a.max_steps, a.time_budget_min):
            return last
        argv.append("--resume")
    cfg, run, resume = build_fit_config(argv)
    fit(cfg, run, resume=resume)
    return last


# ----------------------------------------------------------------------------- driver


def run_study(a: argparse.Namespace) -> dict[str, Any]:
    """Generate, (train,) evaluate and report; returns the results dict (results.json)."""
    from .rotation_report import write_outputs

    out = Path(a.out)
    device = resolve_device(a.device)
    test_cfgs = {lv: level_config(a, lv, a.seed, a.scenes, (1.0, 0.0, 0.0)) for lv in a.levels}
    # every given checkpoint is loaded (and refused if unusable) before anything is written
    given = [load_model(s, device, a.frame_shift) for s in a.checkpoint]
    out.mkdir(parents=True, exist_ok=True)
    roots = {lv: generate(c, out / "levels" / level_name(lv), a) for lv, c in test_cfgs.items()}
    specs, trained = [], {}
    if a.train:
        for lv in a.levels:
            cfg = level_config(a, lv, a.train_seed, a.train_scenes, (0.9, 0.1, 0.0))
            root = generate(cfg, out / "train_data" / level_name(lv), a)
            ckpt = train_level(a, lv, root, out / "runs" / level_name(lv))
            label = f"trained@{lv:g}rad/s"
            trained[label] = lv
            specs.append(f"{label}={ckpt}")
    models = given + [load_model(s, device, a.frame_shift) for s in specs]
    labels = [m.label for m in models]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"study: checkpoint labels {labels} are not unique: use LABEL=PATH")
    rows = []
    for lv in a.levels:
        seqs = open_resolution_root(roots[lv]).sequences(None)
        for m in models:
            res = evaluate_model(m, seqs, a.batch_size, device, a.max_pairs)
            for mode in m.modes:
                for s in SCALES:
                    rows.append({"checkpoint": m.label, "method": m.cfg.method,
                                 "train_level": trained.get(m.label), "stabilization": mode,
                                 "level": lv, "level_deg_s": math.degrees(lv), "scale": s,
                                 "pairs": res["pairs"], "pair_gap": m.models.gap,
                                 "posenet_rot_err_deg": res.get("posenet_rot_err_deg"),
                                 "recipe": m.cfg.recipe, **res[mode][s],
                                 "constant": res["constant"]})
    frames = test_cfgs[a.levels[0]].trajectory.num_frames
    setup = {
        "levels_rad_s": a.levels, "scenes": a.scenes, "seed": a.seed, "preset": a.preset,
        "resolution": a.resolution, "frames": frames,
        "time_step_s": test_cfgs[a.levels[0]].trajectory.time_step,
        "displacement_range_m": list(test_cfgs[a.levels[0]].trajectory.displacement_range),
        "hfov_deg": test_cfgs[a.levels[0]].render.hfov_deg,
        "checkpoints": [{"label": m.label, "path": m.path, "sha256": m.sha256,
                         "method": m.cfg.method, "recipe": m.cfg.recipe,
                         "pair_gap": m.models.gap,
                         "seq_length": m.models.frames,
                         "train_level": trained.get(m.label)} for m in models],
        "train": {"method": a.train_method, "scenes": a.train_scenes, "seed": a.train_seed,
                  "max_steps": a.max_steps, "time_budget_min": a.time_budget_min,
                  "fit_args": a.fit_args} if a.train else None,
        "budget": a.budget_record,
    }
    study_config = {"study": "rotation", "args": dict(a.raw_args), "setup": setup,
                    "test_sets": {level_name(lv): c.to_dict() for lv, c in test_cfgs.items()}}
    study_config["args"]["checkpoint"] = list(a.checkpoint)
    (out / "study_config.json").write_text(json.dumps(study_config, indent=2) + "\n")
    results = {"setup": setup, **{s: [r for r in rows if r["scale"] == s] for s in SCALES}}
    write_outputs(out, results, rows)
    return results


def main(argv: list[str]) -> int:
    """``stillbox-train study rotation|compare ...`` (``argv`` after ``study``)."""
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: stillbox-train study rotation --checkpoint CKPT ... --out DIR "
              "(study rotation --help)\n       stillbox-train study compare --out DIR ... "
              "(study compare --help)")
        return 0 if argv else 2
    if argv[0] != "rotation":  # compare and transfer are dispatched by trainer.cli
        raise ConfigError(f"unknown study {argv[0]!r}: choose from rotation, compare, transfer")
    a = parse_args(argv[1:])
    run_study(a)
    print(f"wrote {Path(a.out) / 'report.md'} (results.csv, results.json, rotation_study.png)")
    return 0
