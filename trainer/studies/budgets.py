"""Named budgets of the three studies: ``study {compare,rotation,transfer} --budget
quick|default|paper`` (docs/studies.md, "Budgets").

A budget is a typed record of the study's size fields: scenes, optimiser steps, a wall-clock
training budget per trained row (``fit --time-budget``, minutes), batch, image size, frames.
Each field is also a flag of the study (``--steps``, ``--scenes``, ...); a flag given on the
command line overrides the budget's value, and the study records both (the budget's name, the
resolved values and which flags overrode them) in ``study_config.json`` and in its report.

- ``quick``: what the tests and CI run (seconds to a minute per row), tiny sets; its numbers
  say nothing about the methods.
- ``default``: sized for a 2-core CPU so that a whole study takes about 2 h or less (estimated
  from measured step and generation costs, see docs/studies.md). NOT yet shown to make every
  row beat the per-image-median constant: no default-budget study has been run.
- ``paper``: the seed paper's data sizes (1500 training and 100 test scenes of 20 frames) and
  the public 2018 code's training length (200 epochs x 1000 iterations at batch 4 = 200 000
  steps), for a GPU.

``time_budget_min`` 0 = trained by steps alone; with a time budget, ``steps`` is a cap (None:
no cap, the budget ends the run). The two make one training length: a flag that gives one of
them (``--steps N`` alone, as before budgets existed: exactly N steps; or ``--time-budget MIN``
alone: MIN minutes, no step cap) turns the other off unless it is given too.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from typing import Any

from ..errors import ConfigError

BUDGET_NAMES = ("quick", "default", "paper")
#: each study's step field: with ``time_budget_min`` one training length (module docstring)
STEP_FIELD = {"compare": "steps", "rotation": "max_steps"}


@dataclass(frozen=True)
class CompareBudget:
    """``study compare``: one shared budget for every trained row."""

    train_scenes: int
    test_scenes: int
    resolution: int
    frames: int  # 0 = the preset's
    steps: int | None  # optimiser steps per row (a cap when time_budget_min > 0)
    time_budget_min: float  # fit --time-budget per row, minutes (0 = by steps)
    batch_size: int


@dataclass(frozen=True)
class RotationBudget:
    """``study rotation``: test sets per level and, with ``--train``, one model per level."""

    scenes: int  # test scenes per level
    resolution: int
    frames: int  # 0 = the preset's
    train_scenes: int  # per level, with --train
    max_steps: int | None  # per trained model (a cap when time_budget_min > 0)
    time_budget_min: float  # fit --time-budget per trained model, minutes


@dataclass(frozen=True)
class TransferBudget:
    """``study transfer``: trained by steps (the validation curves train in chunks of
    ``eval_every`` steps with ``fit --resume``, which a wall-clock budget would cut unevenly)."""

    source_scenes: int
    target_scenes: int
    source_resolution: int
    target_resolution: int
    frames: int
    pretrain_steps: int
    steps: int  # every fine-tune / scratch row
    eval_every: int
    batch_size: int


BUDGETS: dict[str, dict[str, Any]] = {
    "compare": {
        "quick": CompareBudget(train_scenes=6, test_scenes=2, resolution=32, frames=7, steps=2,
                               time_budget_min=0.0, batch_size=2),
        # 4 rows x 22 min of training + ~5 min of generation and scoring: ~95 min
        "default": CompareBudget(train_scenes=1000, test_scenes=50, resolution=64, frames=0,
                                 steps=None, time_budget_min=22.0, batch_size=8),
        "paper": CompareBudget(train_scenes=1500, test_scenes=100, resolution=64, frames=20,
                               steps=200_000, time_budget_min=0.0, batch_size=4),
    },
    "rotation": {
        "quick": RotationBudget(scenes=2, resolution=32, frames=5, train_scenes=6, max_steps=2,
                                time_budget_min=0.0),
        # 4 levels x (50 test + 500 training scenes) and, with --train, 4 x 25 min: ~110 min
        "default": RotationBudget(scenes=50, resolution=64, frames=0, train_scenes=500,
                                  max_steps=None, time_budget_min=25.0),
        "paper": RotationBudget(scenes=100, resolution=64, frames=20, train_scenes=1500,
                                max_steps=200_000, time_budget_min=0.0),
    },
    "transfer": {
        "quick": TransferBudget(source_scenes=6, target_scenes=10, source_resolution=32,
                                target_resolution=32, frames=4, pretrain_steps=1, steps=2,
                                eval_every=2, batch_size=2),
        # ~0.5 s per unsupervised step at batch 8 on one core: 2400 + 4 x 2000 steps ~ 87 min,
        # plus generation, curve points and scoring: ~100 min
        "default": TransferBudget(source_scenes=600, target_scenes=100, source_resolution=64,
                                  target_resolution=48, frames=10, pretrain_steps=2400,
                                  steps=2000, eval_every=250, batch_size=8),
        "paper": TransferBudget(source_scenes=1500, target_scenes=300, source_resolution=64,
                                target_resolution=64, frames=20, pretrain_steps=200_000,
                                steps=200_000, eval_every=10_000, batch_size=4),
    },
}


def add_budget_flag(p: argparse.ArgumentParser, study: str) -> None:
    """``--budget NAME`` (default ``default``) on ``study``'s parser."""
    p.add_argument("--budget", default="default", choices=BUDGET_NAMES,
                   help="named size of the study (quick: tests / CI; default: ~2 h on a "
                        "2-core CPU; paper: the paper's sizes, for a GPU); the size flags "
                        f"below override it (study {study}: {', '.join(budget_fields(study))})")


def budget_fields(study: str) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(BUDGETS[study]["default"]))


def resolve_budget(a: argparse.Namespace, study: str) -> dict[str, Any]:
    """Fill every budget field of ``a`` that is None (its flag not given) from budget
    ``a.budget``; returns the record ``{"name", "values": {field: value}, "overridden":
    [fields given as flags]}`` (also set as ``a.budget_record``). A flag whose value is None
    after resolution stays None only where the budget's is (e.g. ``steps`` under a time
    budget: no cap). ConfigError for an unknown budget name."""
    table = BUDGETS[study]
    if a.budget not in table:  # only reachable from a saved config (argparse checks flags)
        raise ConfigError(f"study {study}: --budget {a.budget!r}: choose from "
                          f"{', '.join(table)}")
    chosen = table[a.budget]
    overridden = [n for n in budget_fields(study) if getattr(a, n, None) is not None]
    derived = {}
    steps = STEP_FIELD.get(study)
    if steps and (steps in overridden) != ("time_budget_min" in overridden):
        # one limit given: the training length is that limit alone (the other turned off)
        other, off = ("time_budget_min", 0.0) if steps in overridden else (steps, None)
        setattr(a, other, off)
        derived[other] = off
    for name in budget_fields(study):
        if name not in overridden and name not in derived:
            setattr(a, name, getattr(chosen, name))
    record = {"name": a.budget, "values": {n: getattr(a, n) for n in budget_fields(study)},
              "overridden": overridden, "derived": derived}
    a.budget_record = record
    return record


def flag_name(field: str) -> str:
    """A budget field's flag: ``time_budget_min`` -> ``--time-budget``."""
    return "--time-budget" if field == "time_budget_min" else f"--{field.replace('_', '-')}"


def budget_line(record: dict[str, Any]) -> str:
    """One Markdown line naming the budget, its values and the overriding flags."""
    vals = ", ".join(f"{k} {'(none)' if v is None else v}" for k, v in record["values"].items())
    over = ", ".join(flag_name(k) for k in record["overridden"]) or "none"
    off = "".join(f" ({k} turned off by the other training limit)"
                  for k in record.get("derived", {}))
    return (f"- Budget `{record['name']}` (trainer.studies.budgets): {vals}; overridden by "
            f"flags: {over}{off}.")
