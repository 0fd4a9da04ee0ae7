"""Depth and pose evaluation of a checkpoint that has a pose network (the unsupervised method,
SfMLearner): what ``stillbox-train eval`` adds to its table for such checkpoints.

Windows of the run's ``frames`` / ``gap`` (:class:`trainer.methods.EvalModels`), target = the
middle frame, every other frame in turn as the reference. Depth: ζ of DepthNet(I_r^stab, I_t)
with the reference stabilised by the pose network's rotation (``stab_posenet``) and by the GT
rotation (``stab_gt``), each under ``pose_scale`` (``ζ · |t_r_t^GT| / D0``: the displacement
magnitude a speedometer gives) and ``gt_scale`` (per-image median), by
:func:`trainer.metrics.scaled_metrics`. Pose: the network's ``T_i_t`` vs GT, rotation angle and
translation-direction angle, in degrees. SfMLearner checkpoints: ``single_frame`` (depth of
the target alone; ``pose_scale`` = "P", ``· |t_r_t^GT| / |t_r_t^pred|``). One loop for all:
:func:`trainer.eval.windows.evaluate_windows`.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..data.sequences import open_sequences
from ..device import resolve_device
from ..metrics import SCALES
from .evaluate import load_for_eval
from .windows import evaluate_windows

#: table labels of the window modes this evaluation reports (those the checkpoint answers)
LABELS = {"posenet_stabilized": "stab_posenet", "gt_stabilized": "stab_gt",
          "single_frame": "single_frame"}


@torch.no_grad()
def evaluate_posenet_checkpoint(checkpoint: str | Path, data_root: str | Path,
                                split: str = "test", batch_size: int = 8, device: str = "auto",
                                workers: int = 0, max_samples: int = 0) -> dict | None:
    """The evaluation described in the module docstring, as a JSON-able dict; None when the
    checkpoint has no pose network. ``max_samples``: evaluate that many windows, spread
    evenly (0 = all)."""
    dev = resolve_device(device)
    m = load_for_eval(checkpoint, dev, posenet=True)
    if not m.pose_modes:
        return None
    ds = open_sequences(data_root, split, m.frames, m.gap, with_depth=True,
                        image_size=m.image_size)
    modes = tuple(k for k in LABELS if k in m.pose_modes or k in m.modes)
    refs = m.frames - 1
    w = evaluate_windows(m, ds, batch_size, dev, max_pairs=max_samples * refs, modes=modes,
                         workers=workers)
    return {
        "checkpoint": str(checkpoint), "data": str(data_root), "split": split,
        "seq_length": m.frames, "frame_gap": m.gap, "samples": w.pairs // refs,
        "depth": {f"{LABELS[k]}/{sc}": w.result(k, sc, ci=False) for k in modes
                  for sc in SCALES},
        "pose": {**w.pose_errors_deg(),
                 "convention": "T_i_t (target-frame points into frame i), PoseNet vs GT"},
    }


def format_posenet_table(result: dict) -> str:
    """Human-readable table of an :func:`evaluate_posenet_checkpoint` result."""
    keys = list(result["depth"])
    lines = [f"{result['split']} split, {result['samples']} windows of {result['seq_length']} "
             f"frames; PoseNet rotation error {result['pose']['rot_err_deg']:.3f} deg, "
             f"translation direction error {result['pose']['trans_dir_err_deg']:.2f} deg",
             f"{'metric':<10}" + "".join(f"{k:>24}" for k in keys)]
    for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"):
        lines.append(f"{k:<10}" + "".join(f"{result['depth'][c][k]:>24.4f}" for c in keys))
    return "\n".join(lines)
