"""Our supervised DepthNet training step against the ORIGINAL DepthNet code's step (Pinard 2017,
github.com/ClementPinard/DepthNet), on the same batch, batch size and threads.

    git clone https://github.com/ClementPinard/DepthNet /tmp/depthnet_orig   # or an archive
    .venv/bin/python bench/bench_vs_original.py --original /tmp/depthnet_orig --out /tmp/bvo \\
        [--sizes 64 128] [--batch-size 32] [--threads 1] [--repeats 7] [--json R.json]

Nothing of the original is copied here: its ``models`` package (``models/DepthNet.py``) and
its ``loss.py`` are imported from ``--original``, and its step is replicated as its
``train.py`` runs it with the paper's command (README: ``--activation-function elu --bn``,
default solver SGD, lr 0.01, momentum 0.9, dampening 0.9, weight decay 4e-4):
``torch.cat`` of the two (already normalised) input frames, ``DataParallel(DepthNet)`` forward,
multi-scale L1 (weights 0.32 ... 0.005) plus its two per-step error metrics on the finest map,
the three ``.item()`` calls, ``zero_grad``, ``backward``, ``step``. Left out: its per-step
TensorBoard scalar and CSV line (file I/O; ``tensorboardX`` is not installed here) and its
DataLoader (both steps get a batch already in memory: the original's loader hands over
normalised float tensors, ours uint8 images that the step converts).

Ours: :class:`trainer.methods.supervised.SupervisedMethod.training_step` with ``fit``'s
defaults (multi-scale L1 on log depth, BatchNorm, fused Adam), timed as ``bench_train.py``
does (:func:`trainer.step.train_step`), in fp32 and with the fast path (bf16 autocast +
channels_last); ``auto`` is what ``fit`` picks for the supervised method on this machine
(:func:`trainer.precision.decide_fast_path`), so its row is the fp32 or the fast-path one.
Like for like: the bench first checks that the two networks have the same parameter count, that
the original's weights load into ours by name, and that both then give the same outputs (shapes
and values) on the batch.

Timing: ``--repeats`` rounds, each timing every variant in turn (interleaved, so a load change
on a shared machine hits all of them), ``--steps`` steps per variant per round after warm-up
steps; samples/s from process CPU time (robust to other processes) and from wall time; the
table gives the best and the median round and the ratio ours / original.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import torch  # noqa: E402
from bench_train import generate  # noqa: E402  (bench/bench_train.py: the same small set)

from trainer.config import OptimConfig, TrainConfig  # noqa: E402
from trainer.data.pairs import TrainPairs, images_to_float, load_sequences, train_loader  # noqa: E402
from trainer.loop import build_optimizer  # noqa: E402
from trainer.methods import run_config  # noqa: E402
from trainer.methods.supervised import SupervisedMethod, SupervisedOptions  # noqa: E402
from trainer.precision import decide_fast_path  # noqa: E402
from trainer.step import FiniteGuard, train_step  # noqa: E402

# The paper's command and train.py's defaults (README "Usage", util.set_arguments).
ORIGINAL_SGD = dict(lr=0.01, momentum=0.9, dampening=0.9, weight_decay=4e-4)
ORIGINAL_WEIGHTS = (0.32, 0.08, 0.02, 0.01, 0.005)
ORIGINAL_STD = 0.2  # its transforms.Normalize(mean 0.5, std 0.2) after /255


def import_original(path: Path):
    """``(models module, loss module)`` of the original checkout at ``path``."""
    if not (path / "models" / "DepthNet.py").is_file() or not (path / "loss.py").is_file():
        raise SystemExit(f"--original {path}: no models/DepthNet.py and loss.py there (a "
                         "checkout of github.com/ClementPinard/DepthNet)")
    sys.path.insert(0, str(path))
    return importlib.import_module("models"), importlib.import_module("loss")


def real_batch(root: Path, batch: int):
    ds = TrainPairs(load_sequences(str(root), "train"), seed=0)
    return next(iter(train_loader(ds, batch, 0, seed=0)))


class Original:
    """The original's model, optimiser and step (module docstring) on one batch."""

    def __init__(self, models_mod, loss_mod, batch):
        torch.manual_seed(0)
        net = models_mod.DepthNet(batch_norm=True, clamp=False, depth_activation="elu")
        self.bare = net
        self.model = torch.nn.DataParallel(net)  # as train.py (a plain call without CUDA)
        self.model.train()
        self.opt = torch.optim.SGD(self.model.parameters(), **ORIGINAL_SGD)
        self.loss = loss_mod.depth_metric_reconstruction_loss
        # what its loader hands over: each frame (x / 255 - 0.5) / 0.2, float32 (C, H, W)
        self.inputs = [(images_to_float(f) - 0.5) / ORIGINAL_STD for f in (batch.ref, batch.tgt)]
        self.target = batch.target.clone()

    def step(self):
        inp = torch.cat(self.inputs, 1)
        output = self.model(inp)
        loss = self.loss(output, self.target, weights=ORIGINAL_WEIGHTS, loss="L1")
        norm_error = self.loss(output[0], self.target, normalize=True)
        metric_error = self.loss(output[0], self.target, normalize=False)
        loss.item(), metric_error.item(), norm_error.item()  # its meters and logs
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()


class Ours:
    """Our step as ``fit`` runs it (and as bench_train.py times it)."""

    def __init__(self, batch, fast: bool):
        self.cfg = run_config(train=TrainConfig(batch_size=len(batch.ref), bf16=fast,
                                               channels_last=fast),
                             optim=OptimConfig(), options=SupervisedOptions(stabilize="off"))
        self.method = SupervisedMethod()
        torch.manual_seed(0)
        self.models = self.method.build_models(self.cfg)
        if fast:
            self.models["depthnet"].to(memory_format=torch.channels_last)
        self.opt = build_optimizer(self.models["depthnet"].parameters(), self.cfg.optim,
                                   torch.device("cpu"))
        self.batch = batch
        self.guard = FiniteGuard(self.models)

    def step(self):
        train_step(self.method, self.models, self.batch, self.cfg, self.opt,
                   torch.device("cpu"), 0, self.guard)


def like_for_like(orig: Original, ours: Ours) -> dict:
    """Parameter counts, output shapes and values with the original's weights loaded into
    ours (same input: ours normalises inside the model, the original before it)."""
    theirs, mine = copy.deepcopy(orig.bare), ours.models["depthnet"]  # BN stats move
    count = {"original": sum(p.numel() for p in theirs.parameters()),
             "ours": sum(p.numel() for p in mine.parameters())}
    twin = type(mine)(batch_norm=True, input_std=ORIGINAL_STD)
    missing = twin.load_state_dict(theirs.state_dict(), strict=True)
    twin.train()
    theirs.train()
    with torch.no_grad():
        a = theirs(torch.cat(orig.inputs, 1))
        b = twin(torch.cat([images_to_float(f) for f in (ours.batch.ref, ours.batch.tgt)], 1))
    return {"parameters": count,
            "state_dict_loads_strict": not (missing.missing_keys or missing.unexpected_keys),
            "output_shapes": {"original": [list(t.shape) for t in a],
                              "ours": [list(t.shape) for t in b]},
            "max_abs_output_diff_m": max(float((x - y).abs().max()) for x, y in zip(a, b,
                                                                                    strict=True))}


def time_round(step, steps: int) -> tuple[float, float]:
    """``(CPU s, wall s)`` of ``steps`` calls."""
    c, w = time.process_time(), time.perf_counter()
    for _ in range(steps):
        step()
    return time.process_time() - c, time.perf_counter() - w


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--original", type=Path, required=True, help="checkout of the original")
    p.add_argument("--out", type=Path, required=True, help="cache of the generated set")
    p.add_argument("--sizes", type=int, nargs="+", default=[64, 128])
    p.add_argument("--scenes", type=int, default=60)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=7, help="interleaved rounds")
    p.add_argument("--steps", type=int, default=3, help="timed steps per variant per round")
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    models_mod, loss_mod = import_original(a.original.resolve())
    data = generate(a.out / "data", a.scenes)
    auto_fast = decide_fast_path(torch.device("cpu"), "supervised")[0]
    res = {"torch": torch.__version__, "threads": torch.get_num_threads(),
           "batch_size": a.batch_size, "auto_fast_path_on_this_cpu": auto_fast,
           "load_avg_before": os.getloadavg()[0], "sizes": []}
    for size in a.sizes:
        batch = real_batch(data / str(size), a.batch_size)
        variants = {"original (fp32)": Original(models_mod, loss_mod, batch),
                    "ours fp32": Ours(batch, fast=False),
                    "ours bf16 + channels_last": Ours(batch, fast=True)}
        check = like_for_like(variants["original (fp32)"], variants["ours fp32"])
        print(f"{size} px like for like: {json.dumps(check)}", flush=True)
        for v in variants.values():
            for _ in range(a.warmup):
                v.step()
        rounds: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}
        for _ in range(a.repeats):
            for name, v in variants.items():
                rounds[name].append(time_round(v.step, a.steps))
        n = a.steps * a.batch_size
        rows = {}
        for name, rs in rounds.items():
            cpu = sorted(n / c for c, _ in rs)
            wall = sorted(n / w for _, w in rs)
            rows[name] = {"cpu_best": cpu[-1], "cpu_median": statistics.median(cpu),
                          "wall_best": wall[-1], "wall_median": statistics.median(wall)}
        rows["ours auto"] = dict(rows["ours bf16 + channels_last" if auto_fast else "ours fp32"])
        res["sizes"].append({"size": size, "check": check, "rows": rows})
        print(f"{size} px: " + json.dumps({k: {q: round(x, 1) for q, x in r.items()}
                                           for k, r in rows.items()}), flush=True)
    res["load_avg_after"] = os.getloadavg()[0]
    print(f"\nsamples/s, batch {a.batch_size}, {res['threads']} torch thread(s), torch "
          f"{torch.__version__}; auto = {'bf16 + channels_last' if auto_fast else 'fp32'} on "
          f"this CPU; load avg {res['load_avg_before']:.1f} -> {res['load_avg_after']:.1f}")
    print(f"{'px':>4}  {'step':<28}{'CPU best':>9}{'CPU med':>9}{'wall best':>10}"
          f"{'wall med':>9}  ours/original (CPU best, median)")
    for s in res["sizes"]:
        base = s["rows"]["original (fp32)"]
        for name, r in s["rows"].items():
            ratio = (f"{r['cpu_best'] / base['cpu_best']:.2f}x, "
                     f"{r['cpu_median'] / base['cpu_median']:.2f}x")
            print(f"{s['size']:>4}  {name:<28}{r['cpu_best']:>9.1f}{r['cpu_median']:>9.1f}"
                  f"{r['wall_best']:>10.1f}{r['wall_median']:>9.1f}  "
                  f"{'' if name.startswith('original') else ratio}")
    if a.json:
        a.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
