"""Learning check: does supervised DepthNet learn depth from motion on generated data?

Generates a few hundred 64 px Still Box scenes (no rotation, 0.1 m/frame; scenes split
80/10/10 into train/val/test), trains DepthNet for ``--steps`` steps on CPU (``best.pt`` chosen
on val), then compares *test* Abs Rel (pose scale, i.e. metric depth from the real
displacement) of ``best.pt`` and ``last.pt`` with the best constant answer: each image's own
median GT depth (which even knows the scale). Goal, for the checkpoint that the validation
split picked (best.pt) on the test split, which nothing saw: Abs Rel <= 0.6 x the constant's
AND RMSE below and d<1.25 above the constant's (Abs Rel alone is passed by a network that
shrinks every depth: a 3-step network scores 0.56 x).

    .venv/bin/python bench/learning_check.py --out /tmp/lc [--scenes 800] [--steps 6000]
        [--loss log_l1|l1] [--bf16] [--channels-last] [--fp32] [--budget-min 20] [--recipe NAME]
        [--stream [--stream-chunk-scenes 32] [--stream-samples-per-scene 40]]

Precision: as ``fit`` decides it (trainer/precision.py: "auto" per device and method, or
``STILLBOX_FAST_PATH``) unless ``--bf16`` / ``--channels-last`` (force them on) or ``--fp32``
(both off) are given; the report records what the run used.

``--budget-min MIN`` trains for that many minutes (``fit --time-budget``: the schedule is
fitted to the budget, ``--steps`` no longer caps it unless given). ``--recipe NAME`` trains
with a named recipe (trainer.recipes, docs/speedrun.md) instead of the check's own settings
(lr, schedule, loss, head init, BatchNorm); the data, batch, seed, threads, precision and
validation stay the check's. The report gives Abs Rel, RMSE and d<1.25 of best.pt and last.pt
against the constant (Abs Rel alone rewards shrinking far depths).

``--stream`` trains on fresh scenes instead of the generated train split: ``fit --data
stream:stillbox:...`` at the same resolution, generator seed ``data_seed + 1 + seed`` (never
the generated dataset's seed, so no test scene is streamed), validated on the stream's own 16
validation scenes; the test split, the constant and the report stay the generated dataset's.
``--stream-chunk-scenes`` is the number of scenes mixed in one loader worker's shuffle pool
(every batch is drawn from one pool), ``--stream-samples-per-scene`` the training pairs drawn
from each rendered scene.

Writes ``OUT/learning_check.json`` and prints one summary line. Re-running reuses the dataset.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from trainer.checkpoint import load_checkpoint  # noqa: E402
from trainer.config import DataConfig, ModelConfig, OptimConfig, TrainConfig  # noqa: E402, I001
from trainer.data.pairs import EvalPairs, eval_loader, load_sequences  # noqa: E402
from trainer.eval.evaluate import evaluate  # noqa: E402
from trainer.loop import fit  # noqa: E402
from trainer.methods import run_config  # noqa: E402
from trainer.methods.supervised import SupervisedOptions  # noqa: E402
from trainer.metrics import MetricAccumulator, scaled_metrics  # noqa: E402
from trainer.recipes import apply_recipe, recipe_names  # noqa: E402

#: The check's world: what generate() writes and what --stream renders (one place, so the two
#: cannot drift apart).
PRESET, RESOLUTION = "stillbox", 64


def generate(out: Path, scenes: int, seed: int) -> Path:
    if not (out / "dataset.json").is_file():
        cmd = [sys.executable, "-m", "stillbox_gen", "generate", "--preset", PRESET,
               "--scenes", str(scenes), "--resolutions", str(RESOLUTION),
               "--scenes-per-shard", "20", "--seed", str(seed), "--out", str(out), "--quiet",
               "--workers", "2",
               "--set", "output.split_fractions=0.8,0.1,0.1"]
        subprocess.run(cmd, check=True, cwd=ROOT)
    return out / str(RESOLUTION)


def constant_baseline(root: Path, split: str, d: DataConfig) -> dict:
    """Abs Rel etc. of predicting each image's own median valid GT depth everywhere."""
    ds = EvalPairs(load_sequences(str(root), split), d.frame_shift, d.max_depth,
                   d.nominal_displacement)
    acc = MetricAccumulator()
    for b in eval_loader(ds, 64, 0):
        # ones rescaled by the GT median ratio = each image's median GT depth everywhere
        acc.add(scaled_metrics(torch.ones_like(b.depth), b.depth, b.displacement,
                               d.nominal_displacement, d.max_depth,
                               scales=("gt_scale",))["gt_scale"])
    return acc.result()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--scenes", type=int, default=800)
    p.add_argument("--steps", type=int, default=None,
                   help="optimiser steps (default 6000; with --budget-min: no cap)")
    p.add_argument("--budget-min", type=float, default=0.0,
                   help="train for this many minutes (fit --time-budget); 0 = by --steps")
    p.add_argument("--recipe", choices=recipe_names("supervised"),
                   help="a named recipe instead of the check's own optimiser / loss settings")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--seed", type=int, default=0, help="training seed (init, data order)")
    p.add_argument("--data-seed", type=int, default=0, help="dataset generation seed")
    p.add_argument("--head-init-depth", type=float, default=10.0,
                   help="DepthNet prediction-head init depth (0 = 2017 He init)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (1: 4-5x faster than 2 when the 2 cores are shared)")
    p.add_argument("--bf16", action="store_true", default=None,
                   help="bf16 autocast (training only; default: as fit decides)")
    p.add_argument("--channels-last", action="store_true", default=None,
                   help="channels_last memory format (default: as fit decides)")
    p.add_argument("--fp32", action="store_true", help="no bf16, no channels_last")
    p.add_argument("--no-batch-norm", action="store_true", help="DepthNet without BatchNorm")
    p.add_argument("--val-every", type=int, default=0,
                   help="validate (and maybe save best.pt) every N steps (0 = steps / 10)")
    p.add_argument("--loss", default="log_l1", choices=("l1", "log_l1"),
                   help="supervised loss (l1 = the 2017 recipe)")
    p.add_argument("--stream", action="store_true",
                   help="train on fresh streamed scenes (the test split stays the dataset's)")
    p.add_argument("--stream-chunk-scenes", type=int, default=32,
                   help="with --stream: scenes in one worker's shuffle pool")
    p.add_argument("--stream-samples-per-scene", type=int, default=40,
                   help="with --stream: training pairs drawn from each rendered scene")
    a = p.parse_args()
    if a.stream and (a.stream_chunk_scenes < 1 or a.stream_samples_per_scene < 1):
        p.error("--stream-chunk-scenes and --stream-samples-per-scene must be >= 1")
    if a.fp32 and (a.bf16 or a.channels_last):
        p.error("--fp32 turns bf16 and channels_last off: drop --bf16 / --channels-last")
    if a.fp32:
        a.bf16 = a.channels_last = False
    if a.steps is None:
        a.steps = 10**9 if a.budget_min else 6000
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    root = generate(a.out / "data", a.scenes, a.data_seed)
    t_gen = time.time() - t0
    train_root = stream_spec(a) if a.stream else str(root)
    cfg = run_config(
        data=DataConfig(root=train_root, workers=a.workers, val_max_pairs=256),
        model=ModelConfig(head_init_depth=a.head_init_depth,
                          batch_norm=not a.no_batch_norm),
        optim=OptimConfig(lr=a.lr, schedule="cosine", warmup_steps=50),
        train=TrainConfig(max_steps=a.steps, batch_size=a.batch_size, seed=a.seed,
                          time_budget_min=a.budget_min,
                          val_every=a.val_every or (250 if a.budget_min else
                                                    max(1, a.steps // 10)),
                          ckpt_every=250 if a.budget_min else max(1, a.steps // 5),
                          log_every=50, threads=a.threads, bf16=a.bf16,
                          channels_last=a.channels_last),
        options=SupervisedOptions(loss=a.loss),
    ).validate()
    if a.recipe:  # the recipe's optimiser, model and loss; the check's data and train settings
        recipe = apply_recipe(cfg, a.recipe)
        cfg = recipe.replace(data=cfg.data, train=cfg.train)
    run = a.out / "run"
    t1 = time.time()
    fit(cfg, run, resume=(run / "last.pt").is_file())
    t_train = time.time() - t1
    used = json.loads((run / "config.json").read_text())["train"]  # auto resolved by fit
    res = evaluate(run / "best.pt", root, split="test")
    last = evaluate(run / "last.pt", root, split="test")
    base = constant_baseline(root, "test", cfg.data)
    ratio = res["pose_scale"]["abs_rel"] / base["abs_rel"]
    passed = beats_goal(res["pose_scale"], base)
    curve = val_curve(run / "metrics.csv", "val/abs_rel")
    steps_done = int(load_checkpoint(run / "last.pt", map_location="cpu")["step"])
    report = {
        "scenes": a.scenes, "data_seed": a.data_seed, "seed": a.seed, "steps": a.steps,
        "train_data": train_root,
        "recipe": cfg.recipe or "(the check's own)", "budget_min": a.budget_min,
        "steps_done": steps_done,
        "loss": cfg.options.loss, "min_gap": cfg.options.min_gap,
        "max_gap": cfg.options.max_gap, "batch_norm": cfg.model.batch_norm,
        "head_init_depth": cfg.model.head_init_depth,
        "depth_activation": cfg.model.depth_activation,
        "batch_size": a.batch_size, "bf16": used["bf16"],
        # what trained (a recipe replaces the check's own --lr and schedule)
        "optim": {k: cfg.optim.__dict__[k] for k in ("optimizer", "lr", "schedule",
                                                      "warmup_steps", "ema_decay")},
        "val_abs_rel": curve, "max_val_jump_last_half": max_jump(curve),
        "channels_last": used["channels_last"], "threads": a.threads,
        "generate_s": round(t_gen, 1), "train_s": round(t_train, 1),
        "samples_per_s": round(steps_done * a.batch_size / max(t_train, 1e-9), 1),
        "split": "test", "test_pairs": res["pairs"],
        "best_step": int(load_checkpoint(run / "best.pt", map_location="cpu")["step"]),
        "depthnet_pose_scale": res["pose_scale"], "depthnet_gt_scale": res["gt_scale"],
        "last_pose_scale": last["pose_scale"],
        "constant_median": base, "abs_rel_ratio": ratio,
        "last_abs_rel_ratio": last["pose_scale"]["abs_rel"] / base["abs_rel"],
        "ratios": {w: {m: r["pose_scale"][m] / base[m] for m in ("abs_rel", "rmse", "a1")}
                   for w, r in (("best", res), ("last", last))},
        "goal": "abs_rel ratio <= 0.6, rmse ratio < 1, a1 ratio > 1", "passed": passed,
    }
    (a.out / "learning_check.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"test Abs Rel (pose scale) {res['pose_scale']['abs_rel']:.4f} (best.pt; last.pt "
          f"{last['pose_scale']['abs_rel']:.4f}) vs constant median "
          f"{base['abs_rel']:.4f}: ratio {ratio:.3f}; "
          f"MAE {res['pose_scale']['mae']:.2f} m vs {base['mae']:.2f} m; RMSE "
          f"{res['pose_scale']['rmse']:.2f} m vs {base['rmse']:.2f} m; d<1.25 "
          f"{res['pose_scale']['a1']:.3f} vs {base['a1']:.3f}; "
          f"train {t_train:.0f} s, {report['samples_per_s']} samples/s; largest val Abs Rel "
          f"jump in the last half {report['max_val_jump_last_half']}: "
          f"{'PASS' if passed else 'FAIL'} (Abs Rel <= 0.6x, RMSE and d<1.25 beat the constant)")
    return 0 if passed else 1


def beats_goal(scores: dict, constant: dict) -> bool:
    """The check's goal on one checkpoint's test metrics: Abs Rel at most 0.6x the
    constant's, RMSE below it and d<1.25 above it (all three: each alone can be gamed)."""
    return (scores["abs_rel"] <= 0.6 * constant["abs_rel"] and scores["rmse"] < constant["rmse"]
            and scores["a1"] > constant["a1"])


def stream_spec(a: argparse.Namespace) -> str:
    """The ``fit --data`` value of ``--stream``: the generated dataset's preset and
    resolution, a generator seed that is never the dataset's (``data_seed + 1 + seed``)."""
    return (f"stream:{PRESET}:resolution={RESOLUTION},"
            f"samples_per_scene={a.stream_samples_per_scene},"
            f"chunk_scenes={a.stream_chunk_scenes},val_scenes=16,"
            f"seed={a.data_seed + 1 + a.seed}")


def val_curve(metrics_csv: Path, tag: str) -> list[tuple[int, float]]:
    """``[(step, value), ...]`` of one tag of a run's ``metrics.csv``, in step order."""
    with open(metrics_csv, newline="") as f:
        return sorted((int(r["step"]), float(r["value"])) for r in csv.DictReader(f)
                      if r["tag"] == tag)


def max_jump(curve: list[tuple[int, float]]) -> float | None:
    """The largest relative change between consecutive validations in the last half of the
    run (``|v[i] / v[i-1] - 1|``; the stability target: at most 0.25); None with < 2 there."""
    if not curve:
        return None
    half = curve[-1][0] / 2
    tail = [v for s, v in curve if s >= half]
    if len(tail) < 2:
        return None
    return max(abs(b / a - 1) for a, b in zip(tail[:-1], tail[1:], strict=True))


if __name__ == "__main__":
    sys.exit(main())
