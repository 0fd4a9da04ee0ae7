"""Train / val / test splits by scene, in O(1) per query (pure, stdlib only).

Scenes are assigned to splits first, then sharded within each split (:mod:`pipeline`), so the
split counts follow the fractions scene by scene: 60 scenes at 90/10 give 54 / 6 whatever the
shard size. The rule is a two-level rounding ("Bresenham") sequence over the scene index:

- the first ``n`` scenes hold ``train(n) = floor(a n + 1/2)`` train scenes, ``a`` = the train
  fraction; scene ``i`` is train when ``train(i + 1) > train(i)``;
- the others, in index order, are split the same way with ``b = val / (val + test)``: the first
  ``m`` of them hold ``floor(b m + 1/2)`` val scenes, the rest are test.

So every prefix of the scenes is split as evenly as rounding allows: scene ``i`` has the same
split at every resolution that has it (``scene_counts``), and each resolution's counts are the
fractions of its own scene count, to within a scene. Scenes are independent draws, so the
regular positions carry no bias. Fractions are taken as exact rationals (denominator <= 10^6);
all arithmetic is on integers.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class _Share:
    """Rounding sequence of the rational share ``num / den`` (0 < num <= den)."""

    num: int
    den: int

    @staticmethod
    def of(x: Fraction) -> _Share:
        return _Share(x.numerator, x.denominator)

    def taken(self, n: int) -> int:
        """How many of the first ``n`` items the share takes: ``floor(n num / den + 1/2)``."""
        return (2 * self.num * n + self.den) // (2 * self.den)

    def is_taken(self, i: int) -> bool:
        return self.taken(i + 1) > self.taken(i)

    def nth_taken(self, k: int) -> int:
        """Index of the k-th (0-based) item taken: the least n with ``taken(n) >= k + 1``,
        minus one."""
        return -(-self.den * (2 * k + 1) // (2 * self.num)) - 1

    def nth_left(self, k: int) -> int:
        """Index of the k-th item NOT taken (needs num < den): the least n with
        ``n - taken(n) >= k + 1``, minus one (``n - taken(n) = ceil(n (1 - num/den) - 1/2)``)."""
        return (2 * k + 1) * self.den // (2 * (self.den - self.num))


class SceneSplits:
    """The split of every scene index for ``fractions = (train, val, test)`` (train > 0, sum 1)."""

    def __init__(self, fractions: tuple[float, float, float]):
        f = [Fraction(x).limit_denominator(10**6) for x in fractions]
        if len(f) != 3 or min(f) < 0 or f[0] <= 0:
            raise ValueError(f"need (train > 0, val >= 0, test >= 0), got {fractions}")
        self.fractions = tuple(f)
        self._train = _Share.of(min(f[0] / sum(f), Fraction(1)))
        rest = f[1] + f[2]
        self._val = _Share.of(f[1] / rest) if rest > 0 else None

    def counts(self, n: int) -> dict[str, int]:
        """Scenes per split among the first ``n`` scenes."""
        train = self._train.taken(n)
        rest = n - train
        val = self._val.taken(rest) if self._val is not None else 0
        return {"train": train, "val": val, "test": rest - val}

    def split_of(self, i: int) -> str:
        """The split of scene index ``i``."""
        if self._train.is_taken(i):
            return "train"
        rank = i - self._train.taken(i)  # scenes before i that are not train
        return "val" if self._val is not None and self._val.is_taken(rank) else "test"

    def nth(self, split: str, k: int) -> int:
        """Scene index of the k-th (0-based) scene of ``split``."""
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}")
        if split == "train":
            return self._train.nth_taken(k)
        val = self._val
        if val is None or (split == "val" and val.num == 0) or (
                split == "test" and val.num == val.den):
            raise IndexError(f"no {split} scenes with fractions {self.fractions}")
        rank = val.nth_taken(k) if split == "val" else val.nth_left(k)
        return self._train.nth_left(rank)
