"""Outputs of ``study compare`` (:mod:`trainer.studies.compare`): CSV, JSON, PNG and the Markdown
table in the paper's layout with the paper's numbers beside ours.

Rows are flat dicts, one per (row, scale): every metric of :data:`trainer.metrics.METRIC_NAMES`,
``ci95 {metric: [low, high]}`` (bootstrap over test scenes), ``paper`` (the paper's numbers, or
None where the paper has no such row) and ``in_paper_table``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..eval.bootstrap import overlap_summary
from ..eval.evaluate import write_json
from ..metrics import METRIC_NAMES
from .budgets import budget_line
from .common import row_value, write_csv
from .verdicts import interval_table, ordering_lines, ordering_records

PAPER_METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
HEADS = ("Abs Rel", "Sq Rel", "RMSE", "RMSE log", "δ<1.25", "δ<1.25²", "δ<1.25³")
CSV_COLUMNS = ("row", "method", "scale", "supervision", "in_paper_table", "trained", "mode",
               "pairs", "images", "skipped_images", "scenes", *METRIC_NAMES,
               *(f"{k}_ci95_{e}" for k in METRIC_NAMES for e in ("lo", "hi")),
               *(f"paper_{k}" for k in PAPER_METRICS), "posenet_rot_err_deg", "checkpoint",
               "recipe", *(f"constant_{k}{e}" for k in ("abs_rel", "rmse", "a1")
                           for e in ("", "_ci95_lo", "_ci95_hi")))
#: the paper's orderings (its Still Box table, Abs Rel under P scale; GT vs P for Zhou et al.):
#: (claim, (better row, scale), (worse row, scale))
ORDERINGS = (
    ("supervised DepthNet (D + O) beats the unsupervised method with orientation (O)",
     ("depthnet", "P"), ("unsupervised_o", "P")),
    ("orientation supervision (O) improves the unsupervised method",
     ("unsupervised_o", "P"), ("unsupervised", "P")),
    ("the unsupervised method beats Zhou et al. (P scale)", ("unsupervised", "P"),
     ("sfmlearner", "P")),
    ("Zhou et al. do better with GT scale than with P scale", ("sfmlearner", "GT"),
     ("sfmlearner", "P")),
)
PLOT_FILE = "compare.png"


def write_outputs(out: Path, results: dict[str, Any], rows: list[dict[str, Any]]) -> None:
    results["orderings"] = ordering_records(orderings(rows))
    write_json(out / "results.json", results)
    write_csv(out / "results.csv", rows, CSV_COLUMNS, _value)
    plot(out / PLOT_FILE, rows)
    (out / "compare.md").write_text(report_markdown(results, rows))


def _value(r: dict[str, Any], column: str) -> Any:
    """A CSV cell: ``paper_<metric>`` from the row's ``paper`` numbers, ``constant_<metric>``
    from its constant, else as every study."""
    if column.startswith("paper_"):
        return (r.get("paper") or {}).get(column[len("paper_"):])
    if column.startswith("constant_"):
        return row_value(r.get("constant") or {}, column[len("constant_"):])
    return row_value(r, column)


def orderings(rows: list[dict[str, Any]]) -> list[tuple[str, dict | None, dict | None]]:
    """:data:`ORDERINGS` with the study's rows (None where the study lacks one)."""
    pick = {(r["row"], r["scale"]): r for r in rows}
    return [(claim, pick.get(b), pick.get(w)) for claim, b, w in ORDERINGS]


def _name(r: dict[str, Any]) -> str:
    sup = "" if r["supervision"] == "–" else f", {r['supervision']}"
    return f"{r['method']} ({r['scale']}{sup})"


def plot(path: Path, rows: list[dict[str, Any]]) -> None:
    """Abs Rel and δ<1.25 of the paper-table rows: ours as bars with 95 % intervals, the
    paper's as black diamonds."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    shown = [r for r in rows if r["in_paper_table"]]
    fig = Figure(figsize=(11, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    x = np.arange(len(shown))
    for ax, metric, title in ((axes[0], "abs_rel", "Abs Rel (lower is better)"),
                              (axes[1], "a1", "δ < 1.25 (higher is better)")):
        y = np.array([r[metric] for r in shown], dtype=float)
        ci = np.array([(r.get("ci95") or {}).get(metric, [v, v]) for r, v in zip(shown, y,
                                                                                  strict=True)],
                      dtype=float).reshape(len(shown), 2)
        ax.bar(x, y, color=[f"C{i % 10}" for i in range(len(shown))], alpha=0.8, label="ours")
        ax.errorbar(x, y, yerr=np.abs(np.stack([y - ci[:, 0], ci[:, 1] - y])), fmt="none",
                    ecolor="k", capsize=4, label="ours, 95 % interval (scenes)")
        py = [((r.get("paper") or {}).get(metric, np.nan)) for r in shown]
        ax.plot(x, py, "kD", label="paper")
        ax.set_xticks(x, [_name(r) for r in shown], rotation=25, ha="right", fontsize="small")
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize="small")
    fig.savefig(path, dpi=110)


def _cells(values: dict[str, float] | None) -> str:
    if not values:
        return " | ".join("" for _ in PAPER_METRICS)
    return " | ".join(f"{values[k]:.4f}" for k in PAPER_METRICS)


def report_markdown(results: dict[str, Any], rows: list[dict[str, Any]]) -> str:
    s = results["setup"]
    b = s["budget"]
    data = s["data"]
    shown = [r for r in rows if r["in_paper_table"]]
    head = "| method | scale | supervision | source | " + " | ".join(HEADS) + " |"
    out = ["# Still Box comparison (the seed paper's table)", "",
           "Every model trained with the same budget on the same training scenes and tested "
           "on the same held-out scenes, windows and pixels (`stillbox-train study compare`).",
           "", "## Budget and data", "",
           f"- Budget per row: {_steps(b)}, batch {b['batch_size']}, "
           f"{b['resolution']} x {b['resolution']} px, frame gap {b['frame_gap']}, "
           f"{b['seq_length']}-frame windows; extra fit flags `{b['fit_args'] or '(none)'}`. "
           "The paper: full training on 1500 scenes (20 frames), 100 test scenes, no "
           "pretraining.",
           f"- Training data: {_data_line(data.get('train'))}",
           f"- Test data: {_data_line(data.get('test'))}",
           *([budget_line(b["record"])] if b.get("record") else []),
           f"- Given checkpoints: {s['given'] or 'none'}; device {s['device']}.",
           "- Training recipes (trainer.recipes; '' = none named): " + (", ".join(
               sorted({f"{r['row']}: {r.get('recipe') or '(none)'}" for r in rows})) or "none")
           + ".",
           "- Scales: P = DepthNet output × true displacement / 0.3 m; for Zhou et al., "
           "output × true displacement / PoseNet's displacement. GT = per-image median ratio.",
           "", "## Table (paper's layout: ours, then the paper's numbers)", "", head,
           "|---|---|---|---|" + "---:|" * len(HEADS)]
    for r in shown:
        out.append(f"| {r['method']} | {r['scale']} | {r['supervision']} | ours | "
                   f"{_cells(r)} |")
        out.append(f"| {r['method']} | {r['scale']} | {r['supervision']} | paper | "
                   f"{_cells(r.get('paper'))} |")
    out += ["", f"![Abs Rel and δ<1.25, ours with 95 % intervals, paper as diamonds]"
                f"({PLOT_FILE})", "", "## Ours with 95 % intervals (bootstrap over test scenes)",
            "", "| method | scale | supervision | test pairs | scenes | Abs Rel [95 %] | "
                "δ<1.25 [95 %] | PoseNet rot. err (deg) |", "|---|---|---|---:|---:|---|---|---:|"]
    for r in rows:
        ci = r.get("ci95") or {}
        rot = r.get("posenet_rot_err_deg")
        out.append(f"| {r['method']} | {r['scale']} | {r['supervision']} | {r['pairs']} | "
                   f"{r.get('scenes', '')} | {_band(r, ci, 'abs_rel')} | {_band(r, ci, 'a1')} "
                   f"| {'' if rot is None else f'{rot:.3f}'} |")
    out += ["", "## Abs Rel, RMSE and δ<1.25 with 95 % intervals, against the constant", "",
            "Each row beside the per-image-median constant scored on the same pairs and "
            "pixels (rows on the same test windows share it). *Beats the constant?* and the "
            "orderings compare 95 % intervals (bootstrap over test scenes): *holds* = "
            "disjoint and on the claimed side, *does not hold* = disjoint the other way, "
            "*not separated* = they overlap.", "",
            *interval_table([(_name(r), r) for r in rows]), "",
            "## The paper's orderings at this budget", "",
            *ordering_lines(orderings(rows)), "",
            "Overlap of the Abs Rel intervals (rows of the paper's table):", "",
            *overlap_summary([(_name(r), r["ci95"]) for r in shown if r.get("ci95")]),
            "", "Full numbers: `results.csv`, `results.json`. Reproduce: "
            "`stillbox-train study compare` with `study_config.json`'s arguments.", ""]
    return "\n".join(out)


def _steps(b: dict[str, Any]) -> str:
    steps = "no step cap" if b["steps"] is None else f"{b['steps']} optimiser steps"
    minutes = b.get("time_budget_min") or 0
    return steps + (f" or {minutes:g} min of training (fit --time-budget), whichever comes "
                    "first" if minutes else "")


def _band(r: dict[str, Any], ci: dict[str, list[float]], k: str) -> str:
    lo, hi = ci.get(k, [float("nan")] * 2)
    return f"{r[k]:.3f} [{lo:.3f}, {hi:.3f}]"


def _data_line(info: dict[str, Any] | None) -> str:
    if not info:
        return "none (every row given)"
    if "generated" in info:
        g = info["generated"]
        t = g["trajectory"]
        return (f"generated, preset config with seed {g['seed']}, {g['num_scenes']} scenes of "
                f"{t['num_frames']} frames, rotation {t['rotation']}")
    return f"`{info['root']}`" + (f" split {info['split']}" if info.get("split") else "")
