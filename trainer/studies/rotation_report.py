"""Outputs of a rotation study (:mod:`trainer.studies.rotation`): CSV, JSON, plot, Markdown.

Rows are flat dicts, one per (checkpoint, stabilisation, level, scale), with every metric of
:data:`trainer.metrics.METRIC_NAMES`. The plot uses matplotlib's object API on an Agg canvas
(no pyplot global state, no display needed).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ..eval.bootstrap import overlap_summary
from ..eval.evaluate import write_json
from ..metrics import METRIC_LABELS, METRIC_NAMES
from .budgets import budget_line
from .common import row_value, write_csv
from .verdicts import interval_table, ordering_lines, ordering_records

CSV_COLUMNS = ("checkpoint", "method", "train_level", "stabilization", "level", "level_deg_s",
               "scale", "pairs", "pair_gap", "images", "skipped_images", *METRIC_NAMES,
               "posenet_rot_err_deg", "scenes",
               *(f"{k}_ci95_{e}" for k in METRIC_NAMES for e in ("lo", "hi")), "recipe",
               *(f"constant_{k}{e}" for k in ("abs_rel", "rmse", "a1")
                 for e in ("", "_ci95_lo", "_ci95_hi")))
PLOT_FILE = "rotation_study.png"
SCALE_TITLES = {"pose_scale": "pose scale (real displacement)",
                "gt_scale": "GT scale (per-image median)"}
_STYLES = {"unstabilized": "-", "gt_stabilized": "--", "posenet_stabilized": ":",
           "single_frame": "-."}


def write_outputs(out: Path, results: dict[str, Any], rows: list[dict[str, Any]]) -> None:
    results["orderings"] = ordering_records(orderings(rows))
    write_json(out / "results.json", results)
    write_csv(out / "results.csv", rows, CSV_COLUMNS, _value)
    plot(out / PLOT_FILE, rows)
    (out / "report.md").write_text(report_markdown(results, rows))


def _value(r: dict[str, Any], column: str) -> Any:
    """A CSV cell: ``constant_<metric>[_ci95_lo|hi]`` from the row's constant, else as every
    study."""
    if column.startswith("constant_"):
        return row_value(r.get("constant") or {}, column[len("constant_"):])
    return row_value(r, column)


#: the scale the orderings are judged under: the paper's protocol ("P", real displacement)
ORDER_SCALE = "pose_scale"


def orderings(rows) -> list[tuple[str, dict | None, dict | None]]:
    """The claims the study tests, per checkpoint, under pose scale: stabilising the
    reference by the GT rotation (and by PoseNet's) improves on the raw pair at every level
    > 0 (the paper's argument for stabilisation), and the raw pair is worse at the fastest
    level than at the slowest (rotation hurts depth from motion)."""
    pick = {(r["checkpoint"], r["stabilization"], r["level"]): r for r in rows
            if r["scale"] == ORDER_SCALE}
    levels = sorted({r["level"] for r in rows})
    out = []
    for ck in dict.fromkeys(r["checkpoint"] for r in rows):
        if (ck, "unstabilized", levels[0]) not in pick:
            continue  # a single-frame network: no pair to stabilise
        for mode, what in (("gt_stabilized", "GT"), ("posenet_stabilized", "PoseNet's")):
            for lv in levels:
                if lv > 0 and (ck, mode, lv) in pick:
                    out.append((f"{ck}: stabilising by {what} rotation beats the raw pair at "
                                f"{lv:g} rad/s", pick[ck, mode, lv],
                                pick.get((ck, "unstabilized", lv))))
        if len(levels) > 1:
            out.append((f"{ck}: the raw pair is better at {levels[0]:g} than at "
                        f"{levels[-1]:g} rad/s", pick.get((ck, "unstabilized", levels[0])),
                        pick.get((ck, "unstabilized", levels[-1]))))
    return out


def _intervals(rows) -> list[str]:
    out = []
    for lv in sorted({r["level"] for r in rows}):
        named = [(f"{r['checkpoint']} ({r['stabilization'].replace('_', ' ')})", r)
                 for r in rows if r["scale"] == ORDER_SCALE and r["level"] == lv]
        out += [f"At {lv:g} rad/s ({math.degrees(lv):.1f}°/s):", "", *interval_table(named), ""]
    return out


def _series(rows, scale: str):
    """``{(checkpoint, stabilization): ([levels], row list)}`` of one scale, level order."""
    out: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        if r["scale"] == scale:
            out.setdefault((r["checkpoint"], r["stabilization"]), []).append(r)
    return {k: sorted(v, key=lambda r: r["level"]) for k, v in out.items()}


def plot(path: Path, rows: list[dict[str, Any]]) -> None:
    """2 x 2 figure: Abs Rel and δ<1.25 (rows) under pose and GT scale (columns) against the
    rotation speed in rad/s (bottom axis) and deg/s (top axis); colour = checkpoint, line
    style = stabilisation; error bars = 95 % bootstrap intervals over test scenes."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 8.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2, sharex=True)
    ckpts = list(dict.fromkeys(r["checkpoint"] for r in rows))
    colors = {c: f"C{i % 10}" for i, c in enumerate(ckpts)}
    for col, scale in enumerate(SCALE_TITLES):
        for row, metric in enumerate(("abs_rel", "a1")):
            ax = axes[row, col]
            for (ck, mode), pts in _series(rows, scale).items():
                y = np.array([p[metric] for p in pts], dtype=float)
                ci = np.array([(p.get("ci95") or {}).get(metric, [v, v])
                               for p, v in zip(pts, y, strict=True)], dtype=float)
                ax.errorbar([p["level"] for p in pts], y,
                            yerr=np.abs(np.stack([y - ci[:, 0], ci[:, 1] - y])), marker="o",
                            capsize=3, color=colors[ck], linestyle=_STYLES.get(mode, "-"),
                            label=f"{ck}, {mode.replace('_', ' ')}")
            ax.set_ylabel("Abs Rel (mean |d - d*| / d*)" if metric == "abs_rel"
                          else "δ < 1.25 (fraction of pixels)")
            ax.set_xlabel("rotation speed |ω| (rad/s)")
            ax.set_title(f"{METRIC_LABELS[metric].replace('d<', 'δ<')}, {SCALE_TITLES[scale]}")
            ax.grid(alpha=0.3)
            top = ax.secondary_xaxis("top", functions=(np.degrees, np.radians))
            top.set_xlabel("rotation speed (deg/s)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(3, max(1, len(labels))),
               fontsize="small")
    fig.savefig(path, dpi=110)


def _cell(r: dict[str, Any]) -> str:
    ci = (r.get("ci95") or {}).get("abs_rel")
    band = f" [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else ""
    return f"{r['abs_rel']:.3f}{band} / {r['a1']:.3f}"


def _overlaps(rows, scale: str) -> list[str]:
    out = []
    for lv in sorted({r["level"] for r in rows}):
        named = [(f"{r['checkpoint']} ({r['stabilization'].replace('_', ' ')})", r["ci95"])
                 for r in rows if r["scale"] == scale and r["level"] == lv and r.get("ci95")]
        lines = overlap_summary(named, "abs_rel")
        if lines:
            out += [f"At {lv:g} rad/s (Abs Rel):", *lines, ""]
    return out


def _table(rows, scale: str) -> list[str]:
    series = _series(rows, scale)
    levels = sorted({r["level"] for r in rows})
    head = "| checkpoint | stabilisation | " + " | ".join(
        f"{lv:g} rad/s ({math.degrees(lv):.1f}°/s)" for lv in levels) + " |"
    lines = [head, "|" + "---|" * (2 + len(levels))]
    for (ck, mode), pts in series.items():
        by = {p["level"]: p for p in pts}
        cells = [_cell(by[lv]) if lv in by else "" for lv in levels]
        lines.append(f"| {ck} | {mode.replace('_', ' ')} | " + " | ".join(cells) + " |")
    return lines


def report_markdown(results: dict[str, Any], rows: list[dict[str, Any]]) -> str:
    s = results["setup"]
    lv = ", ".join(f"{x:g}" for x in s["levels_rad_s"])
    deg = ", ".join(f"{math.degrees(x):.1f}" for x in s["levels_rad_s"])
    out = ["# Rotation-speed study", "",
           "How depth from motion degrades as the camera turns faster, and how much "
           "stabilising the reference frame (warping it by K R K⁻¹) recovers.", "",
           "## Set-up", "",
           f"- Test sets: preset `{s['preset']}`, seed {s['seed']}, {s['scenes']} scenes per "
           f"level, {s['frames']} frames per scene ({s['time_step_s']:g} s apart), "
           f"{s['resolution']} x {s['resolution']} px, horizontal FOV {s['hfov_deg']:g}°, "
           f"displacement {s['displacement_range_m']} m per frame.",
           f"- Rotation speed levels: {lv} rad/s ({deg} °/s); fixed magnitude, random axis. "
           "The same seed at every level gives the same scenes, textures and translations: "
           "only the angular speed differs.",
           "- Stabilisation: *unstabilized* = raw pair; *gt stabilized* = reference warped by "
           "the ground-truth rotation; *posenet stabilized* = warped by PoseNet's rotation.",
           "- Scales: *pose scale* = DepthNet output × real displacement / 0.3 m (what a "
           "speedometer gives); *GT scale* = per-image median ratio (unrealistic, for "
           "comparison). Metrics from `trainer.metrics`, no crop, no cap.",
           *([budget_line(s["budget"])] if s.get("budget") else []), ""]
    out += ["| checkpoint | method | pair gap (frames) | sha256 (first 12) | trained at |",
            "|---|---|---|---|---|"]
    for c in s["checkpoints"]:
        tl = "" if c["train_level"] is None else f"{c['train_level']:g} rad/s"
        recipe = f" (recipe {c['recipe']})" if c.get("recipe") else ""
        out.append(f"| {c['label']} | {c['method']}{recipe} | {c['pair_gap']} | "
                   f"{c['sha256'][:12]} | {tl} |")
    if s.get("train"):
        t = s["train"]
        steps = "no step cap" if t["max_steps"] is None else f"at most {t['max_steps']} steps"
        minutes = (f", {t['time_budget_min']:g} min of training each"
                   if t.get("time_budget_min") else "")
        out += ["", f"Trained models (`--train`): method {t['method']}, {t['scenes']} training "
                f"scenes per level (seed {t['seed']}), {steps}{minutes}, fit args "
                f"`{t['fit_args'] or '(none)'}`."]
    out += ["", "## Results", "", f"![Abs Rel and δ<1.25 against rotation speed]({PLOT_FILE})", ""]
    for scale in ("pose_scale", "gt_scale"):
        out += [f"### {SCALE_TITLES[scale]}: Abs Rel [95 % interval] / δ<1.25", "",
                *_table(rows, scale), "",
                "Intervals: percentile bootstrap over the test scenes (1000 resamples, "
                "`trainer.eval.bootstrap`).", "", *_overlaps(rows, scale)]
    out += ["## Abs Rel, RMSE and δ<1.25 with 95 % intervals, against the constant "
            "(pose scale)", "",
            "Each row beside the per-image-median constant scored on the same pairs and "
            "pixels; *beats the constant?* and the orderings below compare 95 % intervals "
            "(bootstrap over test scenes): *holds* = disjoint and on the claimed side, *does "
            "not hold* = disjoint the other way, *not separated* = they overlap.", "",
            *_intervals(rows),
            "## The orderings this study tests (pose scale)", "",
            *ordering_lines(orderings(rows)), ""]
    rot = {(r["checkpoint"], r["level"]): r["posenet_rot_err_deg"] for r in rows
           if r.get("posenet_rot_err_deg") is not None}
    if rot:
        out += ["### PoseNet rotation error (deg, mean over frames)", "",
                "| checkpoint | level (rad/s) | error (deg) |", "|---|---|---|"]
        out += [f"| {c} | {lv:g} | {e:.3f} |" for (c, lv), e in sorted(rot.items())]
        out.append("")
    out += ["Full tables: `results.csv`, `results.json`. Reproduce: "
            "`stillbox-train study rotation --config study_config.json --out DIR`.", ""]
    return "\n".join(out)
