"""95 % intervals of image-averaged metrics by a bootstrap over test scenes (any study).

Images of one scene are not independent (same box, textures, motion), so the unit resampled is
the scene: draw ``S`` scenes with replacement from the ``S`` test scenes, recompute the metric
as ``Σ sums / Σ images`` over the drawn scenes (the same image-weighted mean the point estimate
is), repeat ``resamples`` times, take the 2.5th and 97.5th percentiles (percentile bootstrap).
Deterministic: ``numpy.random.default_rng(seed)``. With one scene the interval is the point.

Inputs come from :meth:`trainer.metrics.MetricAccumulator.group_sums` with the scene as group.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence

import numpy as np

from ..metrics import METRIC_NAMES, MetricAccumulator


def bootstrap_ci(sums: np.ndarray, counts: np.ndarray, resamples: int = 1000, level: float = 0.95,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``sums (S, M)`` per-scene sums of M metrics, ``counts (S,)`` images per scene ->
    ``(low (M,), high (M,))`` percentile-bootstrap interval of ``Σ sums / Σ counts``
    resampling the S scenes. NaN where no image at all."""
    sums, counts = np.asarray(sums, dtype=np.float64), np.asarray(counts, dtype=np.float64)
    S = len(counts)
    if S == 0 or counts.sum() == 0:
        nan = np.full(sums.shape[1] if sums.ndim == 2 else 0, np.nan)
        return nan, nan.copy()
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, S, size=(int(resamples), S))
    n = counts[idx].sum(1)  # (R,)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = sums[idx].sum(1) / n[:, None]  # (R, M)
    means = means[n > 0]
    a = (1.0 - level) / 2.0
    return np.quantile(means, a, axis=0), np.quantile(means, 1.0 - a, axis=0)


def accumulator_ci(acc: MetricAccumulator, groups: Sequence[Hashable] | None = None,
                   metrics: Sequence[str] = METRIC_NAMES, **kw) -> dict[str, list[float]]:
    """``{metric: [low, high]}`` from an accumulator whose groups are the scenes (all of its
    groups unless ``groups`` is given); ``kw``: :func:`bootstrap_ci`'s."""
    groups = list(acc.groups() if groups is None else groups)
    rows = [acc.group_sums(g) for g in groups]
    sums = np.array([[s[k] for k in metrics] for s, _ in rows], dtype=np.float64).reshape(
        len(rows), len(metrics))
    lo, hi = bootstrap_ci(sums, np.array([n for _, n in rows]), **kw)
    return {k: [float(lo[i]), float(hi[i])] for i, k in enumerate(metrics)}


def overlaps(a: Mapping[str, Sequence[float]], b: Mapping[str, Sequence[float]],
             metric: str) -> bool:
    """Whether two ``{metric: [low, high]}`` intervals overlap on ``metric``."""
    (alo, ahi), (blo, bhi) = a[metric], b[metric]
    return bool(alo <= bhi and blo <= ahi)


def overlap_summary(named: Sequence[tuple[str, Mapping[str, Sequence[float]]]],
                    metric: str = "abs_rel") -> list[str]:
    """Markdown bullets, one per pair of rows: whether their 95 % intervals of ``metric``
    overlap (then the difference is not resolved by this many test scenes) or not."""
    lines = []
    for i, (a, ca) in enumerate(named):
        for b, cb in list(named)[i + 1:]:
            if metric not in ca or metric not in cb:
                continue
            if overlaps(ca, cb, metric):
                lines.append(f"- {a} vs {b}: intervals overlap (difference not resolved)")
            else:
                lines.append(f"- {a} vs {b}: intervals do not overlap")
    return lines
