"""What the three studies share (:mod:`.rotation`, :mod:`.compare`, :mod:`.transfer`): making
a study's data set with the generator, loading a checkpoint as a study row, scoring it on a set
of sequences, and the one CSV writer of their reports."""

from __future__ import annotations

import argparse
import csv
import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from stillbox_gen.core.config import ConfigError as GenConfigError
from stillbox_gen.core.config import GeneratorConfig

from ..errors import ConfigError
from ..eval.evaluate import load_for_eval
from ..eval.windows import CONSTANT, evaluate_windows
from ..methods import EvalModels
from ..metrics import SCALES

# ----------------------------------------------------------------------------- data sets


def study_set_config(a: argparse.Namespace, seed: int, scenes: int,
                     split: tuple[float, ...], study: str = "study",
                     extra: dict[str, Any] | None = None) -> GeneratorConfig:
    """The generator config of a study's data set: preset ``a.preset`` with ``scenes`` scenes
    of seed ``seed`` at ``a.resolution`` px (``a.frames`` frames when set), split
    ``split``, and the dotted overrides ``extra``; an invalid one is a ConfigError naming
    ``study``. Used by the rotation study and ``study compare``."""
    from stillbox_gen.core.presets import preset_config

    over: dict[str, Any] = {
        "seed": seed, "num_scenes": scenes, "scene_counts": (),
        "render.resolutions": (a.resolution,), "output.split_fractions": split,
        # >= 3 shards so that every split with a positive fraction gets one
        "output.scenes_per_shard": max(1, min(50, -(-scenes // 10))),
        **(extra or {}),
    }
    if a.frames:
        over["trajectory.num_frames"] = a.frames
    try:
        return preset_config(a.preset).override(over).validate()
    except GenConfigError as e:
        raise ConfigError(f"{study}: {e}") from None


def generate(cfg: GeneratorConfig, out: Path, a: argparse.Namespace) -> Path:
    """Generate (or reuse) ``cfg`` into ``out``; returns the resolution root."""
    from stillbox_gen.run import RunError, run_generation

    try:
        summary = run_generation(cfg, out, workers=a.gen_workers, quiet=True,
                                 renderer_kind=a.renderer)
    except RunError as e:
        raise ConfigError(f"study: {e}") from None
    if not summary.complete:
        raise ConfigError(f"study: generating {out} failed: {summary.line()}; rerun to resume")
    return out / str(a.resolution)


# ----------------------------------------------------------------------------- rows


@dataclass
class StudyModel:
    """A checkpoint ready for the study: its method's :class:`trainer.methods.EvalModels`
    (models in eval mode, the windows to evaluate on) plus its label and file hash."""

    label: str
    path: str
    models: EvalModels
    sha256: str

    @property
    def cfg(self):  # trainer.config.RunConfig
        return self.models.cfg

    @property
    def modes(self) -> tuple[str, ...]:
        return self.models.modes


def load_model(spec: str, device: torch.device, frame_shift: int | None) -> StudyModel:
    """``[LABEL=]PATH`` -> :class:`StudyModel` (CheckpointError when unusable)."""
    label, eq, path = spec.partition("=")
    if not eq or not label or Path(spec).is_file():
        label, path = "", spec
    models = load_for_eval(path, device, frame_shift=frame_shift, posenet=True)
    p = Path(path)
    label = label or f"{models.cfg.method}:{p.parent.name}/{p.name}"
    sha = hashlib.sha256(p.read_bytes()).hexdigest()
    return StudyModel(label, str(path), models, sha)


def run_finished(last: Path, steps: int | None, time_budget_min: float) -> bool:
    """Whether the run whose ``last.pt`` is ``last`` has trained its budget: ``steps`` steps
    (None: no step cap) or ``time_budget_min`` minutes (0: none), as ``fit`` counts them (the
    seconds trained are saved in ``last.pt``, across resumes)."""
    from ..checkpoint import load_checkpoint

    if not last.is_file():
        return False
    state = load_checkpoint(last)
    if steps is not None and int(state["step"]) >= steps:
        return True
    seconds = float((state.get("extra") or {}).get("train_seconds", 0.0))
    return time_budget_min > 0 and seconds >= time_budget_min * 60.0


def budget_fit_flags(steps: int | None, time_budget_min: float) -> list[str]:
    """The `fit` flags of a row's budget: ``--max-steps`` (when capped), ``--time-budget``
    (when > 0)."""
    return ([] if steps is None else ["--max-steps", str(steps)]) + (
        ["--time-budget", f"{time_budget_min:g}"] if time_budget_min > 0 else [])


# ----------------------------------------------------------------------------- evaluation


def evaluate_model(m: StudyModel, seqs, batch_size: int, device: torch.device,
                   max_pairs: int = 0) -> dict[str, Any]:
    """Metrics of one model on one level's sequences (by
    :func:`trainer.eval.windows.evaluate_windows`): ``{mode: {scale: metrics with ci95}}``
    plus ``pairs``, ``constant`` (the per-image-median constant on the same pairs, with ci95)
    and (with a pose network) ``posenet_rot_err_deg``."""
    w = evaluate_windows(m.models, seqs, batch_size, device, max_pairs, constant=True)
    res: dict[str, Any] = {mode: {s: w.result(mode, s) for s in SCALES} for mode in m.modes}
    res["pairs"] = w.pairs
    res["constant"] = w.result(CONSTANT, "gt_scale")
    pose = w.pose_errors_deg()
    if pose:
        res["posenet_rot_err_deg"] = pose["rot_err_deg"]
    return res


# ----------------------------------------------------------------------------- CSV


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else repr(v)  # full precision: reproducible
    return str(v)


def row_value(row: dict[str, Any], column: str) -> Any:
    """A CSV cell: the row's own key, else its ``ci95`` interval end (:func:`_ci`)."""
    return row.get(column, _ci(row, column))


def write_csv(path: Path, rows: list[dict[str, Any]], columns: tuple[str, ...],
              value: Callable[[dict[str, Any], str], Any] = row_value) -> None:
    """``rows`` as ``columns``, one line each, floats at full precision (:func:`_fmt`); the
    one CSV writer of the studies (rotation, compare, transfer)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow([_fmt(value(r, c)) for c in columns])


def _ci(row: dict[str, Any], column: str) -> float | None:
    """``abs_rel_ci95_lo`` -> ``row["ci95"]["abs_rel"][0]`` (None when absent)."""
    key, sep, end = column.rpartition("_ci95_")
    ci = row.get("ci95") or {}
    if not sep or key not in ci:
        return None
    return ci[key][0 if end == "lo" else 1]
