"""fp32 vs the fast path (bf16 autocast + channels_last), per method and size: the figures
behind the precision policy (trainer/precision.py, docs/training.md).

    .venv/bin/python bench/bench_precision.py [--rounds 3] [--steps 2] [--batch-size 8]
        [--threads 1] [--device cpu] [--json R.json]

Each row times ``fit``'s own step (:func:`trainer.step.train_step`: forward, loss, backward,
fused Adam, the non-finite guard; with bf16 also the start-up probe and, where it fails, the
small-convolution exclusion, as ``fit`` runs it) on one fixed synthetic batch (random frames
and depth, small random motion: speed does not depend on the pixel values), for fp32 and for
the fast path. Interleaved: ``--rounds`` rounds, each timing both variants in turn (the order
alternating), ``--steps`` steps each after one warm-up step, so a load change on a shared
machine hits both; samples/s per second of process CPU time on a CPU (robust to other
processes; use ``--threads 1``), per wall second on CUDA; the table gives the median round's
samples/s and the ratio fast / fp32.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from trainer.config import DataConfig, RunConfig, TrainConfig  # noqa: E402
from trainer.data.pairs import PairSample  # noqa: E402
from trainer.data.sequences import SequenceSample  # noqa: E402
from trainer.device import resolve_device  # noqa: E402
from trainer.finetune import param_groups  # noqa: E402
from trainer.loop import build_optimizer  # noqa: E402
from trainer.methods import get_method  # noqa: E402
from trainer.precision import apply_fast_path_guard, device_kind  # noqa: E402
from trainer.step import FiniteGuard, train_step  # noqa: E402

#: (method, image size) rows
ROWS = (("supervised", 64), ("supervised", 128), ("unsupervised", 64), ("sfmlearner", 64))


def _K(size: int, B: int) -> torch.Tensor:
    f = size / 2.0  # 90 degrees horizontal FOV
    return torch.tensor([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]]).expand(B, 3, 3)


def synthetic_batch(method: str, size: int, B: int, N: int = 3, seed: int = 0):
    """A batch of the method's type: random uint8 frames, depth in 2..50 m, the camera moving
    0.1 m per frame along z, no rotation."""
    g = torch.Generator().manual_seed(seed)
    if method == "supervised":
        depth = 2.0 + 48.0 * torch.rand(B, size, size, generator=g)
        T = torch.eye(4).repeat(B, 1, 1)
        T[:, 2, 3] = -0.3
        return PairSample(torch.randint(0, 256, (B, 3, size, size), dtype=torch.uint8,
                                        generator=g),
                          torch.randint(0, 256, (B, 3, size, size), dtype=torch.uint8,
                                        generator=g),
                          depth.clone(), depth, torch.full((B,), 0.3), T, _K(size, B),
                          torch.zeros(B), torch.full((B,), 3))
    poses = torch.eye(4).repeat(B, N, 1, 1)
    poses[:, :, 2, 3] = 0.1 * torch.arange(N)
    return SequenceSample(
        torch.randint(0, 256, (B, N, 3, size, size), dtype=torch.uint8, generator=g),
        _K(size, B), poses, torch.ones(B, dtype=torch.bool), torch.ones(B, dtype=torch.bool),
        torch.full((B,), N // 2), torch.zeros(B, dtype=torch.long),
        2.0 + 48.0 * torch.rand(B, N, 1, size, size, generator=g), torch.zeros(B, 3))


class Variant:
    """One method in one precision, ready to step."""

    def __init__(self, method: str, size: int, B: int, fast: bool, device: torch.device):
        self.method = get_method(method)
        opts = self.method.options_class()
        if method == "supervised":
            opts = type(opts)(stabilize="off")
        self.cfg = RunConfig(method=method, data=DataConfig(workers=0), options=opts,
                             train=TrainConfig(batch_size=B, bf16=fast, channels_last=fast))
        torch.manual_seed(0)
        self.models = {k: m.to(device) for k, m in self.method.build_models(self.cfg).items()}
        apply_fast_path_guard(self.models, self.cfg.train, device)
        for m in self.models.values():
            m.train()
            if fast:
                m.to(memory_format=torch.channels_last)
        self.opt = build_optimizer(param_groups(self.models, self.cfg.optim), self.cfg.optim,
                                   device)
        self.guard = FiniteGuard(self.models)
        self.batch = type(b := synthetic_batch(method, size, B))._make(x.to(device) for x in b)
        self.device = device

    def step(self) -> None:
        train_step(self.method, self.models, self.batch, self.cfg, self.opt, self.device, 0,
                   self.guard)

    def rate(self, steps: int) -> float:
        """samples/s over ``steps`` steps: per second of this process's CPU time on a CPU
        (robust to other processes on a shared machine; with one torch thread it is the
        step's own compute), per wall second on CUDA (synchronised)."""
        cuda = self.device.type == "cuda"
        clock = time.perf_counter if cuda else time.process_time
        if cuda:
            torch.cuda.synchronize()
        t = clock()
        for _ in range(steps):
            self.step()
        if cuda:
            torch.cuda.synchronize()
        return steps * self.cfg.train.batch_size / (clock() - t)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=2, help="timed steps per variant per round")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--threads", type=int, default=1, help="torch threads (0 = torch's default)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--rows", nargs="+", default=[f"{m}:{s}" for m, s in ROWS],
                   help="METHOD:SIZE rows")
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    device = resolve_device(a.device)
    res = {"torch": torch.__version__, "device": str(device), "kind": device_kind(device),
           "threads": torch.get_num_threads(), "batch_size": a.batch_size,
           "load_avg_before": os.getloadavg()[0], "rows": []}
    for row in a.rows:
        method, size = row.split(":")[0], int(row.split(":")[1])
        variants = {fast: Variant(method, size, a.batch_size, fast, device)
                    for fast in (False, True)}
        for v in variants.values():
            v.step()  # warm-up
        rates: dict[bool, list[float]] = {False: [], True: []}
        for r in range(a.rounds):
            for fast in ((False, True) if r % 2 == 0 else (True, False)):
                rates[fast].append(variants[fast].rate(a.steps))
        fp32, fast = (statistics.median(rates[k]) for k in (False, True))
        res["rows"].append({"method": method, "size": size, "fp32_samples_per_s": round(fp32, 2),
                            "fast_samples_per_s": round(fast, 2),
                            "ratio": round(fast / fp32, 3)})
        print(res["rows"][-1], flush=True)
    res["load_avg_after"] = os.getloadavg()[0]
    print(f"\n| method | px | fp32 samples/s | bf16 + channels_last | ratio |   ({device}, "
          f"{res['kind']}, {res['threads']} thread(s), batch {a.batch_size}, load avg "
          f"{res['load_avg_before']:.1f} -> {res['load_avg_after']:.1f})")
    print("|---|---:|---:|---:|---:|")
    for r in res["rows"]:
        print(f"| {r['method']} | {r['size']} | {r['fp32_samples_per_s']:.1f} | "
              f"{r['fast_samples_per_s']:.1f} | {r['ratio']:.2f}x |")
    if a.json:
        a.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
