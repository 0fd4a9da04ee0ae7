"""The PNG of ``stillbox-gen stats`` (matplotlib, Agg): depth histogram, per-image medians,
disparity at the nominal displacement, object apparent size against depth, and the look (RGB
figures beside the original's and the look bands).

Reference lines show the original Still Box's figures (docs/scenes.md, "Why the world
changed": the pixel medians of its two preview animations, 19 m facing walls, 94 m with
objects before a far wall).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .look import LOOK_BANDS
from .stats import CAP_M, RESOLUTIONS

ORIGINAL_PIXEL_MEDIANS_M = {"original set A (walls)": 19.0, "original set B (far wall)": 94.0}


def save_figure(stats: dict[str, Any], path: Path) -> Path:
    """Write the 2x2 figure of ``stats`` (from :func:`stats.dataset_stats`) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(2, 3, figsize=(15, 7.5))
    d = stats["depth"]
    edges = np.asarray(d["histogram"]["edges_m"])
    counts = np.asarray(d["histogram"]["counts"], dtype=float)
    ax = axes[0, 0]
    ax.stairs(counts / max(counts.sum(), 1.0), edges, fill=True, alpha=0.6)
    ax.set_xscale("log")
    ax.set_xlabel("pixel depth (m)")
    ax.set_ylabel("share of pixels")
    ax.set_title(f"depth: median {d['median']:.1f} m, <2 m {100 * d['share_below_2m']:.1f} %, "
                 f">50 m {100 * d['share_above_50m']:.0f} %", fontsize=9)
    for (label, m), style in zip(ORIGINAL_PIXEL_MEDIANS_M.items(), ("--", ":"), strict=True):
        ax.axvline(m, color="k", ls=style, lw=1, label=f"{label} median {m:g} m")
    ax.axvline(CAP_M, color="r", lw=1, label=f"trainer cap {CAP_M:g} m")
    ax.legend(fontsize=7)

    ax = axes[0, 1]
    pm = stats["per_image_median"]
    medians = np.asarray(pm["values_m"])
    ax.hist(medians, bins=np.geomspace(max(medians.min(), 0.1), medians.max() * 1.01 + 0.1, 30))
    ax.set_xscale("log")
    ax.axvspan(10, 60, color="g", alpha=0.1, label="band [10, 60] m for the median")
    ax.axvline(pm["median"], color="k", lw=1.5, label=f"median {pm['median']:.1f} m")
    ax.set_xlabel("per-image median depth (m)")
    ax.set_ylabel("frames")
    ax.set_title(f"per-image medians: {pm['min']:.1f}-{pm['max']:.1f} m", fontsize=9)
    ax.legend(fontsize=7)

    ax = axes[1, 0]
    med = [stats["disparity_px"][str(r)]["median"] for r in RESOLUTIONS]
    below = [100 * stats["disparity_px"][str(r)]["share_below_1px"] for r in RESOLUTIONS]
    x = np.arange(len(RESOLUTIONS))
    ax.bar(x - 0.2, med, 0.4, color="C0")
    ax.set_ylabel("median disparity (px)", color="C0")
    twin = ax.twinx()
    twin.bar(x + 0.2, below, 0.4, color="C1")
    twin.set_ylabel("pixels under 1 px of disparity (%)", color="C1")
    twin.set_ylim(0, 100)
    ax.set_xticks(x, [f"{r} px" for r in RESOLUTIONS])
    ax.set_title(f"disparity at the nominal {stats['disparity_px']['nominal_displacement_m']:g} m "
                 "displacement", fontsize=9)

    ax = axes[1, 1]
    o = stats["objects"]
    if o:
        pairs = np.asarray(o["pairs"])
        ax.scatter(pairs[:, 0], np.degrees(pairs[:, 1]), s=4, alpha=0.4)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_title(f"objects in view: corr(log size, log depth) = "
                     f"{o['log_size_log_depth_correlation']:+.2f}", fontsize=9)
    else:
        ax.text(0.5, 0.5, "no scene descriptions\n(not a stillbox dataset)", ha="center",
                va="center", transform=ax.transAxes)
    ax.set_xlabel("object depth at frame 0 (m)")
    ax.set_ylabel("angular diameter (deg)")
    _look_panels(axes[0, 2], axes[1, 2], stats)
    fig.suptitle(f"{stats['source']}: {stats['scenes']} scenes, {stats['frames']} frames",
                 fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _look_panels(ax_levels, ax_shares, stats: dict[str, Any]) -> None:
    """Bars of the look figures, ours beside the original's two preview animations; the look
    bands shaded (they are defined at 128 px: the title says the size measured)."""
    look = stats.get("look") or {}
    if not look.get("frames"):
        ax_levels.set_axis_off()
        ax_shares.set_axis_off()
        return
    rows = {"this dataset": look, **stats.get("look_original", {})}
    bands = {key.split(".", 1)[1]: (lo, hi) for key, lo, hi, _ in LOOK_BANDS}
    for ax, keys, scale, unit in (
            (ax_levels, ("mean_luma", "luma_std", "mean_abs_gradient"), 1.0, "luma (8-bit)"),
            (ax_shares, ("share_below_40", "share_above_215"), 100.0, "% of pixels")):
        x = np.arange(len(keys))
        width = 0.8 / len(rows)
        for j, (name, fig) in enumerate(rows.items()):
            ax.bar(x + (j - (len(rows) - 1) / 2) * width, [scale * fig[k] for k in keys], width,
                   label=name, color=f"C{j}" if j else "k")
        for i, k in enumerate(keys):
            if k in bands:
                lo, hi = bands[k]
                ax.fill_between([i - 0.45, i + 0.45], scale * (lo or 0.0),
                                scale * hi if hi is not None else ax.get_ylim()[1],
                                color="g", alpha=0.12, lw=0)
        ax.set_xticks(x, [k.replace("_", " ") for k in keys], fontsize=8)
        ax.set_ylabel(unit)
        ax.legend(fontsize=7)
    ax_levels.set_title(f"look at {look['measured_at_px']} px ({look['frames']} frames; "
                        "bands shaded, defined at 128 px)", fontsize=9)
    ax_shares.set_title("dark and highlight pixels", fontsize=9)
