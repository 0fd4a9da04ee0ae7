"""THE metrics implementation: depth (Eigen et al.) and pose errors, shared by every method's
validation, ``eval``, the PoseNet evaluation and the study.

Pure functions on torch tensors (numpy arrays are accepted and converted). Shapes: ``pred``,
``gt`` and ``valid`` are ``(B, H, W)`` or ``(H, W)``; depths in metres; ``valid`` bool.

Protocol, stated once and applied nowhere else:

- **Valid mask** is explicit and passed in by the caller. The trainer's evaluation uses
  :func:`valid_depth_mask`: ``0 < gt`` and ``gt * D0 / d <= max_depth`` (the depth range the
  network can represent for the pair's real displacement ``d``; with ``d = D0`` that is
  ``0 < gt <= max_depth``). No crops, no caps on the prediction.
- Metrics are computed per image over its valid pixels, then averaged over images (images with
  no valid pixel are left out and counted in ``skipped_images``). ``rmse`` / ``rmse_log`` are
  per-image roots, then averaged (as SfMLearner / the 2018 code do).
- ``rmse_log`` uses ``log(max(pred, 1e-6))`` only to keep the log finite; DepthNet's ELU+1
  output is positive anyway. Computations are float64.

Scale modes (label the results with them): :func:`scale_gt_median` (per-image median ratio, the
usual but unrealistic protocol) and :func:`scale_from_displacement` (DepthNet's convention,
``depth = output * d / D0`` with the real displacement ``d``, what a speedometer gives; for a
monocular network, ``output * d / |t_pred|`` with its pose network's translation: the "P"
scale of the 2018 paper's SfMLearner rows). :func:`scaled_metrics` is THE evaluation protocol
built on them: from a network's output, the GT depth and the displacement, the per-image
metrics under ``pose_scale`` and ``gt_scale`` (the latter median-scales the pose-scaled
depth) on pixels that depend on the ground truth only; every evaluation calls it.

Pose errors (radians; no hidden scaling): both arguments are relative transforms with the SAME
convention, ``T_i_t (..., 4, 4)`` (frame-t points into frame i, docs/unsupervised.md); compare
like with like. Translation direction is scale-free, so a monocular PoseNet can be judged
without any scale alignment.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Hashable, Sequence

import numpy as np
import torch

from .geometry import rotation_angle
from .precision import fp32

METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "mae")
METRIC_LABELS = {
    "abs_rel": "Abs Rel", "sq_rel": "Sq Rel", "rmse": "RMSE", "rmse_log": "RMSE log",
    "a1": "d<1.25", "a2": "d<1.25^2", "a3": "d<1.25^3", "mae": "MAE (m)",
}
_LOG_EPS = 1e-6


def _t(x) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(x)) if not isinstance(x, torch.Tensor) else x
    return t.detach()


def _batched(*xs):
    return [t[None] if t.dim() == 2 else t for t in (_t(x) for x in xs)]


def _per_sample(nominal, like: torch.Tensor):
    """A float stays a float; a ``(B,)`` tensor / array becomes ``(B, 1, 1)`` like ``like``."""
    if isinstance(nominal, (int, float)):
        return nominal
    return _t(nominal).to(like.device, like.dtype).reshape(-1, 1, 1)


@fp32
def valid_depth_mask(gt, displacement=None, nominal=0.3,
                     max_depth: float = 100.0) -> torch.Tensor:
    """``(B, H, W)`` bool: ``gt > 0`` and ``gt * nominal / displacement <= max_depth``
    (``displacement (B,)`` metres; None means ``displacement = nominal``; ``nominal`` a float
    or ``(B,)``)."""
    (gt,) = _batched(gt)
    gt = gt.double()
    if displacement is None:
        limit = torch.full((gt.shape[0], 1, 1), max_depth, dtype=gt.dtype, device=gt.device)
    else:
        d = _t(displacement).double().to(gt.device).view(-1, 1, 1)
        limit = d * (max_depth / _per_sample(nominal, d))
    return (gt > 0) & (gt <= limit)


@fp32
def scale_from_displacement(output, displacement, nominal=0.3) -> torch.Tensor:
    """Metric depth from a depth output that corresponds to a displacement ``nominal``:
    ``output * d / nominal``, ``d (B,)`` metres. DepthNet: ``nominal`` = D0 (a float); a
    monocular net scaled by its pose network: ``nominal`` = that network's ``|t|`` ``(B,)``."""
    (output,) = _batched(output)
    d = _t(displacement).to(output.device, output.dtype).reshape(-1, 1, 1)
    return output * (d / _per_sample(nominal, d))


@fp32
def scale_gt_median(pred, gt, valid) -> torch.Tensor:
    """``pred * median(gt[valid]) / median(pred[valid])`` per image (``(B, H, W)``); images
    without a valid pixel, or whose median prediction is not positive (no finite ratio), are
    returned unscaled."""
    pred, gt, valid = _batched(pred, gt, valid)
    out = pred.clone()
    for b in range(pred.shape[0]):
        m = valid[b].bool()
        if m.any():
            med = pred[b][m].median()
            if med > 0:
                out[b] = pred[b] * (gt[b][m].median() / med)
    return out


SCALES = ("pose_scale", "gt_scale")


@fp32
def scaled_metrics(output, gt, displacement, nominal=0.3, max_depth: float = 100.0,
                   scales: Sequence[str] = SCALES, *, output_displacement=None
                   ) -> dict[str, dict[str, torch.Tensor]]:
    """THE evaluation protocol: ``{scale: per_image_metrics(...)}`` for each of ``scales``.

    output: ``(B, H, W)`` depth output (at ``gt``'s size); gt: ``(B, H, W)`` planar z-depth,
    metres; displacement: ``(B,)`` metres between the two camera centres (reference and
    target). nominal: D0, the nominal displacement of the protocol (a float).
    output_displacement: the displacement the output's scale corresponds to: None = ``nominal``
    (DepthNet, whose output is depth for D0), or ``(B,)`` (a monocular network scaled by its
    pose network: that network's ``|t|``, "true over predicted displacement").
    Valid pixels: :func:`valid_depth_mask` with ``nominal`` (``0 < gt`` and
    ``gt * D0 / d <= max_depth``): they depend on the ground truth and the pair only, never
    on a prediction, so every method is scored on the same pixels.
    ``pose_scale``: ``output * d / output_displacement`` (:func:`scale_from_displacement`);
    ``gt_scale``: that depth rescaled per image by ``median(gt) / median(depth)``
    (:func:`scale_gt_median`)."""
    unknown = set(scales) - set(SCALES)
    if unknown:
        raise ValueError(f"unknown scale {sorted(unknown)[0]!r}: choose from {SCALES}")
    valid = valid_depth_mask(gt, displacement, nominal, max_depth)
    depth = scale_from_displacement(output, displacement,
                                    nominal if output_displacement is None else
                                    output_displacement)
    out = {}
    if "pose_scale" in scales:
        out["pose_scale"] = per_image_metrics(depth, gt, valid)
    if "gt_scale" in scales:
        out["gt_scale"] = per_image_metrics(scale_gt_median(depth, gt, valid), gt, valid)
    return out


@fp32
def per_image_metrics(pred, gt, valid) -> dict[str, torch.Tensor]:
    """Every metric per image: ``{name: (B,) float64}`` plus ``valid_pixels (B,)``; images
    without valid pixels get NaN."""
    pred, gt, valid = _batched(pred, gt, valid)
    p, g, m = pred.double(), gt.double(), valid.bool()
    n = m.sum(dim=(-2, -1)).double()
    g_safe = torch.where(m, g, torch.ones_like(g))
    p_safe = torch.where(m, p, torch.ones_like(p))

    def mean(x):
        return torch.where(m, x, torch.zeros_like(x)).sum(dim=(-2, -1)) / n

    diff = p_safe - g_safe
    ratio = torch.maximum(p_safe / g_safe, g_safe / p_safe.clamp_min(_LOG_EPS))
    log_diff = torch.log(p_safe.clamp_min(_LOG_EPS)) - torch.log(g_safe)
    out = {
        "abs_rel": mean(diff.abs() / g_safe),
        "sq_rel": mean(diff**2 / g_safe),
        "rmse": mean(diff**2).sqrt(),
        "rmse_log": mean(log_diff**2).sqrt(),
        "a1": mean((ratio < 1.25).double()),
        "a2": mean((ratio < 1.25**2).double()),
        "a3": mean((ratio < 1.25**3).double()),
        "mae": mean(diff.abs()),
    }
    out["valid_pixels"] = n
    return out


@fp32
def depth_metrics(pred, gt, valid_mask) -> dict[str, float]:
    """Mean over images of :func:`per_image_metrics` (no scaling applied here: scale first)."""
    acc = MetricAccumulator()
    acc.add(per_image_metrics(pred, gt, valid_mask))
    return acc.result()


class MetricAccumulator:
    """Sums per-image metrics over batches, overall and per group (e.g. rotation-speed bin)."""

    def __init__(self):
        self._sum: dict[Hashable, dict[str, float]] = defaultdict(lambda: defaultdict(float))
        self._n: dict[Hashable, int] = defaultdict(int)
        self._skipped: dict[Hashable, int] = defaultdict(int)

    def add(self, per_image: dict[str, torch.Tensor], groups: Sequence[Hashable] | None = None):
        ok = (per_image["valid_pixels"] > 0).cpu().numpy()
        vals = {k: per_image[k].cpu().numpy() for k in METRIC_NAMES}
        for b in range(len(ok)):
            keys = [None] if groups is None else [None, groups[b]]
            for key in keys:
                if not ok[b]:
                    self._skipped[key] += 1
                    continue
                self._n[key] += 1
                for k in METRIC_NAMES:
                    self._sum[key][k] += float(vals[k][b])

    def result(self, group: Hashable = None) -> dict[str, float]:
        n = self._n[group]
        res = {k: (self._sum[group][k] / n if n else float("nan")) for k in METRIC_NAMES}
        res["images"] = n
        res["skipped_images"] = self._skipped[group]
        return res

    def groups(self) -> list[Hashable]:
        return sorted(k for k in set(self._n) | set(self._skipped) if k is not None)

    def group_sums(self, group: Hashable) -> tuple[dict[str, float], int]:
        """``({metric: sum over the group's images}, images)``: what a bootstrap over groups
        (e.g. test scenes, :mod:`trainer.eval.bootstrap`) resamples."""
        return {k: self._sum[group][k] for k in METRIC_NAMES}, self._n[group]


#: The validation key that picks a depth network's best.pt (docs/speedrun.md): the product of
#: the three metrics a record is judged on, with d<1.25 inverted (higher is better).
JOINT_DEPTH_SCORE = "abs_rel_rmse_per_a1"
A1_FLOOR = 1e-3  # one pixel in a thousand within 25 %


def joint_depth_score(results: dict[str, float]) -> float | None:
    """``abs_rel * rmse / a1`` from mean validation ``results`` (None without the three).

    Lower is better. It is the cube of the geometric mean of the three ratios to any reference
    (Abs Rel / ref, RMSE / ref, ref / d<1.25): the reference cancels when two checkpoints are
    compared, and each metric's log enters with the same weight (halving Abs Rel is worth
    doubling d<1.25). Why not one metric (docs/speedrun.md): Abs Rel alone rewards shrinking
    far depths (a best.pt picked on it was worse than a constant on RMSE and d<1.25), and RMSE
    log stayed flat while the other metrics traded; this score moves with all three. ``a1`` is
    floored at :data:`A1_FLOOR`, so that networks with no pixel within 25 % (early in a run)
    still rank by the other two and get a best.pt."""
    if not all(k in results for k in ("abs_rel", "rmse", "a1")):
        return None
    a, r, d = (float(results[k]) for k in ("abs_rel", "rmse", "a1"))
    return a * r / max(d, A1_FLOOR)


# ----------------------------------------------------------------------------- pose errors


@fp32
def rotation_error(R_pred: torch.Tensor, R_gt: torch.Tensor) -> torch.Tensor:
    """Geodesic angle ``(...,)`` radians in ``[0, pi]`` of ``R_pred^T R_gt`` (``(..., 3, 3)``)."""
    return rotation_angle(R_pred.transpose(-1, -2) @ R_gt)


@fp32
def translation_direction_error(t_pred: torch.Tensor, t_gt: torch.Tensor,
                                eps: float = 1e-12) -> torch.Tensor:
    """Angle ``(...,)`` radians in ``[0, pi]`` between translations ``(..., 3)``; the atan2 form
    is accurate for small angles. Zero-length vectors give NaN (the direction is undefined)."""
    cross = torch.linalg.cross(t_pred, t_gt, dim=-1).norm(dim=-1)
    dot = (t_pred * t_gt).sum(-1)
    ang = torch.atan2(cross, dot)
    bad = (t_pred.norm(dim=-1) < eps) | (t_gt.norm(dim=-1) < eps)
    return torch.where(bad, torch.full_like(ang, float("nan")), ang)


@fp32
def pose_errors(T_pred: torch.Tensor, T_gt: torch.Tensor) -> dict[str, torch.Tensor]:
    """``{"rot_err": (...,), "trans_dir_err": (...,), "trans_ratio": (...,)}`` for transforms
    ``(..., 4, 4)``; ``trans_ratio = |t_pred| / |t_gt|`` (1 = right scale)."""
    tp, tg = T_pred[..., :3, 3], T_gt[..., :3, 3]
    return {
        "rot_err": rotation_error(T_pred[..., :3, :3], T_gt[..., :3, :3]),
        "trans_dir_err": translation_direction_error(tp, tg),
        "trans_ratio": tp.norm(dim=-1) / tg.norm(dim=-1),
    }


@fp32
def window_pose_errors(T_pred: torch.Tensor, T_gt: torch.Tensor, others: torch.Tensor,
                       has_rotation: torch.Tensor,
                       has_translation: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-window mean over frames ``i != t`` of the rotation error and the translation
    direction error (radians): ``{"rot_err": (B,), "trans_dir_err": (B,)}``, NaN where the
    ground truth lacks that part. T_pred, T_gt: ``(B, N, 4, 4)`` ``T_i_t``; others:
    ``(B, N-1) int64`` positions ``i != t``; has_rotation / has_translation: ``(B,) bool``."""
    b = torch.arange(T_gt.shape[0], device=T_gt.device)[:, None]
    Tp, Tg = T_pred[b, others], T_gt[b, others]  # (B, N-1, 4, 4)
    rot = rotation_error(Tp[..., :3, :3], Tg[..., :3, :3]).mean(-1)
    rot = torch.where(has_rotation, rot, torch.full_like(rot, float("nan")))
    tdir = translation_direction_error(Tp[..., :3, 3], Tg[..., :3, 3]).mean(-1)
    tdir = torch.where(has_translation, tdir, torch.full_like(tdir, float("nan")))
    return {"rot_err": rot, "trans_dir_err": tdir}
