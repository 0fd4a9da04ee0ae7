"""Training throughput (samples/s) at 64 and 128 px next to the data loader's alone.

    .venv/bin/python bench/bench_train.py --out /tmp/bench [--steps 15] [--json R.json]

Generates (once) a small Still Box set at 64 and 128 px, then measures:

- loader: ``TrainPairs`` through the DataLoader (JPEG decode with Pillow, .npy depth, pairs,
  flips, collate) for 0/1/2 workers;
- train step: ``fit``'s own step (:func:`trainer.step.train_step`: forward + multi-scale loss
  + backward + (fused) Adam + the non-finite guard) on one fixed real batch, for fp32 and the
  fast path (bf16 autocast + channels_last, with the start-up probe and, where it fails, the
  small-convolution exclusion, as ``fit`` runs it), on the auto device (CUDA when present).
Goal: the loader delivers >= 3x what training consumes (docs/training.md, "Measurements").
Prints a table, optionally JSON.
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

from timing import samples_per_second  # noqa: E402  (bench/timing.py)

from trainer.config import OptimConfig, TrainConfig  # noqa: E402
from trainer.data.pairs import TrainPairs, batch_to, load_sequences, train_loader  # noqa: E402
from trainer.device import resolve_device  # noqa: E402
from trainer.loop import build_optimizer  # noqa: E402
from trainer.methods import run_config  # noqa: E402
from trainer.methods.supervised import SupervisedMethod, SupervisedOptions  # noqa: E402
from trainer.precision import apply_fast_path_guard  # noqa: E402
from trainer.step import FiniteGuard, train_step  # noqa: E402


def generate(out: Path, scenes: int) -> Path:
    if not (out / "dataset.json").is_file():
        cmd = [sys.executable, "-m", "stillbox_gen", "generate", "--preset", "stillbox",
               "--scenes", str(scenes), "--resolutions", "64", "128", "--seed", "1",
               "--scenes-per-shard", "10", "--out", str(out), "--quiet"]
        subprocess.run(cmd, check=True, cwd=ROOT)
    return out


def loader_rate(root: Path, batch: int, workers: int, batches: int) -> float:
    ds = TrainPairs(load_sequences(str(root), "train"), seed=0)
    it = iter(train_loader(ds, batch, workers, seed=0))
    next(it)  # worker start-up is not throughput
    t = time.perf_counter()
    for _ in range(batches):
        next(it)
    return batches * batch / (time.perf_counter() - t)


def train_rate(root: Path, batch: int, steps: int, bf16: bool, channels_last: bool,
               device: torch.device) -> float:
    cfg = run_config(train=TrainConfig(batch_size=batch, bf16=bf16, channels_last=channels_last),
                    optim=OptimConfig(), options=SupervisedOptions())
    method = SupervisedMethod()
    torch.manual_seed(0)
    models = {k: m.to(device) for k, m in method.build_models(cfg).items()}
    apply_fast_path_guard(models, cfg.train, device)
    if channels_last:
        for m in models.values():
            m.to(memory_format=torch.channels_last)
    opt = build_optimizer(models["depthnet"].parameters(), cfg.optim, device)
    ds = TrainPairs(load_sequences(str(root), "train"), seed=0)
    b = batch_to(next(iter(train_loader(ds, batch, 0, seed=0))), device)
    guard = FiniteGuard(models)

    def step():
        train_step(method, models, b, cfg, opt, device, 0, guard)

    return samples_per_second(step, steps, batch, device, warmup=3)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--scenes", type=int, default=60)
    p.add_argument("--steps", type=int, default=15)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--device", default="auto")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0 = default)")
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    data = generate(a.out / "data", a.scenes)
    device = resolve_device(a.device)
    res = {"device": str(device), "torch_threads": torch.get_num_threads(),
           "load_avg_before": os.getloadavg()[0], "batch_size": a.batch_size, "rows": []}
    for size in (64, 128):
        root = data / str(size)
        for workers in (0, 1, 2):
            r = loader_rate(root, a.batch_size, workers, max(8, a.steps))
            res["rows"].append({"size": size, "what": f"loader, {workers} workers",
                                "samples_per_s": round(r, 1)})
            print(res["rows"][-1], flush=True)
        for bf16, cl in ((False, False), (True, True)):
            r = train_rate(root, a.batch_size, a.steps, bf16, cl, device)
            name = "train step, " + ("bf16 + channels_last" if bf16 else "fp32")
            res["rows"].append({"size": size, "what": name, "samples_per_s": round(r, 1)})
            print(res["rows"][-1], flush=True)
    res["load_avg_after"] = os.getloadavg()[0]
    print(f"\n{'px':>4}  {'what':<32}{'samples/s':>10}   (device {device}, "
          f"load avg {res['load_avg_before']:.1f} -> {res['load_avg_after']:.1f})")
    for r in res["rows"]:
        print(f"{r['size']:>4}  {r['what']:<32}{r['samples_per_s']:>10.1f}")
    if a.json:
        a.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
