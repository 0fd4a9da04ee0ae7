"""Run logging: CSV (always) + TensorBoard (when installed), rank 0 only; colour maps; curves.

``RUN/metrics.csv`` is long-format ``step,tag,value,wall_time`` (one row per scalar), so
adding a logged quantity never breaks the header. A resumed run first drops the rows after its
checkpoint's step (``keep_until``), so no step is logged twice, and cuts its own TensorBoard
event files back the same way (:mod:`tb_events`). TensorBoard events go to
``RUN/tb/``: the scalars, validation images, the run config (text ``config``) and the
hyper-parameters with the last validation results (HPARAMS tab). :func:`write_curves` plots
``metrics.csv`` into ``RUN/curves.png`` (matplotlib, Agg: no display needed).
"""

from __future__ import annotations

import csv
import os
import sys
import time
from pathlib import Path

import numpy as np


def colorize(values: np.ndarray, vmin: float = 0.0, vmax: float | None = None,
             cmap: str = "magma_r") -> np.ndarray:
    """``(H, W)`` float -> ``(H, W, 3) uint8`` colour map (default ``magma_r``: near = bright,
    far = dark). ``vmax`` None = the 99th percentile of the finite values."""
    from matplotlib import colormaps  # local: matplotlib is slow to import

    v = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(v)
    if vmax is None:
        vmax = float(np.percentile(v[finite], 99)) if finite.any() else 1.0
    x = np.clip((np.where(finite, v, vmax) - vmin) / max(vmax - vmin, 1e-12), 0.0, 1.0)
    return (colormaps[cmap](x)[..., :3] * 255.0 + 0.5).astype(np.uint8)


class RunLogger:
    """Scalars to CSV + TensorBoard, images to TensorBoard. A disabled logger does nothing
    (every rank but 0)."""

    def __init__(self, run_dir: str | Path, enabled: bool = True, tensorboard: bool = True,
                 keep_until: int | None = None):
        self.enabled = enabled
        self._tb = None
        self._csv = None
        self.tb_dir: Path | None = None
        if not enabled:
            return
        run_dir = Path(run_dir)
        path = run_dir / "metrics.csv"
        if path.is_file() and (keep_until is not None or not _has_header(path)):
            # a resumed run drops the rows after its checkpoint; a file a kill left without
            # its header (killed right after creating it) gets it back
            _truncate(path, keep_until if keep_until is not None else 2**62)
        elif not path.exists():  # created whole (header included) by a rename: never empty
            _write_rows(path, [HEADER])
        self._file = open(path, "a", newline="")  # noqa: SIM115 - closed in close()
        self._csv = csv.writer(self._file)
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                from .tb_events import SUFFIX, cut_events

                if keep_until is not None:  # drop what a killed run logged after last.pt
                    cut_events(run_dir / "tb", keep_until)
                # purge_step: TensorBoard also hides those steps of event files that are
                # not ours (left as they are)
                self._tb = SummaryWriter(str(run_dir / "tb"), filename_suffix=SUFFIX,
                                         purge_step=None if keep_until is None
                                         else keep_until + 1)
                self.tb_dir = run_dir / "tb"
            except ImportError:
                print("tensorboard not installed: logging to metrics.csv only", file=sys.stderr)

    def scalars(self, step: int, values: dict[str, float]) -> None:
        if not self.enabled:
            return
        now = time.time()
        for tag, v in values.items():
            self._csv.writerow([step, tag, f"{float(v):.6g}", f"{now:.3f}"])
            if self._tb is not None:
                self._tb.add_scalar(tag, float(v), step)
        self._file.flush()

    def images(self, step: int, images: dict[str, np.ndarray]) -> None:
        """``{tag: (H, W, 3) uint8}``."""
        if self.enabled and self._tb is not None:
            for tag, img in images.items():
                self._tb.add_image(tag, img, step, dataformats="HWC")

    def text(self, tag: str, text: str, step: int = 0) -> None:
        if self.enabled and self._tb is not None:
            self._tb.add_text(tag, text, step)

    def hparams(self, config: dict, metrics: dict[str, float]) -> None:
        """The run config, flattened (``optim.lr``, ...), as TensorBoard hyper-parameters with
        ``metrics`` (the last validation results) beside them, in this run's own event file."""
        if not (self.enabled and self._tb is not None):
            return
        from torch.utils.tensorboard.summary import hparams

        flat = {k: v if isinstance(v, (bool, int, float, str)) else str(v)
                for k, v in _flatten(config).items()}
        tagged = {f"hparam/{k}": float(v) for k, v in metrics.items()}
        for summary in hparams(flat, tagged):
            self._tb.file_writer.add_summary(summary)
        for tag, v in tagged.items():
            self._tb.add_scalar(tag, v)

    def close(self) -> None:
        if self.enabled:
            if self._tb is not None:
                self._tb.close()
            self._file.close()


HEADER = ["step", "tag", "value", "wall_time"]


def _has_header(path: Path) -> bool:
    with open(path, newline="") as f:
        return next(csv.reader(f), None) == HEADER


def _write_rows(path: Path, rows: list[list]) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "w", newline="") as f:
        csv.writer(f).writerows(rows)
    os.replace(tmp, path)


def _truncate(path: Path, step: int) -> None:
    """Keep the header (written even if the file lost it) and the rows of steps <= ``step``
    (unparseable rows go too)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    keep = [HEADER]
    for row in rows:
        try:
            if len(row) == len(HEADER) and int(row[0]) <= step:
                keep.append(row)
        except (ValueError, IndexError):
            continue  # the header itself, or a half-written row
    _write_rows(path, keep)


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def read_metrics(path: str | Path) -> dict[str, tuple[list[int], list[float]]]:
    """``metrics.csv`` -> ``{tag: (steps, values)}`` (in file order)."""
    series: dict[str, tuple[list[int], list[float]]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            steps, values = series.setdefault(row["tag"], ([], []))
            steps.append(int(row["step"]))
            values.append(float(row["value"]))
    return series


def write_curves(metrics_csv: str | Path, out_png: str | Path, best_metric: str = "") -> bool:
    """Plot ``metrics_csv`` into ``out_png``: one panel with the training losses, then one per
    validation scalar (``best_metric``, the one that picks best.pt, first and marked).
    Returns False (printing one line if it failed) when nothing was plotted: a plot never
    fails a run."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        series = read_metrics(metrics_csv)
        train = {k: v for k, v in series.items() if k.startswith("train/") and "loss" in k}
        val = sorted((k for k in series if k.startswith("val/")),
                     key=lambda k: (k != f"val/{best_metric}", k))
        panels = ([("training loss", train)] if train else []) + [
            (k.split("/", 1)[1] + (" (picks best.pt)" if k == f"val/{best_metric}" else ""),
             {k: series[k]}) for k in val]
        if not panels:
            return False
        ncols = min(4, len(panels))
        nrows = -(-len(panels) // ncols)
        fig = Figure(figsize=(3.3 * ncols, 2.8 * nrows), dpi=100)
        FigureCanvasAgg(fig)
        for i, (title, group) in enumerate(panels):
            ax = fig.add_subplot(nrows, ncols, i + 1)
            for tag, (steps, values) in sorted(group.items()):
                ax.plot(steps, values, marker="." if len(steps) < 30 else None, lw=1.2,
                        label=tag.split("/", 1)[1])
            ax.set_title(title, fontsize=10)
            ax.set_xlabel("step", fontsize=8)
            ax.tick_params(labelsize=8)
            ax.grid(alpha=0.3)
            if len(group) > 1:
                ax.legend(fontsize=7)
        fig.suptitle("validation" if not train else "training loss and validation", fontsize=10)
        fig.tight_layout()
        tmp = Path(out_png).with_name(f".{Path(out_png).name}.tmp.png")
        try:
            fig.savefig(tmp)
            tmp.replace(out_png)
        finally:
            tmp.unlink(missing_ok=True)  # a full disk leaves no half-written plot behind
        return True
    except Exception as e:  # noqa: BLE001 - the curves are a nicety at the end of a run
        print(f"curves.png not written: {type(e).__name__}: {e}", file=sys.stderr)
        return False
