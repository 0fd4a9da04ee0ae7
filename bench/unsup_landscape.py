"""Unsupervised loss with GT pose at the GT depth vs blurred / constant / scaled / far depths.

    .venv/bin/python bench/unsup_landscape.py --data DATA/64 [--frame-gap 3] [--batches 4]
        [--set smooth_weight=3 smooth_edge_scale=0.01 ...] [--set ...]

Each ``--set`` group is one option set (UnsupervisedOptions fields; an empty group = the
defaults). Prints, per option set, the loss of every candidate depth map; the method can only
learn depth when ``gt`` has the lowest total. Validation windows (target = middle frame,
reference = first), batch 32.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from trainer.data.pairs import eval_loader  # noqa: E402, I001
from trainer.methods.loss_landscape import depth_candidates, gt_nominal_depth, loss_at_depth  # noqa: E402
from trainer.data.sequences import StillboxSequences  # noqa: E402
from trainer.methods.unsupervised import UnsupervisedOptions  # noqa: E402


def parse_options(pairs: list[str]) -> UnsupervisedOptions:
    base = UnsupervisedOptions()
    kw = {}
    for kv in pairs:
        k, v = kv.split("=", 1)
        kind = type(getattr(base, k))
        kw[k] = (v.lower() in ("1", "true", "yes")) if kind is bool else kind(v)
    return UnsupervisedOptions(**kw)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--frame-gap", type=int, default=1)
    ap.add_argument("--seq-length", type=int, default=3)
    ap.add_argument("--batches", type=int, default=4)
    ap.add_argument("--nominal", type=float, default=0.3, help="D0, metres")
    ap.add_argument("--set", nargs="*", action="append", default=None)
    a = ap.parse_args()
    torch.set_num_threads(1)
    ds = StillboxSequences(a.data, a.split, a.seq_length, a.frame_gap, with_depth=True)
    batches = []
    for i, b in enumerate(eval_loader(ds, 32, 0)):
        if i >= a.batches:
            break
        batches.append(b)
    print(f"{a.data} split {a.split}: {sum(len(b.tgt) for b in batches)} windows, "
          f"N {a.seq_length}, frame gap {a.frame_gap}")
    for group in a.set or [[]]:
        o = dataclasses.replace(parse_options(group), seq_length=a.seq_length,
                                frame_gap=a.frame_gap)
        name = " ".join(group) or "defaults"
        print(f"\n{name}  (lambda {o.smooth_weight}, gamma {o.smooth_edge_scale}, "
              f"{o.smoothness})")
        print(f"  {'depth':10s}{'total':>10s}{'photo s0':>10s}{'smooth s0':>11s}")
        rows = {}
        for b in batches:
            for k, d in depth_candidates(gt_nominal_depth(b, a.nominal)).items():
                r = loss_at_depth(b, d, o, a.nominal)
                rows.setdefault(k, []).append([r["total"], r["photo"], r["smooth"]])
        best = min(rows, key=lambda k: np.mean(rows[k], axis=0)[0])
        for k, v in rows.items():
            t, p, s = np.mean(v, axis=0)
            print(f"  {k:10s}{t:>10.4f}{p:>10.4f}{s:>11.4f}{'  <- lowest' if k == best else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
