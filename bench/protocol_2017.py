"""A supervised DepthNet checkpoint scored two ways: this project's protocol and the 2017 code's.

    .venv/bin/python bench/protocol_2017.py --checkpoint RUN/best.pt --data LC/data/64 \\
        [--split test] [--json R.json]

Ours (``stillbox-train eval``, trainer/metrics.py): the finest prediction (1/4 of the input)
is upsampled bilinearly to the input size and scored on every valid pixel of the
full-resolution ground truth. The 2017 code's validation (DepthNet's ``train.py`` /
``loss.py``) scores the finest prediction at its own size against the ground truth
area-averaged to that size: edges and thin structures are averaged away before scoring, so
its figures (the published L1 of 4.65 m at 64 px) are not comparable with ours. Both at pose
scale (metric depth from the real displacement), at the run's frame gap, and the per-image
GT-median constant under each. Prints one table; ``--json`` writes it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from trainer.checkpoint import load_checkpoint, load_models  # noqa: E402
from trainer.data.pairs import EvalPairs, eval_loader, load_sequences, pair_input  # noqa: E402
from trainer.methods import config_from_dict  # noqa: E402
from trainer.metrics import MetricAccumulator, per_image_metrics, valid_depth_mask  # noqa: E402
from trainer.models import build_depthnet  # noqa: E402

METRICS = ("abs_rel", "rmse", "a1", "rmse_log", "mae")


def pooled(depth: torch.Tensor, valid: torch.Tensor, size) -> tuple[torch.Tensor, torch.Tensor]:
    """``depth (B, H, W)`` metres area-averaged over its ``valid`` pixels to ``size`` (h, w);
    returns ``(B, h, w)`` depth and the mask of cells with any valid pixel."""
    v = valid.double()[:, None]
    num = F.adaptive_avg_pool2d(torch.where(valid, depth, 0).double()[:, None], size)
    den = F.adaptive_avg_pool2d(v, size)
    return (num / den.clamp_min(1e-12))[:, 0], den[:, 0] > 0


def median_constant(gt: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Each image's median valid GT everywhere: ``(B, H, W)``."""
    out = torch.ones_like(gt)
    for b in range(gt.shape[0]):
        if valid[b].any():
            out[b] = gt[b][valid[b]].median()
    return out


def score(checkpoint: Path, data: Path, split: str) -> dict[str, dict[str, float]]:
    state = load_checkpoint(checkpoint)
    cfg = config_from_dict(state["config"])
    if cfg.method != "supervised":
        raise SystemExit(f"{checkpoint}: a {cfg.method!r} run; this compares supervised DepthNet")
    net = build_depthnet(cfg.model)
    load_models(state, {"depthnet": net}, only=("depthnet",))
    net.eval()
    d = cfg.data
    ds = EvalPairs(load_sequences(str(data), split), d.frame_shift, d.max_depth,
                   d.nominal_displacement)
    acc = {k: MetricAccumulator() for k in ("ours", "2017", "constant ours", "constant 2017")}
    with torch.no_grad():
        for batch in eval_loader(ds, 32, 0):
            x = pair_input(batch, cfg.options.stabilized)
            low = net(x)[0].float()  # the finest of the 5 predictions, (B, H/4, W/4)
            scale = (batch.displacement / d.nominal_displacement).view(-1, 1, 1)
            gt = batch.depth.double()
            valid = valid_depth_mask(gt, batch.displacement, d.nominal_displacement,
                                     d.max_depth)
            full = F.interpolate(low[:, None], size=gt.shape[-2:], mode="bilinear",
                                 align_corners=False)[:, 0].double() * scale
            gt_low, valid_low = pooled(gt, valid, low.shape[-2:])
            acc["ours"].add(per_image_metrics(full, gt, valid))
            acc["2017"].add(per_image_metrics(low.double() * scale, gt_low, valid_low))
            acc["constant ours"].add(per_image_metrics(median_constant(gt, valid), gt, valid))
            acc["constant 2017"].add(per_image_metrics(median_constant(gt_low, valid_low),
                                                       gt_low, valid_low))
    return {k: {m: a.result()[m] for m in METRICS} for k, a in acc.items()}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True, help="a resolution root")
    p.add_argument("--split", default="test")
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    torch.set_num_threads(1)
    res = score(a.checkpoint, a.data, a.split)
    print(f"| protocol | {' | '.join(METRICS)} |\n|---|{'---:|' * len(METRICS)}")
    for name, r in res.items():
        print(f"| {name} | " + " | ".join(f"{r[m]:.3f}" for m in METRICS) + " |")
    if a.json:
        a.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
