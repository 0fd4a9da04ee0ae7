"""Step cost of the speed-run screen's rows, as a ratio to the baseline step (docs/speedrun.md).

    .venv/bin/python bench/speedrun_cost.py --data LC/data/64 [--rounds 3] [--steps 4]
        [--json R.json]

One supervised DepthNet step (forward, loss, backward, optimiser step, EMA update where the row
has one) on one fixed real batch of the learning check's data, fp32, one torch thread. Rounds
time every row in turn (interleaved: a load change on the shared machine hits all of them),
``--steps`` steps per row per round after 2 warm-up steps. Cost = process CPU seconds per step
(robust to other processes; one thread, so CPU time ~ wall time on an idle core), median over
rounds; samples/s = batch / cost. Schedule and peak LR cost nothing per step and are not
rows here.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from trainer.config import OptimConfig, TrainConfig  # noqa: E402
from trainer.data.pairs import TrainPairs, batch_to, load_sequences, train_loader  # noqa: E402
from trainer.ema import WeightEMA  # noqa: E402
from trainer.methods import run_config  # noqa: E402
from trainer.methods.supervised import SupervisedMethod, SupervisedOptions  # noqa: E402
from trainer.optimizers import build_optimizer  # noqa: E402

#: row -> (batch size, optimiser settings, loss, EMA decay)
ROWS = {
    "baseline (Adam, log_l1, batch 32)": (32, OptimConfig(), "log_l1", 0.0),
    "EMA 0.99": (32, OptimConfig(), "log_l1", 0.99),
    "AdamW wd 0.05": (32, OptimConfig(optimizer="adamw", weight_decay=0.05), "log_l1", 0.0),
    "log_l1_si loss": (32, OptimConfig(), "log_l1_si", 0.0),
    "l1 loss + SGD (original)": (32, OptimConfig(optimizer="sgd", lr=0.01, dampening=0.9,
                                                 weight_decay=4e-4), "l1", 0.0),
    "Lion": (32, OptimConfig(optimizer="lion", lr=3e-4, betas=(0.9, 0.99)), "log_l1", 0.0),
    "Muon (ConvMuon)": (32, OptimConfig(optimizer="muon", lr=2e-3, momentum=0.95), "log_l1",
                        0.0),
    "batch 16": (16, OptimConfig(), "log_l1", 0.0),
    "batch 64": (64, OptimConfig(), "log_l1", 0.0),
}


class Row:
    def __init__(self, root: Path, batch: int, optim: OptimConfig, loss: str, ema: float):
        self.cfg = run_config(train=TrainConfig(batch_size=batch, bf16=False,
                                                channels_last=False),
                              optim=dataclasses.replace(optim, ema_decay=ema),
                              options=SupervisedOptions(loss=loss, stabilize="off"))
        self.method = SupervisedMethod()
        torch.manual_seed(0)
        self.models = self.method.build_models(self.cfg)
        self.opt = build_optimizer(self.models["depthnet"].parameters(), self.cfg.optim,
                                   torch.device("cpu"))
        self.ema = WeightEMA(self.models, ema) if ema else None
        ds = TrainPairs(load_sequences(str(root), "train"), seed=0)
        self.batch = batch_to(next(iter(train_loader(ds, batch, 0, seed=0))),
                              torch.device("cpu"))
        self.k = 0

    def step(self) -> None:
        loss, _ = self.method.training_step(self.models, self.batch, self.cfg)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.k += 1
        if self.ema is not None:
            self.ema.update(self.models, self.k)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="the learning check's OUT/data/64")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=4)
    p.add_argument("--json", type=Path)
    p.add_argument("--rows", nargs="+", metavar="WORD",
                   help="only the rows whose name contains one of these words (the baseline "
                        "always runs)")
    a = p.parse_args()
    torch.set_num_threads(1)
    first = next(iter(ROWS))
    chosen = {n: s for n, s in ROWS.items()
              if n == first or not a.rows or any(w.lower() in n.lower() for w in a.rows)}
    rows = {name: Row(a.data, *spec) for name, spec in chosen.items()}
    for r in rows.values():
        for _ in range(2):
            r.step()
    cost: dict[str, list[float]] = {n: [] for n in rows}
    wall: dict[str, list[float]] = {n: [] for n in rows}
    for _ in range(a.rounds):
        for name, r in rows.items():
            c, w = time.process_time(), time.perf_counter()
            for _ in range(a.steps):
                r.step()
            cost[name].append((time.process_time() - c) / a.steps)
            wall[name].append((time.perf_counter() - w) / a.steps)
    base = statistics.median(cost[next(iter(rows))])
    out = []
    for name, (batch, *_rest) in chosen.items():
        c = statistics.median(cost[name])
        out.append({"row": name, "batch_size": batch, "cpu_s_per_step": round(c, 4),
                    "wall_s_per_step": round(statistics.median(wall[name]), 4),
                    "step_cost_ratio": round(c / base, 3), "samples_per_s": round(batch / c, 1)})
    print(f"{'row':<34}{'CPU s/step':>11}{'wall s/step':>12}{'x baseline':>11}{'samples/s':>10}")
    for r in out:
        print(f"{r['row']:<34}{r['cpu_s_per_step']:>11.3f}{r['wall_s_per_step']:>12.3f}"
              f"{r['step_cost_ratio']:>11.3f}{r['samples_per_s']:>10.1f}")
    if a.json:
        a.json.write_text(json.dumps({"rounds": a.rounds, "steps": a.steps, "rows": out},
                                     indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
