"""Named training recipes: ``fit --recipe NAME`` (docs/speedrun.md).

A recipe is a named set of settings of a method's run config (sections ``optim``, ``model``,
``train``, ``data`` and the method's ``options``), applied on top of the config's defaults and
under the flags given with it: ``fit --recipe original --lr 1e-3`` is the original recipe at
another learning rate. The name is recorded as ``recipe`` in ``RUN/config.json`` (and so in
every checkpoint and study report); the values are recorded too, field by field, so a saved
config never depends on what a recipe meant when it was read back.

Recipes of every method:

- ``original``: the published recipe, for faithful reproduction. Supervised (Pinard 2017, its
  public ``train.py`` as ``bench/bench_vs_original.py`` replicates it): SGD, lr 0.01, momentum
  0.9, dampening 0.9, weight decay 4e-4, constant LR, multi-scale L1 in metres, the He init
  everywhere (``head_init_depth 0``), inputs ``(x - 0.5) / 0.2``. Unsupervised (Pinard 2018):
  Adam lr 2e-4, betas (0.9, 0.999), constant, inputs ``(x - 0.5) / 0.5``, He init, the
  paper's loss (alpha 0.075, lambda 3, Laplacian smoothness). SfMLearner (Zhou 2017): Adam lr
  2e-4, betas (0.9, 0.999), constant.
- ``v1``: this project's first own recipe, the config defaults (supervised: Adam 2e-4 constant,
  L1 on log depth, prediction heads started at 10 m).
- ``sr1`` (supervised): ``v1`` with peak LR 2e-3, 50 warm-up steps and a cosine decay fitted
  to the run's steps or time budget. The best row of the 600-step, one-seed proxy screen
  (docs/speedrun.md), and better than ``v1`` there on Abs Rel, RMSE and d<1.25 together; the
  supervised default until ``sr2``.
- ``sr2`` (supervised): ``sr1`` at peak LR 4e-3, better than ``sr1`` on the three metrics
  together in the same screen (8e-3 traded Abs Rel for RMSE; a linear decay was level), so
  it was the supervised default until ``sr3``.
- ``sr3`` (supervised): ``sr2`` with exact training gaps 2..6 (``min_gap 2``: no gap-0 pairs,
  whose target is ``max_depth`` everywhere, and none shortened at a scene's end) and the
  scale-invariant log loss (``log_l1_si``). In the third screen (two seeds) the gaps alone
  beat ``sr2`` on Abs Rel, RMSE and d<1.25 together on both seeds, and the loss term added a
  little on Abs Rel and RMSE on both (d<1.25 level on one). At the 20-minute budget (paired
  runs, docs/speedrun.md) its ``last.pt`` beat ``sr2``'s ``best.pt`` and ``last.pt`` on the three
  metrics together; its ``best.pt`` (picked on val RMSE log) traded d<1.25 for Abs Rel. The
  supervised default.
- ``sr4`` (supervised): ``sr3`` with log-depth heads (``depth_activation exp``: the same
  layers and parameters, each head's output exponentiated instead of ELU + 1, so a log loss's
  gradient is the same at every depth). In the fourth screen (600 steps, two seeds) it beat
  ``sr3`` on Abs Rel and RMSE on both seeds (d<1.25 level on one, better on the other); at
  the 20-minute budget (3 paired seeds) it was level with ``sr3`` (RMSE 1.5 % lower, Abs Rel
  and d<1.25 within the seeds' spread), so it is not a default.

:data:`DEFAULT_RECIPES` names what ``fit`` uses without ``--recipe`` (new runs). A recipe
becomes a method's default only when the speed-run screen measured it better on Abs Rel, RMSE
and d<1.25 together (docs/speedrun.md).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from .config import ConfigError, RunConfig

_ORIGINAL_2017 = {
    "optim": {"optimizer": "sgd", "lr": 0.01, "momentum": 0.9, "dampening": 0.9,
              "nesterov": False, "weight_decay": 4e-4, "schedule": "constant",
              "warmup_steps": 0, "grad_clip": 0.0, "ema_decay": 0.0},
    "model": {"batch_norm": True, "input_std": 0.2, "head_init_depth": 0.0},
    "options": {"loss": "l1", "loss_weights": (0.32, 0.08, 0.02, 0.01, 0.005)},
}
_ADAM_2E4 = {"optimizer": "adam", "lr": 2e-4, "betas": (0.9, 0.999), "weight_decay": 0.0,
             "schedule": "constant", "warmup_steps": 0, "grad_clip": 0.0, "ema_decay": 0.0}

_SR3 = {"optim": {"lr": 4e-3, "schedule": "cosine", "warmup_steps": 50},
        "options": {"min_gap": 2, "loss": "log_l1_si"}}

#: ``{method: {recipe: {section: {field: value}}}}``; ``options`` = the method's options.
RECIPES: dict[str, dict[str, dict[str, dict[str, Any]]]] = {
    "supervised": {"original": _ORIGINAL_2017, "v1": {},
                   "sr1": {"optim": {"lr": 2e-3, "schedule": "cosine", "warmup_steps": 50}},
                   "sr2": {"optim": {"lr": 4e-3, "schedule": "cosine", "warmup_steps": 50}},
                   "sr3": _SR3,
                   "sr4": {**_SR3, "model": {"depth_activation": "exp"}}},
    "unsupervised": {
        "original": {"optim": _ADAM_2E4, "model": {"input_std": 0.5, "head_init_depth": 0.0},
                     "options": {"ssim_alpha": 0.075, "smooth_weight": 3.0,
                                 "smoothness": "laplacian"}},
        "v1": {},
    },
    "sfmlearner": {"original": {"optim": _ADAM_2E4}, "v1": {}},
}

#: The recipe of a new ``fit`` run without ``--recipe``, per method.
DEFAULT_RECIPES: dict[str, str] = {"supervised": "sr3", "unsupervised": "v1", "sfmlearner": "v1"}


def recipe_names(method: str) -> tuple[str, ...]:
    """The recipes ``method`` has (empty for a method without any)."""
    return tuple(RECIPES.get(method, {}))


def default_recipe(method: str) -> str:
    """What a new run of ``method`` uses without ``--recipe`` ("" for a method without any)."""
    return DEFAULT_RECIPES.get(method, "")


def apply_recipe(cfg: RunConfig, name: str) -> RunConfig:
    """``cfg`` with recipe ``name`` of its method applied and recorded (ConfigError with one
    line if the method has no such recipe)."""
    recipes = RECIPES.get(cfg.method, {})
    if name not in recipes:
        have = ", ".join(recipes) or "none"
        raise ConfigError(f"recipe {name!r}: method {cfg.method!r} has {have}")
    sections = {}
    for section, values in recipes[name].items():
        current = getattr(cfg, section)
        sections[section] = dataclasses.replace(current, **values)
    return cfg.replace(recipe=name, **sections).validate()
