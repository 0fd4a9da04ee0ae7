"""Per-scene random streams (docs/conventions.md, "Randomness and determinism")."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class SceneRngs(NamedTuple):
    scene: np.random.Generator  # box, primitives
    motion: np.random.Generator  # translation first, then rotation
    texture: np.random.Generator  # palette and per-surface texture choice
    material: np.random.Generator  # per-primitive materials (format 4 on)


def scene_rngs(seed: int, scene_index: int) -> SceneRngs:
    """The four independent generators of scene ``scene_index`` in a run with ``seed``.

    Depends only on ``(seed, scene_index)``: never on worker count, shard size or order. The
    first three are the streams of formats 1-3 (``spawn(4)[:3]`` equals ``spawn(3)``: the
    material stream, added in format 4, changes none of their draws).
    """
    children = np.random.SeedSequence([int(seed), int(scene_index)]).spawn(4)
    return SceneRngs(*(np.random.default_rng(c) for c in children))
