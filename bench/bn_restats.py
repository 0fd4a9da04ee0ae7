"""Re-estimate a supervised checkpoint's BatchNorm statistics, then score both on a test split.

A DepthNet's BatchNorm running statistics are an average over its last ~10 training batches
(momentum 0.1). When those batches are correlated (a stream's shuffle pool: every batch of a
worker's chunk holds the same few dozen scenes), the statistics describe those scenes, and a
checkpoint's score moves with them. This re-estimates them over ``--batches`` batches of
training pairs drawn at random from ``--train-split`` of ``--data`` (training gaps as the run's
``options``: ``min_gap`` / ``max_gap``), with ``torch.optim.swa_utils.update_bn`` (a cumulative
average), writes the checkpoint with the new statistics to ``--out`` and prints the test
metrics of both (pose scale: Abs Rel, RMSE, d<1.25).

    .venv/bin/python bench/bn_restats.py RUN/last.pt --data LC/data/64 --out /tmp/last_bn.pt \
        [--batches 50] [--train-split train] [--split test]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from torch.optim.swa_utils import update_bn

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from trainer.checkpoint import config_from_checkpoint, load_checkpoint, load_models  # noqa: E402
from trainer.data.pairs import TrainPairs, load_sequences, pair_input, train_loader  # noqa: E402
from trainer.eval.evaluate import evaluate  # noqa: E402
from trainer.models import build_depthnet  # noqa: E402

METRICS = ("abs_rel", "rmse", "a1")


def restat(checkpoint: Path, data: Path, split: str, batches: int, seed: int) -> dict:
    """The checkpoint's state with DepthNet's BatchNorm statistics re-estimated over
    ``batches`` random training batches (batch = the run's ``train.batch_size``)."""
    state = load_checkpoint(checkpoint, map_location="cpu")
    cfg = config_from_checkpoint(state)
    if cfg.method != "supervised":
        raise ValueError(f"{checkpoint} is a {cfg.method} checkpoint, not a supervised one")
    net = build_depthnet(cfg.model)
    load_models(state, {"depthnet": net}, only=("depthnet",))
    d, o = cfg.data, cfg.options
    pairs = TrainPairs(load_sequences(str(data), split), d.frame_shift, d.max_depth,
                       d.nominal_displacement, seed=seed, swap=o.swap, flips=o.flips,
                       min_gap=o.min_gap, max_gap=o.max_gap)
    loader = train_loader(pairs, cfg.train.batch_size, 0, seed)
    inputs = (pair_input(b, o.stabilized) for _, b in zip(range(batches), loader, strict=False))
    update_bn(inputs, net)
    state["models"]["depthnet"] = net.state_dict()
    return state


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--data", type=Path, required=True, help="a resolution root (e.g. LC/data/64)")
    p.add_argument("--out", type=Path, required=True, help="where the re-estimated one goes")
    p.add_argument("--batches", type=int, default=50)
    p.add_argument("--train-split", default="train")
    p.add_argument("--split", default="test", help="the split both are scored on")
    p.add_argument("--seed", type=int, default=123)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    if a.batches < 1:
        p.error(f"--batches must be >= 1, got {a.batches}")
    if a.out.resolve() == a.checkpoint.resolve():
        p.error("--out must not be the checkpoint itself")
    torch.set_num_threads(a.threads)
    try:
        state = restat(a.checkpoint, a.data, a.train_split, a.batches, a.seed)
    except (ValueError, OSError) as e:  # CheckpointError, ConfigError: one line, exit 2
        print(f"bn_restats: {e}", file=sys.stderr)
        return 2
    torch.save(state, a.out)
    for name, path in (("as trained", a.checkpoint), (f"BN over {a.batches} batches", a.out)):
        r = evaluate(path, a.data, split=a.split)["pose_scale"]
        print(f"{name:>24}: " + ", ".join(f"{m} {r[m]:.4g}" for m in METRICS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
