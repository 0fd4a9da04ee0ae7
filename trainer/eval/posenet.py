"""Depth and pose evaluation of a checkpoint that has a pose network (the unsupervised method):
what ``stillbox-train eval`` adds to its table for such checkpoints.

Windows of the run's ``frames`` / ``gap`` (:class:`trainer.methods.EvalModels`), target = the
middle frame, every other frame in turn as the reference. Depth: ζ of DepthNet(I_r^stab, I_t)
with the reference stabilised by the pose network's rotation (``stab_posenet``) and by the GT
rotation (``stab_gt``), each under ``pose_scale`` (``ζ · |t_r_t^GT| / D0``: the displacement
magnitude a speedometer gives) and ``gt_scale`` (per-image median), by
:func:`trainer.metrics.scaled_metrics`. Pose: the network's ``T_i_t`` vs GT, rotation angle and
translation-direction angle, in degrees.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from ..data.pairs import batch_to, eval_loader
from ..data.sequences import open_sequences
from ..device import resolve_device
from ..geometry import gt_relative_poses
from ..metrics import SCALES, MetricAccumulator, scaled_metrics, window_pose_errors
from .evaluate import load_for_eval

STABILIZATIONS = (("stab_posenet", False), ("stab_gt", True))  # (label, GT-stabilised)


@torch.no_grad()
def evaluate_posenet_checkpoint(checkpoint: str | Path, data_root: str | Path,
                                split: str = "test", batch_size: int = 8, device: str = "auto",
                                workers: int = 0, max_samples: int = 0) -> dict | None:
    """The evaluation described in the module docstring, as a JSON-able dict; None when the
    checkpoint has no pose network. ``max_samples``: evaluate the first windows only (0 =
    all)."""
    dev = resolve_device(device)
    m = load_for_eval(checkpoint, dev, posenet=True)
    if m.pose is None:
        return None
    d = m.cfg.data
    ds = open_sequences(data_root, split, m.frames, m.gap, with_depth=True,
                        image_size=m.image_size)
    if max_samples and len(ds) > max_samples:
        ds = torch.utils.data.Subset(ds, range(max_samples))
    accs = {f"{st}/{sc}": MetricAccumulator() for st, _ in STABILIZATIONS for sc in SCALES}
    rot, tdir = [], []
    for batch in eval_loader(ds, batch_size, workers):
        batch = batch_to(batch, dev)
        N = batch.imgs.shape[1]
        b = torch.arange(len(batch.tgt), device=dev)
        gt = batch.depth[b, batch.tgt, 0]
        T_gt = gt_relative_poses(batch.poses.double(), batch.tgt)
        for r in range(N):
            if r == N // 2:
                continue
            ref = torch.full_like(batch.tgt, r)
            disp = T_gt[b, ref, :3, 3].norm(dim=-1)
            for st, gt_stab in STABILIZATIONS:
                p = m.pose(batch, ref, gt_stab)
                res = scaled_metrics(p.depth, gt, disp, d.nominal_displacement, d.max_depth)
                for sc in SCALES:
                    accs[f"{st}/{sc}"].add(res[sc])
        # the pose network's poses do not depend on the reference: the last pass's will do
        e = window_pose_errors(p.T_pred, gt_relative_poses(batch.poses.float(), batch.tgt),
                               p.others, batch.has_rotation, batch.has_translation)
        rot.append(e["rot_err"].cpu())
        tdir.append(e["trans_dir_err"].cpu())
    rot_t, tdir_t = torch.cat(rot), torch.cat(tdir)
    return {
        "checkpoint": str(checkpoint), "data": str(data_root), "split": split,
        "seq_length": m.frames, "frame_gap": m.gap, "samples": len(ds),
        "depth": {k: a.result() for k, a in accs.items()},
        "pose": {"rot_err_deg": math.degrees(float(torch.nanmean(rot_t))),
                 "trans_dir_err_deg": math.degrees(float(torch.nanmean(tdir_t))),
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
