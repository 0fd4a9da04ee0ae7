"""Dataset statistics (``stillbox-gen stats``): how a dataset's world measures.

Works on any resolution root the reader opens: ours, or the original Still Box (whose
``metadata.json`` has no scene description, so the object figures are then absent). Pure numpy
(stdlib + numpy + the reader); the figure is drawn by :func:`save_figure` (matplotlib).

What is measured (depth = planar z-depth in metres as stored; pixels with depth 0, "nothing hit",
are counted apart and left out of every depth figure):

- ``depth``: pixel percentiles, shares nearer than 2 / 5 m, farther than 50 m, at or beyond the
  cap (100 m: the trainer clips its targets there), a log-spaced histogram;
- ``per_image_median``: the distribution over frames of each frame's median depth;
- ``frames_beyond_cap``: the share of frames with at least 10 % of their pixels at or beyond the
  cap (a far wall or an open view);
- ``disparity_px``: the disparity ``f D0 / z`` in pixels for the nominal displacement
  ``D0 = 0.3 m`` at each square resolution (f = W / (2 tan(hfov / 2)));
- ``constant``: the errors of the best constant answer, each frame's own median depth, on the
  pixels the trainer's metrics score (``0 < depth <= cap``): the floor a learned depth must
  beat;
- ``objects`` (ours only): per primitive in view at frame 0, its angular diameter (from the
  bounding sphere) against its depth; the correlation of their logarithms says whether apparent
  size gives depth away (the original's authors: "shapes have random sizes and positions");
- ``motion``: displacement per frame, angular speed, heading (angle of the motion to +z);
- ``look``: the RGB frames' brightness, contrast, highlights and detail at 128 px
  (:mod:`stillbox_gen.tools.look`), with the original's figures beside them
  (``look_original``);
- ``materials`` (ours only, format 4 on): how many primitives have each material kind.

:data:`STILLBOX_BANDS` are the original Still Box's depth figures as bands and
:data:`LOOK_STILLBOX_BANDS` its look (docs/scenes.md, "How it measures" and "Materials and the
look"); ``bands`` and ``look_bands`` in the result say for each whether this dataset lands
inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..dataset.index import ResolutionRoot, Sequence
from .look import LOOK_BANDS, LOOK_PX, ORIGINAL_LOOK, frame_look, measured_px, summarise

CAP_M = 100.0  # the trainer's target cap (metres)
NOMINAL_DISPLACEMENT_M = 0.3  # DepthNet's D0
RESOLUTIONS = (64, 128, 256, 512)  # the original release's image sizes
HIST_EDGES = np.geomspace(0.1, 1000.0, 41)  # metres, log-spaced
FAR_FRAME_SHARE = 0.10  # a frame "sees beyond the cap" when this share of pixels does


@dataclass(frozen=True)
class Band:
    """``lo <= value <= hi`` (either end may be None = open)."""

    key: str
    lo: float | None
    hi: float | None
    text: str

    def holds(self, value: float) -> bool:
        return (self.lo is None or value >= self.lo) and (self.hi is None or value <= self.hi)


#: The original Still Box as bands on our statistics (measured on its preview animations).
STILLBOX_BANDS = (
    Band("per_image_median.median", 10.0, 60.0, "median of per-image median depths in [10, 60] m"),
    Band("depth.share_below_2m", None, 0.03, "pixels nearer than 2 m <= 3 %"),
    Band("depth.share_above_50m", 0.15, 0.75, "pixels farther than 50 m in [15 %, 75 %]"),
    Band("frames_beyond_cap", 0.05, None,
         ">= 5 % of frames with >= 10 % of their pixels at or beyond 100 m"),
)
#: The original's look as bands (:mod:`look`); defined at 128 px, so checked only there.
LOOK_STILLBOX_BANDS = tuple(Band(*b) for b in LOOK_BANDS)


def _summary(x: np.ndarray) -> dict[str, float]:
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return {"count": 0}
    p = np.percentile(x, [5, 25, 50, 75, 95])
    return {"count": int(x.size), "min": float(x.min()), "p5": float(p[0]), "p25": float(p[1]),
            "median": float(p[2]), "p75": float(p[3]), "p95": float(p[4]),
            "max": float(x.max()), "mean": float(x.mean())}


def pick_sequences(root: ResolutionRoot, split: str | None, max_scenes: int) -> list[Sequence]:
    """The scenes of ``split`` (None = all), at most ``max_scenes`` (0 = all) spread evenly
    over the list so that a sample is not one shard's worth."""
    seqs = root.sequences(split)
    if 0 < max_scenes < len(seqs):
        idx = np.unique(np.linspace(0, len(seqs) - 1, max_scenes).round().astype(int))
        seqs = [seqs[i] for i in idx]
    return seqs


def _frame_figures(depth: np.ndarray) -> tuple[np.ndarray, int, float, float, float, float]:
    """Valid depths (1-D), empty pixel count, median, constant MAE / Abs Rel, far share."""
    d = depth[depth > 0].astype(np.float64)
    empty = int(depth.size - d.size)
    if d.size == 0:
        return d, empty, math.nan, math.nan, math.nan, math.nan
    med = float(np.median(d))
    far = float((d >= CAP_M).mean())
    t = d[d <= CAP_M]  # the trainer's metric pixels (trainer.metrics.valid_depth_mask)
    if t.size == 0:
        return d, empty, med, math.nan, math.nan, far
    c = float(np.median(t))
    return d, empty, med, float(np.abs(t - c).mean()), float((np.abs(t - c) / t).mean()), far


def object_figures(seq: Sequence) -> list[tuple[float, float]]:
    """``[(depth m, angular diameter rad)]`` of the primitives whose centre is in view at
    frame 0 (world = camera 0, OpenCV axes), from the scene description; [] if there is none."""
    if not seq.scene:
        return []
    from ..world.scene import Scene, bounding_radius

    scene = Scene.from_dict(seq.scene)
    K = seq.intrinsics
    W, H = seq.resolution
    out = []
    for prim in scene.primitives:
        c = prim.T_world_obj[:3, 3]
        if c[2] <= 0:
            continue
        u, v = K[0, 0] * c[0] / c[2] + K[0, 2], K[1, 1] * c[1] / c[2] + K[1, 2]
        if not (-0.5 <= u <= W - 0.5 and -0.5 <= v <= H - 0.5):
            continue
        dist = float(np.linalg.norm(c))
        size = 2.0 * math.asin(min(1.0, bounding_radius(prim) / dist))
        out.append((float(c[2]), size))
    return out


def _heading_deg(v: np.ndarray) -> float:
    n = float(np.linalg.norm(v))
    return math.degrees(math.acos(max(-1.0, min(1.0, v[2] / n)))) if n > 0 else math.nan


def dataset_stats(root: ResolutionRoot, *, split: str | None = None, max_scenes: int = 500,
                  frame_step: int = 1, progress=None) -> dict[str, Any]:
    """Measure ``root`` (see the module docstring). ``frame_step``: every k-th frame of each
    scene. ``progress``: optional callable ``(n)`` called after each scene. JSON-able dict."""
    if frame_step < 1:
        raise ValueError(f"frame_step must be >= 1, got {frame_step}")
    seqs = pick_sequences(root, split, max_scenes)
    hist = np.zeros(len(HIST_EDGES) - 1, np.int64)
    values: list[np.ndarray] = []
    medians, maes, rels, far_shares = [], [], [], []
    empty = total = 0
    objects: list[tuple[float, float]] = []
    disp, ang, heading = [], [], []
    looks: list[dict[str, float]] = []
    kinds: dict[str, int] = {}
    res, hfov = None, None
    for seq in seqs:
        res, hfov = seq.resolution, seq.hfov_deg
        for k in range(0, seq.length, frame_step):
            looks.append(frame_look(seq.load_image(k)))
            d, e, med, mae, rel, far = _frame_figures(seq.load_depth(k))
            empty += e
            total += d.size + e
            if d.size == 0:
                continue
            hist += np.histogram(np.clip(d, HIST_EDGES[0], HIST_EDGES[-1]), HIST_EDGES)[0]
            values.append(d.astype(np.float32))
            medians.append(med)
            maes.append(mae)
            rels.append(rel)
            far_shares.append(far)
        objects += object_figures(seq)
        for prim in (seq.scene or {}).get("primitives", ()):
            kind = (prim.get("material") or {}).get("kind", "none (before format 4)")
            kinds[kind] = kinds.get(kind, 0) + 1
        disp.append(seq.displacement(0, 1) if seq.length > 1 else 0.0)
        ang.append(seq.angular_speed)
        heading.append(_heading_deg(seq.velocity))
        if progress is not None:
            progress(1)
    if not values:
        raise ValueError(f"{root.path}: no depth pixels in the selected scenes")
    d = np.concatenate(values).astype(np.float64)
    far_shares_a = np.asarray(far_shares)
    W = res[0] if res else 0
    f_here = W / (2.0 * math.tan(math.radians(hfov) / 2.0))
    disparity = {}
    for r in RESOLUTIONS:
        px = (r / W) * f_here * NOMINAL_DISPLACEMENT_M / d
        disparity[str(r)] = {"median": float(np.median(px)),
                             "share_below_1px": float((px < 1.0).mean())}
    out: dict[str, Any] = {
        "source": str(root.path), "split": split or "all", "scenes": len(seqs),
        "frames": len(medians), "resolution": list(res), "hfov_deg": hfov,
        "cap_m": CAP_M, "empty_pixel_share": empty / total if total else 0.0,
        "depth": {**_summary(d),
                  "share_below_2m": float((d < 2.0).mean()),
                  "share_below_5m": float((d < 5.0).mean()),
                  "share_above_50m": float((d > 50.0).mean()),
                  "share_at_or_beyond_cap": float((d >= CAP_M).mean()),
                  "histogram": {"edges_m": HIST_EDGES.tolist(), "counts": hist.tolist()}},
        "per_image_median": {**_summary(np.asarray(medians)),
                             "values_m": [round(float(x), 3) for x in medians]},
        "frames_beyond_cap": float((far_shares_a >= FAR_FRAME_SHARE).mean()),
        "disparity_px": {"nominal_displacement_m": NOMINAL_DISPLACEMENT_M, **disparity},
        "constant": {"what": "each frame's own median depth, on the pixels <= the cap",
                     "mae_m": float(np.nanmean(maes)), "abs_rel": float(np.nanmean(rels))},
        "objects": _object_summary(objects),
        "motion": {"displacement_per_frame_m": _summary(np.asarray(disp)),
                   "angular_speed_rad_s": _summary(np.asarray(ang)),
                   "heading_deg": _summary(np.asarray(heading))},
        "look": summarise(looks, measured_px(W, LOOK_PX)),
        "look_original": ORIGINAL_LOOK,
        "materials": dict(sorted(kinds.items())) or None,
    }
    out["bands"] = check_bands(out)
    out["look_bands"] = (check_bands(out, LOOK_STILLBOX_BANDS)
                         if out["look"]["measured_at_px"] == LOOK_PX else None)
    return out


def _object_summary(objects: list[tuple[float, float]]) -> dict[str, Any] | None:
    if not objects:
        return None
    z, s = np.log(np.asarray(objects)).T
    corr = float(np.corrcoef(z, s)[0, 1]) if len(objects) > 2 else math.nan
    return {"in_view_at_frame_0": len(objects),
            "depth_m": _summary(np.exp(z)),
            "angular_diameter_deg": _summary(np.degrees(np.exp(s))),
            "log_size_log_depth_correlation": corr,
            "pairs": [[round(a, 4), round(b, 6)] for a, b in objects[:2000]]}


def lookup(stats: dict[str, Any], key: str) -> float:
    node: Any = stats
    for part in key.split("."):
        node = node[part]
    return float(node)


def check_bands(stats: dict[str, Any], bands=STILLBOX_BANDS) -> dict[str, Any]:
    """``{key: {"value", "lo", "hi", "ok", "text"}}`` for each band."""
    out = {}
    for b in bands:
        v = lookup(stats, b.key)
        out[b.key] = {"value": v, "lo": b.lo, "hi": b.hi, "ok": b.holds(v), "text": b.text}
    return out


def report_lines(stats: dict[str, Any]) -> list[str]:
    """A plain-text table of the main figures, the bands and whether each holds."""
    d, m = stats["depth"], stats["per_image_median"]
    lines = [
        f"{stats['source']} ({stats['split']}): {stats['scenes']} scenes, {stats['frames']} "
        f"frames, {stats['resolution'][0]}x{stats['resolution'][1]} px, hfov "
        f"{stats['hfov_deg']:g} deg",
        f"pixel depth (m): p5 {d['p5']:.2f}  median {d['median']:.2f}  p95 {d['p95']:.2f}  "
        f"max {d['max']:.1f}",
        f"pixels < 2 m {100 * d['share_below_2m']:.1f} %   < 5 m {100 * d['share_below_5m']:.1f} %"
        f"   > 50 m {100 * d['share_above_50m']:.1f} %   >= {stats['cap_m']:g} m "
        f"{100 * d['share_at_or_beyond_cap']:.1f} %",
        f"per-image median (m): median {m['median']:.2f}  range {m['min']:.2f}-{m['max']:.2f}",
        f"frames with >= 10 % of pixels at or beyond {stats['cap_m']:g} m: "
        f"{100 * stats['frames_beyond_cap']:.1f} %",
        "median disparity at 0.3 m (px): " + "  ".join(
            f"{r} px {stats['disparity_px'][str(r)]['median']:.2f}" for r in RESOLUTIONS),
        f"constant (each frame's median): MAE {stats['constant']['mae_m']:.2f} m, "
        f"Abs Rel {stats['constant']['abs_rel']:.3f}",
    ]
    o = stats["objects"]
    if o:
        lines.append(f"objects in view at frame 0: {o['in_view_at_frame_0']}, corr(log angular "
                     f"size, log depth) = {o['log_size_log_depth_correlation']:+.3f}")
    mo = stats["motion"]
    lines.append(f"motion: displacement/frame median {mo['displacement_per_frame_m']['median']:.3f}"
                 f" m, angular speed median {mo['angular_speed_rad_s']['median']:.3f} rad/s")
    lk = stats["look"]
    lines.append(f"look at {lk['measured_at_px']} px ({lk['frames']} frames): mean luma "
                 f"{lk['mean_luma']:.1f}, luma std {lk['luma_std']:.1f}, mean abs gradient "
                 f"{lk['mean_abs_gradient']:.1f}, luma < 40 {100 * lk['share_below_40']:.1f} %, "
                 f"luma > 215 {100 * lk['share_above_215']:.1f} %")
    for name, o in stats["look_original"].items():
        lines.append(f"  original {name}: {o['mean_luma']:.1f}, {o['luma_std']:.1f}, "
                     f"{o['mean_abs_gradient']:.1f}, {100 * o['share_below_40']:.1f} %, "
                     f"{100 * o['share_above_215']:.1f} %")
    if stats.get("materials"):
        lines.append("materials: " + ", ".join(f"{k} {v}" for k, v in stats["materials"].items()))
    lines.append("Still Box bands:")
    for v in stats["bands"].values():
        lines.append(f"  [{'ok' if v['ok'] else 'MISS'}] {v['text']}: {v['value']:.3g}")
    if stats.get("look_bands"):
        lines.append(f"Still Box look bands (at {LOOK_PX} px, from its 58 preview frames):")
        for v in stats["look_bands"].values():
            lines.append(f"  [{'ok' if v['ok'] else 'MISS'}] {v['text']}: {v['value']:.3g}")
    elif "look" in stats:
        lines.append(f"look bands: defined at {LOOK_PX} px, not checked at "
                     f"{stats['look']['measured_at_px']} px")
    return lines
