"""The look of RGB frames: brightness, contrast, highlights, detail (pure numpy).

Measured per frame and averaged over frames, on luma ``Y = 0.299 R + 0.587 G + 0.114 B``
(Rec. 601, on the stored 8-bit values) at :data:`LOOK_PX` px: a frame larger than that and a
multiple of it is box-averaged down (what a 256 px frame averaged to 128 px is), a smaller one
is measured as it is (the figure then says ``measured_at_px``; gradients grow with blur-free
downsampling, so compare like with like). Figures:

- ``mean_luma``, ``luma_std`` (within each frame), in 8-bit units;
- ``mean_abs_gradient``: mean of ``|(dx, dy)|`` with forward differences (``Y[:, 1:] - Y[:, :-1]``
  and ``Y[1:] - Y[:-1]`` on the common ``(H-1, W-1)`` pixels), luma units per pixel;
- ``share_below_40`` / ``share_above_215``: pixels darker than 40 / brighter than 215.

:data:`ORIGINAL_LOOK` are these figures on the original Still Box's RGB panes (the DepthNet
repository's two preview animations, 58 frames in all: ``images/dataset.gif`` 47 frames, the
left 256 px pane, and ``images/still.gif`` 11 frames, its top-left 256 px pane; both averaged to
128 px). :data:`LOOK_BANDS` are bands around them.
"""

from __future__ import annotations

import numpy as np

LOOK_PX = 128
LUMA = np.array([0.299, 0.587, 0.114])
FIGURES = ("mean_luma", "luma_std", "mean_abs_gradient", "share_below_40", "share_above_215")

#: measured by :func:`frame_look` on the original's preview frames (see the module docstring)
ORIGINAL_LOOK = {
    "dataset.gif (47 frames)": {"mean_luma": 94.3, "luma_std": 54.2, "mean_abs_gradient": 15.4,
                                "share_below_40": 0.199, "share_above_215": 0.018},
    "still.gif (11 frames)": {"mean_luma": 95.8, "luma_std": 53.6, "mean_abs_gradient": 17.1,
                              "share_below_40": 0.186, "share_above_215": 0.017},
}
#: (key, lo, hi, text): bands taken from the original's 58 preview frames
LOOK_BANDS = (
    ("look.mean_luma", 80.0, 110.0, "mean luma in [80, 110]"),
    ("look.luma_std", 45.0, None, "luma std >= 45"),
    ("look.share_above_215", 0.005, 0.04, "pixels with luma > 215 in [0.5 %, 4 %]"),
    ("look.mean_abs_gradient", 13.0, 19.0, "mean abs luma gradient in [13, 19] per px"),
)


def measured_px(width: int, px: int = LOOK_PX) -> int:
    """The width :func:`luma_at` measures a ``width`` px square frame at."""
    return px if width > px and width % px == 0 else width


def luma_at(rgb: np.ndarray, px: int = LOOK_PX) -> np.ndarray:
    """``rgb (H, W, 3) uint8`` -> luma ``(h, w) float64`` box-averaged to ``px`` when H and W
    are multiples of it larger than it, else at the native size."""
    y = np.asarray(rgb, dtype=np.float64) @ LUMA
    h, w = y.shape
    if measured_px(h, px) == px and measured_px(w, px) == px and h > px:
        fh, fw = h // px, w // px
        y = y.reshape(h // fh, fh, w // fw, fw).mean(axis=(1, 3))
    return y


def frame_look(rgb: np.ndarray, px: int = LOOK_PX) -> dict[str, float]:
    """The figures of :data:`FIGURES` for one ``(H, W, 3) uint8`` frame."""
    y = luma_at(rgb, px)
    dx = y[:-1, 1:] - y[:-1, :-1]
    dy = y[1:, :-1] - y[:-1, :-1]
    return {"mean_luma": float(y.mean()), "luma_std": float(y.std()),
            "mean_abs_gradient": float(np.hypot(dx, dy).mean()),
            "share_below_40": float((y < 40).mean()), "share_above_215": float((y > 215).mean())}


def summarise(frames: list[dict[str, float]], measured_at_px: int) -> dict:
    """Per-frame figures averaged over frames (plus the frame count and the size measured)."""
    if not frames:
        return {"frames": 0}
    out = {k: float(np.mean([f[k] for f in frames])) for k in FIGURES}
    return {**out, "frames": len(frames), "measured_at_px": int(measured_at_px)}
