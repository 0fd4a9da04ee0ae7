"""Per-scene random streams (docs/conventions.md, "Randomness and determinism")."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class SceneRngs(NamedTuple):
    scene: np.random.Generator  # box, primitives
    motion: np.random.Generator  # translation first, then rotation
    texture: np.random.Generator  # palette and per-surface texture choice


def scene_rngs(seed: int, scene_index: int) -> SceneRngs:
    """The three independent generators of scene ``scene_index`` in a run with ``seed``.

    Depends only on ``(seed, scene_index)``: never on worker count, shard size or order.
    """
    children = np.random.SeedSequence([int(seed), int(scene_index)]).spawn(3)
    return SceneRngs(*(np.random.default_rng(c) for c in children))
