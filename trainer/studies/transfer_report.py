"""Outputs of the transfer study (:mod:`trainer.studies.transfer`): ``results.json``,
``results.csv``, ``report.md`` (a table laid out like the KITTI table of Pinard et al. 2018:
one line per training, pretraining -> fine-tuning, Abs Rel .. δ < 1.25³, GT-median scale and
then pose scale) and ``transfer_curves.png`` (target validation Abs Rel vs fine-tune step of the
fine-tune and scratch rows). Every row names its checkpoint's training recipe, sits beside
the per-image-median constant with Abs Rel, RMSE and δ<1.25 intervals, and the orderings the
paper reports are judged by those intervals (:mod:`trainer.studies.verdicts`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..eval.evaluate import write_json
from .budgets import budget_line
from .common import row_value, write_csv
from .verdicts import interval_table, ordering_lines, ordering_records

PLOT_FILE = "transfer_curves.png"
COLUMNS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
HEADERS = ("Abs Rel", "Sq Rel", "RMSE", "RMSE log", "δ<1.25", "δ<1.25²", "δ<1.25³")
CSV_COLUMNS = ("row", "pretrain", "finetune", "recipe", "stabilization", "scale", "steps",
               "images", "scenes", *COLUMNS, "mae",
               *(f"{k}_ci95_{e}" for k in ("abs_rel", "rmse", "a1") for e in ("lo", "hi")),
               *(f"constant_{k}{e}" for k in ("abs_rel", "rmse", "a1")
                 for e in ("", "_ci95_lo", "_ci95_hi")))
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
    results["orderings"] = [{**rec, "scale": scale} for scale in SCALE_TITLES
                            for rec in ordering_records(orderings(rows, scale))]
    write_json(out / "results.json", results)
    write_csv(out / "results.csv", rows, CSV_COLUMNS, _value)
    plot(out / PLOT_FILE, results)
    (out / "report.md").write_text(report_markdown(results, rows))


def _value(r: dict[str, Any], column: str) -> Any:
    """A CSV cell: ``constant_<metric>[_ci95_lo|hi]`` from the row's constant, else as every
    study."""
    if column.startswith("constant_"):
        return row_value(r.get("constant") or {}, column[len("constant_"):])
    return row_value(r, column)


def main_row(rows, name: str, scale: str) -> dict[str, Any] | None:
    """Row ``name`` under ``scale`` in its deployed mode (source-only: PoseNet, as s_t)."""
    for r in rows:
        if r["row"] == name and r["scale"] == scale and (
                name != "source_only" or r["stabilization"] == "posenet_stabilized"):
            return r
    return None


def orderings(rows, scale: str) -> list[tuple[str, dict | None, dict | None]]:
    """:data:`ORDERINGS` under ``scale`` with the study's rows (deployed modes)."""
    return [(claim, main_row(rows, better, scale), main_row(rows, worse, scale))
            for claim, better, worse in ORDERINGS]


def _cell(r: dict[str, Any], c: str) -> str:
    ci = (r.get("ci95") or {}).get(c)
    return f"{r[c]:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else f"{r[c]:.3f}"


def _name(r: dict[str, Any]) -> str:
    return (f"{r['pretrain']} → {r['finetune']}, "
            f"{MODE_NAMES.get(r['stabilization'], r['stabilization'])}")


def table_markdown(rows, scale: str) -> str:
    lines = ["| Pretraining → fine-tuning | Recipe | Rotation at test | " + " | ".join(HEADERS)
             + " |", "|---|---|---|" + "---|" * len(HEADERS)]
    for r in rows:
        if r["scale"] != scale:
            continue
        vals = " | ".join(_cell(r, c) for c in COLUMNS)
        lines.append(f"| {r['pretrain']} → {r['finetune']} | {r.get('recipe') or '(none)'} | "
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
        "input — PoseNet's rotation (no orientation) or the IMU's (O rows).",
        "- Recipe: each row's training recipe (trainer.recipes, from its checkpoint's config; "
        "a fine-tune row also carries the fine-tune flags above).",
        *([budget_line(s["budget"])] if s.get("budget") else []), ""]
    for scale, title in SCALE_TITLES.items():
        parts += [f"## {title}", "", table_markdown(rows, scale), ""]
    parts += ["## Against the constant, with 95 % intervals", "",
              "Each row beside the per-image-median constant scored on the same pairs and "
              "pixels. *Beats the constant?* and the orderings compare 95 % intervals "
              "(bootstrap over the target test scenes): *holds* = disjoint and on the claimed "
              "side, *does not hold* = disjoint the other way, *not separated* = they "
              "overlap.", ""]
    for scale, title in SCALE_TITLES.items():
        parts += [f"### {title}", "",
                  *interval_table([(_name(r), r) for r in rows if r["scale"] == scale]), ""]
    parts += ["## The paper's orderings at this budget (95 % intervals)", ""]
    for scale, title in SCALE_TITLES.items():
        parts += [f"{title}:", "", *ordering_lines(orderings(rows, scale)), ""]
    parts += [f"![validation curves]({PLOT_FILE})", ""]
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
