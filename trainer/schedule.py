"""The learning-rate schedule and the wall-clock budget of a run (``fit --time-budget MIN``).

A schedule is a multiplier of the peak LR (``optim.lr``) as a function of the step and of the
run's *progress* in [0, 1]. Progress is the larger of the two fractions of the run's limits
that are used up: steps (``step / train.max_steps``, or ``train.schedule_steps`` when set: a
run trained in ``--resume`` chunks keeps one schedule over all of them) and, with a time
budget, wall-clock seconds (``elapsed / budget``). So the same cosine or linear decay is fitted
to whichever limit ends the run: a step-bounded run decays exactly as it did before budgets
existed, and a budget-bounded run reaches the end of its decay when its time is up, whatever
the machine's speed. Warm-up is in steps (linear from ``1 / warmup_steps`` to 1).

Schedules after warm-up (``optim.schedule``):

- ``constant``: 1;
- ``cosine``: ``0.5 (1 + cos(pi p))``, 1 -> 0;
- ``linear``: ``1 - p``, 1 -> 0 (with warm-up, the one-cycle / trapezoid shape of the speed-run
  records: up, then straight down to zero);
- ``step``: ``gamma ** (steps after warm-up // step_size)`` (steps only, as before).

``p`` is the post-warm-up progress: ``(step - warmup) / (max_steps - warmup)`` for steps, the
time fraction as it is for a budget (warm-up takes a few seconds of a budget of minutes).
"""

from __future__ import annotations

import math
import time

SCHEDULES = ("constant", "cosine", "linear", "step")


def lr_factor(step: int, cfg, max_steps: int, time_fraction: float = 0.0) -> float:
    """Multiplier of the peak LR at ``step`` (module docstring). ``cfg``: an OptimConfig;
    ``time_fraction``: elapsed / budget of a time-budgeted run (0 without a budget)."""
    if cfg.warmup_steps and step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    s = step - cfg.warmup_steps
    if cfg.schedule == "step":
        return cfg.gamma ** (s // cfg.step_size)
    span = max(1, max_steps - cfg.warmup_steps)
    p = min(1.0, max(min(s, span) / span, time_fraction))
    if cfg.schedule == "cosine":
        return 0.5 * (1.0 + math.cos(math.pi * p))
    if cfg.schedule == "linear":
        return 1.0 - p
    return 1.0


class BudgetClock:
    """Wall-clock seconds a run has trained, across resumes, against its budget.

    ``budget_s``: the budget in seconds (0 = none: :meth:`spent` is never true and
    :meth:`fraction` is 0). ``already_s``: seconds a resumed run had trained before (saved in
    ``last.pt``). The clock runs from :meth:`start` (the first training step; model building,
    data indexing and the auto worker calibration are not counted) and includes validation
    and checkpoint writing, which a user's budget pays for too. ``now`` is injectable for
    tests (seconds, monotonic)."""

    def __init__(self, budget_s: float, already_s: float = 0.0, now=time.monotonic):
        self.budget_s, self.already_s, self._now = float(budget_s), float(already_s), now
        self._t0: float | None = None

    def start(self) -> None:
        self._t0 = self._now()

    def elapsed(self) -> float:
        """Seconds trained so far, this run and the runs it resumes."""
        return self.already_s + (self._now() - self._t0 if self._t0 is not None else 0.0)

    def fraction(self) -> float:
        """``elapsed / budget`` (0 without a budget)."""
        return self.elapsed() / self.budget_s if self.budget_s > 0 else 0.0

    def spent(self) -> bool:
        """True once a budgeted run has trained for its whole budget."""
        return self.budget_s > 0 and self.elapsed() >= self.budget_s
