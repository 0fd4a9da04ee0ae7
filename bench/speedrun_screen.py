"""Speed-run proxy screen: one training per candidate recipe at a FIXED NUMBER OF STEPS, scored
on the learning check's test scenes against the per-image GT-median constant (docs/speedrun.md).

    .venv/bin/python bench/speedrun_screen.py --data LC/data/64 --out /tmp/screen \\
        --name lr1e-3_cos --steps 600 -- --lr 1e-3 --schedule cosine --warmup-steps 100

Everything after ``--`` is passed to ``stillbox-train fit`` on top of the screen's fixed flags
(batch 32, one torch thread, one loader worker, fp32 unless the row gives ``--bf16`` /
``--channels-last``, seed 0, one validation at the end,
``--val-max-pairs 256``): a row is a recipe change, nothing else. Steps, not seconds, are the
budget, so rows stay comparable on a shared machine whose load changes under them; the step
*cost* of each row is measured apart (``bench/speedrun_cost.py``, interleaved).

Each row evaluates ``last.pt`` (the EMA weights when the row uses EMA) on the test split (pose
scale: metric depth from the real displacement) and appends to ``OUT/screen.jsonl``: raw Abs
Rel, RMSE, d<1.25, RMSE log, MAE, their ratios to the constant's, train wall time. The
constant is computed once (``OUT/constant.json``). ``--table`` prints the markdown table of
the rows so far instead of training.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from learning_check import constant_baseline  # noqa: E402  (bench/learning_check.py)

from trainer.config import DataConfig  # noqa: E402
from trainer.eval.evaluate import evaluate  # noqa: E402

METRICS = ("abs_rel", "rmse", "a1", "rmse_log", "mae")
FIXED = ["--batch-size", "32", "--threads", "1", "--workers", "1", "--fp32", "--seed", "0",
         "--val-max-pairs", "256", "--log-every", "50", "--image-every", "0"]
PRECISION_FLAGS = {"--bf16", "--channels-last"}


def constant(out: Path, data: Path) -> dict:
    path = out / "constant.json"
    if not path.is_file():
        path.write_text(json.dumps(constant_baseline(data, "test", DataConfig()), indent=2))
    return json.loads(path.read_text())


def flag(argv: list[str], name: str, default: str) -> str:
    """The value of ``name`` in ``argv`` (the last one given), else ``default``."""
    vals = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == name]
    return vals[-1] if vals else default


def run_row(a, extra: list[str]) -> dict:
    run = a.out / a.name
    if (run / "last.pt").exists():
        raise SystemExit(f"{run} already holds a run: choose another --name")
    steps = flag(extra, "--max-steps", str(a.steps))
    # a precision row (--bf16 / --channels-last) replaces the screen's fixed --fp32
    fixed = [f for f in FIXED if f != "--fp32" or not PRECISION_FLAGS.intersection(extra)]
    cmd = [sys.executable, "-m", "trainer", "fit", "--data", str(a.data), "--out", str(run),
           *fixed, "--max-steps", steps, "--val-every", steps, "--ckpt-every", steps, *extra]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1",
           "OMP_NUM_THREADS": "1"}
    t0 = time.time()
    subprocess.run(cmd, check=True, cwd=ROOT, env=env)
    train_s = time.time() - t0
    base = constant(a.out, a.data)
    common = {"flags": " ".join(extra), "steps": int(steps),
              "batch_size": int(flag(extra, "--batch-size", "32")), "wall_s": round(train_s, 1),
              "load_avg": round(os.getloadavg()[0], 2)}
    rows = [{"name": a.name, **common, **scores(run / "last.pt", a.data, base)}]
    raw = raw_weights(run)
    if raw is not None:  # an EMA row: the same training's own weights are the row without it
        rows.append({"name": f"{a.name} (raw weights, no EMA)", **common,
                     **scores(raw, a.data, base)})
    with open(a.out / "screen.jsonl", "a") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    return rows[0]


def scores(ckpt: Path, data: Path, base: dict) -> dict:
    res = evaluate(ckpt, data, split="test")["pose_scale"]
    return {**{m: res[m] for m in METRICS}, **{f"{m}_x": res[m] / base[m] for m in METRICS}}


def raw_weights(run: Path) -> Path | None:
    """``RUN/last_raw.pt``: last.pt with its trained (not averaged) weights, when the run kept
    a weight EMA (trainer.ema); None otherwise."""
    state = torch.load(run / "last.pt", map_location="cpu", weights_only=True)
    raw = (state.get("extra") or {}).get("raw_models")
    if not raw:
        return None
    state.update(models=raw, extra={}, optimizer=None, scheduler=None)
    torch.save(state, run / "last_raw.pt")
    return run / "last_raw.pt"


def table(out: Path) -> str:
    base = json.loads((out / "constant.json").read_text())
    lines = ["| row | flags | steps | Abs Rel (x const) | RMSE m (x const) | d<1.25 (x const) | "
             "RMSE log |", "|---|---|---|---|---|---|---|",
             f"| constant (per-image GT median) | | | {base['abs_rel']:.3f} (1) | "
             f"{base['rmse']:.2f} (1) | {base['a1']:.3f} (1) | {base['rmse_log']:.3f} |"]
    for ln in (out / "screen.jsonl").read_text().splitlines():
        r = json.loads(ln)
        lines.append(f"| {r['name']} | `{r['flags']}` | {r['steps']} | {r['abs_rel']:.3f} "
                     f"({r['abs_rel_x']:.2f}) | {r['rmse']:.2f} ({r['rmse_x']:.2f}) | "
                     f"{r['a1']:.3f} ({r['a1_x']:.2f}) | {r['rmse_log']:.3f} |")
    return "\n".join(lines)


def main() -> int:
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="the learning check's OUT/data/64")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--name", help="row name (a run folder under --out)")
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--table", action="store_true", help="print the rows so far")
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.table:
        print(table(a.out))
        return 0
    if not a.name:
        p.error("--name is required to run a row")
    torch.set_num_threads(1)
    row = run_row(a, extra)
    print(json.dumps(row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
