"""Pretraining before fine-tuning: ``stillbox-train study transfer ...`` (docs/transfer.md).

The experiment of the paper's KITTI table (Pinard et al. 2018: S -> K rows), with a generated
target standing in for a user's footage (none can be downloaded here):

- source S: Still Box-like scenes (``--source-preset``, default ``stillbox-rot``), with depth;
- target T: a visibly different world — textures the source never used (procedural patterns
  of other seeds written to ``OUT/target_textures``, or ``--target-textures DIR``), lit with
  less ambient light, another field of view and resolution, vehicle-like mostly-forward motion
  (``--target-max-heading``). Its train/val scenes are exported as footage
  (``stillbox-gen export`` layout: frames + ``cam.txt`` + ``orientation.txt``; depth and
  ``poses.txt`` withheld) in ``OUT/target_footage``; its test scenes (and, for the curves, its
  val scenes) keep their depth in ``OUT/target`` and are used ONLY for scoring.

Rows (every fine-tune / scratch row trains the same ``--steps``, batch and seed; all rows are
the unsupervised method, so they differ only in where they start and what supervises them):

- ``source_only``: D+O pretraining on S (``--supervise-depth --supervise-rotation``, its own
  ``--pretrain-steps``), no fine-tune;
- ``s_t``: that checkpoint fine-tuned on T footage without supervision (``--init``,
  ``--finetune-args``: the fine-tune recipe, trainer.finetune);
- ``s_t_o``: the same with orientation supervision (``--supervise-rotation``, the IMU);
- ``t``, ``t_o``: the same two trainings on T from random weights.

Scoring: on the held-out target test scenes, per scene, by :func:`trainer.studies.common.
evaluate_model` (every non-middle frame of each 3-frame window as the reference; metrics by
:func:`trainer.metrics.scaled_metrics` under GT median and pose scale). A row is scored with
the stabilisation it would have when deployed: PoseNet's rotation without O, the IMU's (GT)
with O; every mode is kept in ``results.json``, with the per-scene metrics (for bootstrap
intervals). Validation curves: the same protocol on the target val scenes every
``--eval-every`` steps (training is chunked with ``fit --resume``, which continues exactly).

Outputs: ``study_config.json``, ``results.json``, ``results.csv``, ``report.md`` (the table,
laid out like the paper's), ``transfer_curves.png`` (:mod:`trainer.studies.transfer_report`).
Resumable: generated sets, footage, runs, curve points and scores are reused; an ``OUT`` made
with other settings is refused.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stillbox_gen.boundary import OneLineParser
from stillbox_gen.dataset.index import open_resolution_root
from stillbox_gen.factories import RENDERER_CHOICES

from ..errors import ConfigError
from .budgets import add_budget_flag, resolve_budget
from .transfer_data import (
    generate,
    make_footage,
    source_config,
    target_config,
    write_target_textures,
)

FINETUNE_DEFAULT = "--freeze-bn --warmup-posenet 50 --depthnet-lr-scale 0.1"


@dataclass(frozen=True)
class Row:
    name: str
    pretrain: str  # the paper's notation: "S (D+O)" or "—"
    finetune: str  # "—", "T (–)", "T (O)"
    init: bool  # starts from the D+O checkpoint
    trains: bool  # trained on T footage
    orientation: bool  # --supervise-rotation on T (IMU orientation)

    @property
    def modes(self) -> tuple[str, ...]:
        """Stabilisation(s) the row is scored with (as deployed; source-only: both)."""
        if not self.trains:
            return ("posenet_stabilized", "gt_stabilized")
        return ("gt_stabilized",) if self.orientation else ("posenet_stabilized",)


ROWS = (
    Row("source_only", "S (D+O)", "—", True, False, False),
    Row("s_t", "S (D+O)", "T (–)", True, True, False),
    Row("s_t_o", "S (D+O)", "T (O)", True, True, True),
    Row("t", "—", "T (–)", False, True, False),
    Row("t_o", "—", "T (O)", False, True, True),
)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="stillbox-train study transfer", help_hint=True,
                      description="Synthetic D+O pretraining, then unsupervised fine-tuning on "
                                  "other footage, vs training on that footage from scratch.")
    p.add_argument("--out", required=True, help="study folder")
    add = p.add_argument
    add("--source-preset", default="stillbox-rot", help="generator preset of the source S")
    add("--source-scenes", type=int, help="source scenes (budget)")
    add("--source-resolution", type=int, help="source image size, px (budget)")
    add("--source-seed", type=int, default=0)
    add("--target-scenes", type=int, help="target scenes, train/val/test (budget)")
    add("--target-split", type=float, nargs=3, default=(0.6, 0.1, 0.3),
        metavar=("TRAIN", "VAL", "TEST"), help="target split fractions")
    add("--target-resolution", type=int, help="target image size, px (budget)")
    add("--target-fov", type=float, default=60.0, help="target horizontal FOV, degrees")
    add("--target-max-heading", type=float, default=20.0,
        help="largest angle, degrees, between the target's motion and its optical axis")
    add("--target-angular-speed", type=float, nargs=2, default=(0.0, 0.3), metavar=("MIN", "MAX"))
    add("--target-displacement", type=float, nargs=2, default=(0.15, 0.3), metavar=("MIN", "MAX"),
        help="target metres per frame")
    add("--target-ambient", type=float, default=0.25, help="target ambient share (lit)")
    add("--target-textures", help="texture folder of the target (default: procedural "
        "patterns of seeds the source never uses, written to OUT/target_textures)")
    add("--target-seed", type=int, default=7)
    add("--frames", type=int, help="frames per scene, source and target (budget)")
    add("--pretrain-steps", type=int, help="D+O pretraining steps (budget)")
    add("--steps", type=int, help="steps of every fine-tune / scratch row (budget)")
    add("--eval-every", type=int, help="validation-curve period, steps (budget)")
    add("--batch-size", type=int, help="training batch (budget)")
    add_budget_flag(p, "transfer")
    add("--threads", type=int, default=1, help="torch threads (training and scoring)")
    add("--device", default="cpu")
    add("--fit-args", default="", help="extra `fit` flags for every training")
    add("--pretrain-args", default="", help="extra `fit` flags of the D+O pretraining")
    add("--finetune-args", default=FINETUNE_DEFAULT,
        help=f"`fit` flags of the S -> T fine-tunes (default: {FINETUNE_DEFAULT!r})")
    add("--gen-workers", type=int, default=1, help="generator processes")
    add("--renderer", default="gl", choices=RENDERER_CHOICES, help=argparse.SUPPRESS)
    return p


# Settings that do not change results (a rerun may change them freely); the budget's name and
# record neither: the values it resolved to are compared one by one.
_FREE = ("out", "threads", "device", "gen_workers", "budget", "budget_record")


def parse_args(argv: list[str]) -> argparse.Namespace:
    a = build_parser().parse_args(argv)
    resolve_budget(a, "transfer")
    checks = [
        (min(a.source_scenes, a.target_scenes) >= 3, "--source-scenes / --target-scenes >= 3"),
        (min(a.pretrain_steps, a.steps, a.eval_every, a.batch_size) >= 1,
         "--pretrain-steps, --steps, --eval-every and --batch-size must be >= 1"),
        (a.batch_size >= 2, "--batch-size must be >= 2 (BatchNorm)"),
        (a.frames >= 3, "--frames must be >= 3 (3-frame windows)"),
        (a.threads >= 0, "--threads must be >= 0"),
        (all(f > 0 for f in a.target_split), "--target-split needs three fractions > 0"),
    ]
    for ok, why in checks:
        if not ok:
            raise ConfigError(f"study transfer: {why}")
    from ..fit_args import check_extra_fit_args

    for flag in ("fit_args", "pretrain_args", "finetune_args"):  # every run is unsupervised
        check_extra_fit_args(getattr(a, flag), ("unsupervised",),
                             f"study transfer: --{flag.replace('_', '-')}")
    return a


# ----------------------------------------------------------------------------- training


def _fit(argv: list[str], run: Path, steps: int, total: int = 0) -> Path:
    """``fit`` ``argv`` in ``run`` up to ``steps`` (resuming its last.pt); returns last.pt.
    ``total``: the steps of the whole training when it is trained in chunks (its LR schedule
    spans them all, ``fit --schedule-steps``; 0 = ``steps``)."""
    from ..checkpoint import load_checkpoint
    from ..fit_args import build_fit_config
    from ..loop import fit

    last = run / "last.pt"
    argv = [*argv, "--out", str(run), "--max-steps", str(steps),
            "--schedule-steps", str(total or steps)]
    if last.is_file():
        if int(load_checkpoint(last)["step"]) >= steps:
            return last
        argv.append("--resume")
    cfg, run_dir, resume = build_fit_config(argv)
    fit(cfg, run_dir, resume=resume)
    return last


def common_fit_args(a: argparse.Namespace) -> list[str]:
    return ["--method", "unsupervised", "--batch-size", str(a.batch_size), "--device", a.device,
            "--threads", str(a.threads), "--workers", "0", "--image-every", "0",
            "--log-every", "10", *shlex.split(a.fit_args)]


def row_fit_args(a: argparse.Namespace, row: Row, footage: Path, pretrained: Path) -> list[str]:
    argv = [*common_fit_args(a), "--data", str(footage), "--val-every", str(a.steps),
            "--ckpt-every", str(a.eval_every)]
    if row.init:
        argv += ["--init", str(pretrained), *shlex.split(a.finetune_args)]
    if row.orientation:
        argv.append("--supervise-rotation")
    return argv


# ----------------------------------------------------------------------------- scoring


#: test_scores.json layout; a cache of another version is recomputed, never misread
#: (3: the checkpoint's recipe and the per-image-median constant on the same pairs)
SCORES_VERSION = 3


def score(spec: str, seqs, a: argparse.Namespace, modes: tuple[str, ...]) -> dict[str, Any]:
    """Metrics of checkpoint ``LABEL=PATH`` on the test sequences ``seqs``, in one pass
    (:func:`trainer.eval.windows.evaluate_windows`, images grouped by scene):
    ``{"version", "sha256", "recipe", "pairs", "posenet_rot_err_deg", "aggregate": {mode:
    {scale: m}}, "constant": m, "per_scene": [{"scene": "shard/position", mode: {scale: m}},
    ...]}``. ``aggregate`` is the mean over every image with ``ci95`` (a bootstrap over the
    test scenes, :func:`trainer.eval.bootstrap.accumulator_ci`) and ``scenes``; ``constant``
    the per-image-median constant on the same pairs and pixels, the same way."""
    from ..device import resolve_device
    from ..eval.windows import CONSTANT, evaluate_windows
    from ..metrics import SCALES
    from .common import load_model

    device = resolve_device(a.device)
    m = load_model(spec, device, None)
    w = evaluate_windows(m.models, seqs, a.batch_size, device, modes=tuple(modes),
                         constant=True)
    per_scene = [{"scene": f"{q.shard}/{q.position}",
                  **{mode: {s: w.accs[mode, s].result(g) for s in SCALES} for mode in modes}}
                 for g, q in enumerate(seqs)]  # group g = the g-th sequence given
    return {"version": SCORES_VERSION, "sha256": m.sha256, "recipe": m.cfg.recipe,
            "pairs": w.pairs, "constant": w.result(CONSTANT, "gt_scale"),
            "posenet_rot_err_deg": w.pose_errors_deg().get("rot_err_deg"),
            "aggregate": {mode: {s: w.result(mode, s) for s in SCALES} for mode in modes},
            "per_scene": per_scene}


def cached_score(cache: Path, spec: str, seqs, a, modes) -> dict[str, Any]:
    """:func:`score`, reused from ``cache`` when it was computed for the same file."""
    import hashlib

    path = spec.partition("=")[2]
    sha = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    if cache.is_file():
        saved = json.loads(cache.read_text())
        if (saved.get("version") == SCORES_VERSION and saved.get("sha256") == sha
                and set(saved["aggregate"]) >= set(modes)):
            return saved
    res = score(spec, seqs, a, modes)
    tmp = cache.with_name(f".{cache.name}.tmp")
    tmp.write_text(json.dumps(res, indent=1) + "\n")
    os.replace(tmp, cache)
    return res


# ----------------------------------------------------------------------------- driver


def check_settings(out: Path, a: argparse.Namespace) -> dict[str, Any]:
    """The study's settings; ConfigError (one line) when ``out`` holds another study's."""
    args = {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(a).items()}
    path = out / "study_config.json"
    if path.is_file():
        try:
            saved = json.loads(path.read_text(encoding="utf-8"))["args"]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ConfigError(f"study transfer: cannot read {path}: {e}") from None
        for k, v in args.items():
            if k not in _FREE and saved.get(k) != v:
                raise ConfigError(f"study transfer: {out} holds a study with --"
                                  f"{k.replace('_', '-')} {saved.get(k)!r}, not {v!r}: use "
                                  "another --out (or the same settings to resume)")
    return args


def curve_points(a, row: Row, run: Path, argv: list[str], pretrained: Path, val) -> list:
    """Train ``row`` in chunks of ``--eval-every`` steps; after each chunk score last.pt on the
    target val scenes (the row's mode). ``[(step, aggregate)]``, step 0 = the start (the
    pretrained checkpoint) for fine-tunes. Points are cached in ``run/curve/``."""
    mode = row.modes[0]
    points = []
    if row.init:
        res = cached_score(pretrained.parent / f"val_{mode}.json", f"pretrained={pretrained}",
                           val, a, (mode,))
        points.append((0, res["aggregate"][mode]))
    ends = sorted({*range(a.eval_every, a.steps, a.eval_every), a.steps})
    (run / "curve").mkdir(parents=True, exist_ok=True)
    for k in ends:
        cache = run / "curve" / f"{k:06d}.json"
        if not cache.is_file():
            last = _fit(argv, run, k, a.steps)
            from ..checkpoint import load_checkpoint

            if int(load_checkpoint(last)["step"]) != k:
                continue  # trained past k by an earlier study: that point is gone
            cached_score(cache, f"{row.name}@{k}={last}", val, a, (mode,))
        points.append((k, json.loads(cache.read_text())["aggregate"][mode]))
    return points


def run_study(a: argparse.Namespace) -> dict[str, Any]:
    """Generate, pretrain, fine-tune / train from scratch, score, report (results.json)."""
    import torch

    from ..metrics import SCALES
    from ..resources import check_writable
    from .transfer_report import write_outputs

    out = Path(a.out)
    check_writable(out)  # a read-only --out: one line before any data is generated
    if a.target_textures:  # a huge or truncated photo: one line now, not a failed shard later
        from stillbox_gen.world.procedural import TextureError
        from stillbox_gen.world.textures import TextureBank

        try:
            TextureBank.from_dir(a.target_textures, num_procedural=0)
        except TextureError as e:
            raise ConfigError(f"study transfer: --target-textures: {e}") from None
    args = check_settings(out, a)
    textures = Path(a.target_textures) if a.target_textures else out / "target_textures"
    src_cfg, tgt_cfg = source_config(a), target_config(a, textures.absolute())
    out.mkdir(parents=True, exist_ok=True)
    (out / "study_config.json").write_text(json.dumps(
        {"study": "transfer", "args": args, "source": src_cfg.to_dict(),
         "target": tgt_cfg.to_dict()}, indent=2) + "\n")
    if a.threads:
        torch.set_num_threads(a.threads)
    if not a.target_textures:
        write_target_textures(textures)
    src_root = generate(src_cfg, out / "source", a, a.source_resolution)
    tgt_root = generate(tgt_cfg, out / "target", a, a.target_resolution)
    footage = make_footage(out / "target", out / "target_footage", a.target_resolution)
    print(f"study transfer: D+O pretraining on {src_root} ({a.pretrain_steps} steps)", flush=True)
    pre = _fit([*common_fit_args(a), "--data", str(src_root), "--supervise-depth",
                "--supervise-rotation", "--val-every", str(a.pretrain_steps),
                "--ckpt-every", str(a.pretrain_steps), *shlex.split(a.pretrain_args)],
               out / "runs" / "pretrain", a.pretrain_steps)
    target = open_resolution_root(tgt_root)
    val, test = target.sequences("val"), target.sequences("test")
    curves, scores = {}, {}
    for row in ROWS:
        run = out / "runs" / row.name
        ckpt = pre
        if row.trains:
            print(f"study transfer: {row.name} ({row.pretrain} -> {row.finetune}, {a.steps} "
                  "steps)", flush=True)
            argv = row_fit_args(a, row, footage, pre)
            curves[row.name] = curve_points(a, row, run, argv, pre, val)
            ckpt = _fit(argv, run, a.steps)
        run.mkdir(parents=True, exist_ok=True)
        scores[row.name] = cached_score(run / "test_scores.json", f"{row.name}={ckpt}", test, a,
                                        row.modes)
    csv_rows = [{"row": r.name, "pretrain": r.pretrain, "finetune": r.finetune,
                 "stabilization": mode, "scale": s, "recipe": scores[r.name]["recipe"],
                 "steps": a.steps if r.trains else 0, **scores[r.name]["aggregate"][mode][s],
                 "constant": scores[r.name]["constant"]}
                for r in ROWS for mode in r.modes for s in SCALES]
    results = {
        "setup": {"args": args, "pretrain_steps": a.pretrain_steps, "steps": a.steps,
                  "source_root": str(src_root), "target_root": str(tgt_root),
                  "target_footage": str(footage), "test_scenes": len(test),
                  "val_scenes": len(val), "budget": a.budget_record,
                  "rows": {r.name: {"pretrain": r.pretrain, "finetune": r.finetune,
                                    "modes": list(r.modes)} for r in ROWS}},
        "rows": csv_rows,
        "per_scene": {n: s["per_scene"] for n, s in scores.items()},
        "curves": {n: [{"step": k, **agg} for k, agg in pts] for n, pts in curves.items()},
    }
    write_outputs(out, results, csv_rows)
    return results


def main(argv: list[str]) -> int:
    """``stillbox-train study transfer ...`` (``argv`` after ``transfer``)."""
    a = parse_args(argv)
    run_study(a)
    print(f"wrote {Path(a.out) / 'report.md'} (results.csv, results.json, transfer_curves.png)")
    return 0
