"""THE window evaluation of a checkpoint of any method (``study rotation``, ``study compare``,
``eval`` of a checkpoint without a pair network): one loop, every method's numbers from the
same pixels.

Windows: ``e.frames`` frames ``e.gap`` apart (:class:`trainer.methods.EvalModels`), target =
the middle frame, every other frame in turn the reference; ``e.predict(batch, ref, mode)``
gives the depth and what its units correspond to; :func:`trainer.metrics.scaled_metrics`
scores it under ``pose_scale`` (``output · |t_r_t^GT| / output_displacement``: D0 for
DepthNet, PoseNet's ``|t_r_t|`` for a monocular network = "P") and ``gt_scale`` (per-image
median). Results are accumulated per test scene (the group), so that
:mod:`trainer.eval.bootstrap` can resample scenes. With ``constant=True`` the per-image-median
constant (every pixel of a target at that image's own median GT depth) is scored on the same
pairs and pixels, as mode :data:`CONSTANT` under ``gt_scale``: the bar a study's rows must
clear.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch

from ..data.pairs import batch_to, eval_loader
from ..data.streaming import sequence_windows
from ..geometry import gt_relative_poses
from ..methods import EvalModels
from ..metrics import SCALES, MetricAccumulator, scaled_metrics, window_pose_errors
from .bootstrap import accumulator_ci

#: the mode name of the per-image-median constant (``accs[CONSTANT, "gt_scale"]``)
CONSTANT = "constant"


@dataclass
class WindowEval:
    """``accs[mode, scale]``: per-scene :class:`MetricAccumulator`; ``pairs``: (target,
    reference) pairs scored; ``rot_err`` / ``trans_dir_err``: per-window pose errors (rad) of
    the pose network, empty without one."""

    accs: dict[tuple[str, str], MetricAccumulator]
    pairs: int = 0
    rot_err: list[torch.Tensor] = field(default_factory=list)
    trans_dir_err: list[torch.Tensor] = field(default_factory=list)

    def result(self, mode: str, scale: str, ci: bool = True) -> dict[str, Any]:
        """Metrics (image means) plus, with ``ci``, ``ci95 {metric: [low, high]}`` and
        ``scenes``."""
        acc = self.accs[mode, scale]
        res = acc.result()
        if ci:
            res["ci95"] = accumulator_ci(acc)
            res["scenes"] = len(acc.groups())
        return res

    def pose_errors_deg(self) -> dict[str, float]:
        if not self.rot_err:
            return {}
        return {"rot_err_deg": math.degrees(float(torch.nanmean(torch.cat(self.rot_err)))),
                "trans_dir_err_deg": math.degrees(float(torch.nanmean(
                    torch.cat(self.trans_dir_err))))}


@torch.no_grad()
def evaluate_windows(e: EvalModels, seqs, batch_size: int, device: torch.device,
                     max_pairs: int = 0, modes: tuple[str, ...] | None = None,
                     workers: int = 0, frames: int | None = None,
                     constant: bool = False) -> WindowEval:
    """Score ``e`` on every window of ``seqs`` (a list of sequences, as
    :func:`trainer.data.streaming.sequence_windows` takes, or a ready windows dataset) in each
    of ``modes`` (default: all of ``e.modes``). ``max_pairs``: about this many (target,
    reference) pairs, windows spread evenly (0 = all). ``frames``: the window length of a
    given dataset when it is not ``e.frames`` (a checkpoint with ``any_window``).
    ``constant``: also score the per-image-median constant (``accs[CONSTANT, "gt_scale"]``)
    on every scored pair, so it is weighted as the model's images are."""
    modes = tuple(e.modes if modes is None else modes)
    d = e.cfg.data
    ds = seqs if isinstance(seqs, torch.utils.data.Dataset) else sequence_windows(
        seqs, e.frames, e.gap, with_depth=True, image_size=e.image_size)
    n = int(frames or e.frames)
    refs = [r for r in range(n) if r != n // 2]
    if max_pairs and len(ds) * len(refs) > max_pairs:
        keep = torch.linspace(0, len(ds) - 1, max(1, max_pairs // len(refs))).round().long()
        ds = torch.utils.data.Subset(ds, sorted(set(keep.tolist())))
    out = WindowEval({(m, s): MetricAccumulator() for m in modes for s in SCALES})
    if constant:
        out.accs[CONSTANT, "gt_scale"] = MetricAccumulator()
    for batch in eval_loader(ds, batch_size, workers):
        batch = batch_to(batch, device)
        b = torch.arange(len(batch.tgt), device=device)
        tgt = batch.tgt
        gt = batch.depth[b, tgt, 0]
        T_gt = gt_relative_poses(batch.poses.double(), tgt)  # (B, N, 4, 4) T_i_t
        scenes = batch.key[:, 0].tolist()
        pose_mode = _pose_mode(e, modes)
        for r in refs:
            ref = torch.full_like(tgt, r)
            disp = T_gt[b, ref, :3, 3].norm(dim=-1)
            for mode in modes:
                p = e.predict(batch, ref, mode)
                if r == refs[0] and p.T_pred is not None and mode == pose_mode:
                    errs = window_pose_errors(p.T_pred, gt_relative_poses(batch.poses.float(),
                                                                          tgt), p.others,
                                              batch.has_rotation, batch.has_translation)
                    out.rot_err.append(errs["rot_err"].cpu())
                    out.trans_dir_err.append(errs["trans_dir_err"].cpu())
                m = scaled_metrics(p.depth.float(), gt, disp, d.nominal_displacement,
                                   d.max_depth, output_displacement=p.output_displacement)
                for s in SCALES:
                    out.accs[mode, s].add(m[s], scenes)
            if constant:  # ones rescaled by the GT median ratio = each image's median GT
                c = scaled_metrics(torch.ones_like(gt, dtype=torch.float32), gt, disp,
                                   d.nominal_displacement, d.max_depth, scales=("gt_scale",))
                out.accs[CONSTANT, "gt_scale"].add(c["gt_scale"], scenes)
            out.pairs += len(tgt)
    return out


def _pose_mode(e: EvalModels, modes: tuple[str, ...]) -> str | None:
    """The first evaluated mode that runs the pose network (its poses are recorded once per
    window: they do not depend on the reference)."""
    return next((m for m in modes if m in e.pose_modes), None)
