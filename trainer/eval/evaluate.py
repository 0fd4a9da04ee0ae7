"""Evaluate a checkpoint's DepthNet (of any method) on a split, under both scale protocols.

A checkpoint without a pair network (SfMLearner: one frame in, depth up to scale) is scored on
windows instead, target = the middle frame, each other frame the reference, ``pose_scale``
being "P" (``output · |t_GT| / |t_pred|``, :mod:`trainer.eval.windows`).

Pairs are ``(i, i + frame_shift)`` of every scene (:class:`trainer.data.pairs.EvalPairs`), the
depth is the second frame's. DepthNet's output (nominal displacement D0, bilinearly upsampled
to the image size) is turned into metres two ways by :func:`trainer.metrics.scaled_metrics`
(the one evaluation protocol), reported in two labelled sections:

- ``pose_scale``: ``output * d / D0`` with ``d`` the real distance between the two camera
  centres (what a vehicle with a speedometer knows) - the realistic protocol;
- ``gt_scale``: per-image ``median(gt) / median(pred)`` rescaling - the usual, unrealistic one.

Valid pixels (:func:`trainer.metrics.valid_depth_mask`): ``gt > 0`` and
``gt * D0 / d <= max_depth`` (what the network can represent). No crops, no prediction caps.
When the data has rotation, results are also given per bin of the scene's angular speed.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from stillbox_gen.core.progress import bar

from ..checkpoint import config_from_checkpoint, load_checkpoint
from ..data.pairs import EvalPairs, batch_to, eval_loader, load_sequences, pair_input
from ..device import resolve_device
from ..methods import EvalModels, get_method
from ..metrics import METRIC_LABELS, METRIC_NAMES, SCALES, MetricAccumulator, scaled_metrics

DEFAULT_ROTATION_BINS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, math.inf)  # rad/s edges


def load_for_eval(checkpoint: str | Path, device: torch.device, frame_shift: int | None = None,
                  posenet: bool = False) -> EvalModels:
    """A checkpoint of any method ready for evaluation on ``device``: its method's
    ``eval_models`` (:class:`trainer.methods.EvalModels`; CheckpointError when unusable)."""
    state = load_checkpoint(checkpoint, map_location="cpu")
    cfg = config_from_checkpoint(state)
    return get_method(cfg.method).eval_models(state, cfg, device, frame_shift=frame_shift,
                                              posenet=posenet)


def _bin_label(lo: float, hi: float) -> str:
    return f"[{lo:g}, {hi:g})" if math.isfinite(hi) else f">= {lo:g}"


@torch.no_grad()
def evaluate(checkpoint: str | Path, data_root: str | Path, split: str = "test",
             frame_shift: int | None = None, batch_size: int = 16, device: str = "auto",
             stabilize: str = "auto", rotation_bins: tuple[float, ...] = DEFAULT_ROTATION_BINS,
             workers: int = 0, max_pairs: int = 0) -> dict[str, Any]:
    """Metrics of ``checkpoint`` on ``split`` of resolution root ``data_root`` (see module doc).

    ``stabilize``: "auto" (what the run's DepthNet was trained with, as its method says:
    :attr:`trainer.methods.EvalModels.stabilize`), "on" (warp the first frame by the GT
    rotation), "off". Returns the JSON-able result dict.
    """
    dev = resolve_device(device)
    models = load_for_eval(checkpoint, dev)
    if models.pair is None:  # a monocular method (SfMLearner): windows, its own mode
        return _evaluate_windows(models, checkpoint, data_root, split, batch_size, dev,
                                 workers, max_pairs)
    net, cfg = models.pair, models.cfg
    d = cfg.data
    shift = int(frame_shift or d.frame_shift)
    stab = {"on": True, "off": False}.get(stabilize)
    if stab is None:
        stab = models.stabilize
    seqs = load_sequences(str(data_root), split)
    ds = EvalPairs(seqs, shift, d.max_depth, d.nominal_displacement, max_pairs=max_pairs)
    has_rotation = any(s.angular_speed > 0 for s in seqs)
    edges = np.asarray(rotation_bins, dtype=np.float64)

    accs = {s: MetricAccumulator() for s in SCALES}
    loader = eval_loader(ds, batch_size, workers, pin_memory=dev.type == "cuda")
    for batch in bar(loader, desc=f"eval {split}", unit="batch"):
        batch = batch_to(batch, dev)
        out = net(pair_input(batch, stab)).float()
        metrics = scaled_metrics(out, batch.depth, batch.displacement, d.nominal_displacement,
                                 d.max_depth)
        groups = None
        if has_rotation:
            w = batch.angular_speed.cpu().numpy()
            groups = [int(np.searchsorted(edges, x, side="right") - 1) for x in w]
        for s in SCALES:
            accs[s].add(metrics[s], groups)

    result: dict[str, Any] = {
        "checkpoint": str(checkpoint), "data": str(data_root), "split": split,
        "method": cfg.method, "frame_shift": shift, "pairs": len(ds), "stabilized": stab,
        "nominal_displacement": d.nominal_displacement, "max_depth": d.max_depth,
        "valid_mask": "gt > 0 and gt * D0 / displacement <= max_depth (no crop, no cap)",
        "pose_scale": accs["pose_scale"].result(), "gt_scale": accs["gt_scale"].result(),
    }
    if has_rotation:
        bins = []
        for g in accs["pose_scale"].groups():
            lo, hi = float(edges[g]), float(edges[g + 1]) if g + 1 < len(edges) else math.inf
            bins.append({"angular_speed": _bin_label(lo, hi), "low": lo,
                         "high": hi if math.isfinite(hi) else None,
                         **{s: accs[s].result(g) for s in SCALES}})
        result["rotation_bins"] = bins
    return result


def _evaluate_windows(models: EvalModels, checkpoint, data_root, split: str, batch_size: int,
                      dev: torch.device, workers: int, max_pairs: int) -> dict[str, Any]:
    """:func:`evaluate` of a checkpoint without a pair network: every window of its
    ``frames`` / ``gap`` (target = middle, each other frame the reference), in its own mode
    (:func:`trainer.eval.windows.evaluate_windows`); no rotation bins."""
    from ..data.sequences import open_sequences
    from .windows import evaluate_windows

    cfg, mode = models.cfg, models.modes[0]
    ds = open_sequences(data_root, split, models.frames, models.gap, with_depth=True,
                        image_size=models.image_size)
    w = evaluate_windows(models, ds, batch_size, dev, max_pairs, modes=(mode,), workers=workers)
    return {
        "checkpoint": str(checkpoint), "data": str(data_root), "split": split,
        "method": cfg.method, "frame_shift": models.gap, "pairs": w.pairs, "stabilized": None,
        "mode": mode, "seq_length": models.frames,
        "nominal_displacement": cfg.data.nominal_displacement, "max_depth": cfg.data.max_depth,
        "valid_mask": "gt > 0 and gt * D0 / displacement <= max_depth (no crop, no cap)",
        "pose_scale_is": "output * |t_GT| / |t_pred| (true over the pose network's "
                         "displacement, 'P')",
        "pose_scale": w.result(mode, "pose_scale", ci=False),
        "gt_scale": w.result(mode, "gt_scale", ci=False),
    }


def format_table(result: dict[str, Any]) -> str:
    """Human-readable table of an :func:`evaluate` result."""
    lines = [f"{result['split']} split, {result['pairs']} pairs (frame shift "
             f"{result['frame_shift']}, {result['pose_scale']['images']} images with valid depth)"]
    lines.append(f"{'metric':<12}{'pose_scale':>12}{'gt_scale':>12}")
    for k in METRIC_NAMES:
        lines.append(f"{METRIC_LABELS[k]:<12}{result['pose_scale'][k]:>12.4f}"
                     f"{result['gt_scale'][k]:>12.4f}")
    if result.get("rotation_bins"):
        lines.append("")
        lines.append(f"{'|w| rad/s':<14}{'images':>8}{'AbsRel pose':>13}{'AbsRel gt':>11}")
        for b in result["rotation_bins"]:
            lines.append(f"{b['angular_speed']:<14}{b['pose_scale']['images']:>8}"
                         f"{b['pose_scale']['abs_rel']:>13.4f}{b['gt_scale']['abs_rel']:>11.4f}")
    return "\n".join(lines)


def write_json(path: str | Path, result: dict[str, Any]) -> None:
    """Atomic JSON write (NaN written as null)."""
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list):
            return [clean(v) for v in x]
        return x

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(clean(result), indent=2) + "\n")
    os.replace(tmp, path)
