"""What a study's intervals say: each row's Abs Rel, RMSE and δ<1.25 with its 95 % interval,
against the per-image-median constant and in the orderings the paper reports.

A row is a dict of metrics (:data:`trainer.metrics.METRIC_NAMES`) with ``ci95 {metric: [low,
high]}`` (the bootstrap over test scenes, :mod:`trainer.eval.bootstrap`). "A better than B" on
one metric:

- ``holds``: the two 95 % intervals do not overlap and A is on the better side (lower Abs Rel
  or RMSE, higher δ<1.25);
- ``does not hold``: they do not overlap and A is on the worse side;
- ``not separated``: they overlap (this many test scenes cannot tell the two apart), or an
  interval is missing.

Disjoint 95 % intervals are a conservative test of a difference (stricter than a test on the
paired difference); "not separated" is not "equal".

The constant (:func:`trainer.eval.windows.evaluate_windows` with ``constant=True``): every
pixel of a target predicted at that image's own median ground-truth depth, on the same
windows and pixels as the row; it even knows the scale, so beating it means the network reads
depth from the images.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

#: the three metrics every study report shows (Abs Rel alone rewards shrinking far depths)
REPORT_METRICS = ("abs_rel", "rmse", "a1")
HEADS = {"abs_rel": "Abs Rel", "rmse": "RMSE (m)", "a1": "δ<1.25"}
LOWER_IS_BETTER = {"abs_rel": True, "sq_rel": True, "rmse": True, "rmse_log": True,
                   "mae": True, "a1": False, "a2": False, "a3": False}
HOLDS, FAILS, OVERLAP = "holds", "does not hold", "not separated"


def interval(row: Mapping[str, Any] | None, metric: str) -> tuple[float, float] | None:
    """``row``'s 95 % interval of ``metric`` (None when absent or not finite)."""
    ci = ((row or {}).get("ci95") or {}).get(metric)
    if not ci or not all(math.isfinite(float(x)) for x in ci):
        return None
    return float(ci[0]), float(ci[1])


def verdict(better: Mapping[str, Any] | None, worse: Mapping[str, Any] | None,
            metric: str) -> str:
    """Whether "``better`` beats ``worse`` on ``metric``" holds by their 95 % intervals:
    :data:`HOLDS`, :data:`FAILS` or :data:`OVERLAP` (see the module docstring)."""
    a, b = interval(better, metric), interval(worse, metric)
    if a is None or b is None or (a[0] <= b[1] and b[0] <= a[1]):
        return OVERLAP
    a_below = a[1] < b[0]
    return HOLDS if a_below == LOWER_IS_BETTER[metric] else FAILS


def verdicts(better, worse, metrics: Sequence[str] = REPORT_METRICS) -> dict[str, str]:
    """``{metric: verdict}`` for each of ``metrics``."""
    return {m: verdict(better, worse, m) for m in metrics}


def band(row: Mapping[str, Any] | None, metric: str, digits: int = 3) -> str:
    """``"0.212 [0.190, 0.236]"`` (value and 95 % interval), ``"–"`` without a row."""
    if not row or metric not in row:
        return "–"
    v = float(row[metric])
    ci = interval(row, metric)
    text = f"{v:.{digits}f}" if math.isfinite(v) else "nan"
    return text + (f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else "")


def vs_constant(row: Mapping[str, Any]) -> str:
    """``"Abs Rel holds, RMSE not separated, δ<1.25 does not hold"``: the row against its
    constant (``row["constant"]``), "–" without one."""
    const = row.get("constant")
    if not const:
        return "–"
    return ", ".join(f"{HEADS[m].split(' (')[0]} {v}" for m, v in verdicts(row, const).items())


def interval_table(named: Sequence[tuple[str, Mapping[str, Any]]]) -> list[str]:
    """Markdown table: one line per ``(name, row)`` with Abs Rel, RMSE and δ<1.25 [95 %],
    test scenes and whether it beats its constant; then one line per distinct constant (rows
    scored on the same pixels share it) with its own intervals."""
    out = ["| row | " + " | ".join(f"{HEADS[m]} [95 %]" for m in REPORT_METRICS)
           + " | scenes | beats the constant? |",
           "|---|" + "---|" * (len(REPORT_METRICS) + 2)]
    constants: list[Mapping[str, Any]] = []
    for _, r in named:
        c = r.get("constant")
        if c and all(c != d for d in constants):
            constants.append(c)
    for name, r in named:
        c = r.get("constant")
        which = (f" (vs pair set {constants.index(c) + 1})"
                 if c and len(constants) > 1 else "")
        out.append(f"| {name} | " + " | ".join(band(r, m) for m in REPORT_METRICS)
                   + f" | {r.get('scenes', '')} | {vs_constant(r)}{which} |")
    for i, c in enumerate(constants):
        tag = "" if len(constants) == 1 else f", pair set {i + 1}"
        out.append(f"| *constant (each image's median GT depth){tag}* | "
                   + " | ".join(band(c, m) for m in REPORT_METRICS)
                   + f" | {c.get('scenes', '')} | – |")
    return out


def ordering_lines(orderings: Sequence[tuple[str, Mapping[str, Any] | None,
                                             Mapping[str, Any] | None]]) -> list[str]:
    """Markdown bullets, one per ``(claim, better row, worse row)``: the claim's verdict on
    Abs Rel, RMSE and δ<1.25 with both values and intervals. A claim whose rows are not in
    the study is said to be untested."""
    out = []
    for claim, better, worse in orderings:
        if not better or not worse:
            out.append(f"- {claim}: not tested (a row is missing)")
            continue
        parts = [f"{HEADS[m].split(' (')[0]} **{v}** ({band(better, m)} vs {band(worse, m)})"
                 for m, v in verdicts(better, worse).items()]
        out.append(f"- {claim}: " + "; ".join(parts))
    return out


def ordering_records(orderings) -> list[dict[str, Any]]:
    """The same as :func:`ordering_lines`, as JSON-ready records (results.json)."""
    return [{"claim": claim, "tested": bool(better and worse),
             **({"verdicts": verdicts(better, worse)} if better and worse else {})}
            for claim, better, worse in orderings]
