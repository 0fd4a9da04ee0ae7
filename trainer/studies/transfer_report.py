"""Outputs of the transfer study (:mod:`trainer.studies.transfer`): ``results.json``,
``results.csv``, ``report.md`` (a table laid out like the KITTI table of Pinard et al. 2018:
one line per training, pretraining -> fine-tuning, Abs Rel .. δ < 1.25³, GT-median scale and
then pose scale) and ``transfer_curves.png`` (target validation Abs Rel vs fine-tune step of the
fine-tune and scratch rows). The orderings the paper reports are checked on the numbers and
stated as they come out."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ..eval.evaluate import write_json
from .common import write_csv

PLOT_FILE = "transfer_curves.png"
COLUMNS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
HEADERS = ("Abs Rel", "Sq Rel", "RMSE", "RMSE log", "δ<1.25", "δ<1.25²", "δ<1.25³")
CSV_COLUMNS = ("row", "pretrain", "finetune", "stabilization", "scale", "steps", "images",
               *COLUMNS, "mae", "abs_rel_ci95_lo", "abs_rel_ci95_hi")
SCALE_TITLES = {"gt_scale": "GT median scale (the paper's protocol)",
                "pose_scale": "pose scale (d / D0 from the real displacement)"}
MODE_NAMES = {"posenet_stabilized": "PoseNet", "gt_stabilized": "IMU (GT)"}
# (claim, better row, worse row) as in the paper: S -> T beats T alone; O beats none
ORDERINGS = (("S → T (–) better than T from scratch (–)", "s_t", "t"),
             ("S → T (O) better than T from scratch (O)", "s_t_o", "t_o"),
             ("O better than none after pretraining (S → T)", "s_t_o", "s_t"),
             ("O better than none from scratch (T)", "t_o", "t"),
             ("fine-tuning on T improves on source-only (–)", "s_t", "source_only"))


def write_outputs(out: Path, results: dict[str, Any], rows: list[dict[str, Any]]) -> None:
    write_json(out / "results.json", results)
    write_csv(out / "results.csv", rows, CSV_COLUMNS)
    plot(out / PLOT_FILE, results)
    (out / "report.md").write_text(report_markdown(results, rows))


def _main_value(rows, name: str, scale: str) -> float:
    """Abs Rel of row ``name`` in its deployed mode (source-only: PoseNet, as s_t)."""
    for r in rows:
        if r["row"] == name and r["scale"] == scale and (
                name != "source_only" or r["stabilization"] == "posenet_stabilized"):
            return r["abs_rel"]
    return float("nan")


def orderings(rows) -> list[dict[str, Any]]:
    """Each paper ordering with both Abs Rel values per scale and whether it holds."""
    out = []
    for claim, better, worse in ORDERINGS:
        for scale in SCALE_TITLES:
            b, w = _main_value(rows, better, scale), _main_value(rows, worse, scale)
            cb, cw = _main_ci(rows, better, scale), _main_ci(rows, worse, scale)
            out.append({"claim": claim, "scale": scale, "better": better, "worse": worse,
                        "abs_rel_better": b, "abs_rel_worse": w,
                        "holds": bool(math.isfinite(b) and math.isfinite(w) and b < w),
                        "intervals_overlap": (None if not (cb and cw) else
                                              bool(cb[0] <= cw[1] and cw[0] <= cb[1]))})
    return out


def _cell(r: dict[str, Any], c: str) -> str:
    ci = (r.get("ci95") or {}).get(c)
    return f"{r[c]:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else f"{r[c]:.3f}"


def _main_ci(rows, name: str, scale: str) -> list[float] | None:
    for r in rows:
        if r["row"] == name and r["scale"] == scale and (
                name != "source_only" or r["stabilization"] == "posenet_stabilized"):
            return (r.get("ci95") or {}).get("abs_rel")
    return None


def table_markdown(rows, scale: str) -> str:
    lines = ["| Pretraining → fine-tuning | Rotation at test | " + " | ".join(HEADERS) + " |",
             "|---|---|" + "---|" * len(HEADERS)]
    for r in rows:
        if r["scale"] != scale:
            continue
        vals = " | ".join(_cell(r, c) for c in COLUMNS)
        lines.append(f"| {r['pretrain']} → {r['finetune']} | "
                     f"{MODE_NAMES.get(r['stabilization'], r['stabilization'])} | {vals} |")
    return "\n".join(lines)


def report_markdown(results: dict[str, Any], rows) -> str:
    s = results["setup"]
    a = s["args"]
    parts = [
        "# Transfer study: synthetic D+O pretraining, then fine-tuning on other footage", "",
        f"- Source S: preset `{a['source_preset']}`, {a['source_scenes']} scenes at "
        f"{a['source_resolution']} px; D+O pretraining {s['pretrain_steps']} steps "
        f"(`--supervise-depth --supervise-rotation`).",
        f"- Target T: {a['target_scenes']} scenes at {a['target_resolution']} px, FOV "
        f"{a['target_fov']:g}°, heading ≤ {a['target_max_heading']:g}°, "
        f"{a['target_displacement'][0]:g}-{a['target_displacement'][1]:g} m/frame, rotation "
        f"{a['target_angular_speed'][0]:g}-{a['target_angular_speed'][1]:g} rad/s, lit "
        f"(ambient {a['target_ambient']:g}), textures "
        f"{a['target_textures'] or 'procedural, seeds the source never uses'}; trained on as "
        "footage (frames, cam.txt, orientation.txt; no depth).",
        f"- Every fine-tune / scratch row: {s['steps']} steps, batch {a['batch_size']}; "
        f"fine-tune flags `{a['finetune_args']}`; extra fit flags `{a['fit_args']}`.",
        f"- Scored on {s['test_scenes']} held-out target test scenes (3-frame windows, both "
        "non-middle frames as the reference). *Rotation at test*: what stabilises DepthNet's "
        "input — PoseNet's rotation (no orientation) or the IMU's (O rows).", ""]
    for scale, title in SCALE_TITLES.items():
        parts += [f"## {title}", "", table_markdown(rows, scale), ""]
    parts += ["## The paper's orderings at this budget (Abs Rel)", "",
              "| Ordering | Scale | Better? | Abs Rel (first) | Abs Rel (second) "
              "| 95 % intervals |",
              "|---|---|---|---|---|---|"]
    for o in orderings(rows):
        ov = {None: "–", True: "overlap (not resolved)", False: "do not overlap"}[
            o["intervals_overlap"]]
        parts.append(f"| {o['claim']} | {o['scale']} | {'holds' if o['holds'] else 'does not hold'}"
                     f" | {o['abs_rel_better']:.3f} | {o['abs_rel_worse']:.3f} | {ov} |")
    parts += ["", f"![validation curves]({PLOT_FILE})", ""]
    return "\n".join(parts)


def plot(path: Path, results: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (scale, title) in zip(axes, SCALE_TITLES.items(), strict=True):
        for name, pts in results["curves"].items():
            info = results["setup"]["rows"][name]
            style = "-" if info["pretrain"] != "—" else "--"
            ax.plot([p["step"] for p in pts], [p[scale]["abs_rel"] for p in pts], style,
                    marker="o", ms=3, label=f"{info['pretrain']} → {info['finetune']}")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("fine-tune / scratch step")
        ax.set_ylabel("target val Abs Rel")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
