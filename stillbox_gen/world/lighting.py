"""Lambertian shading by directional lights fixed in the world (pure numpy).

A surface point's brightness is ``albedo * (ambient + (1 - ambient) * direct)`` with
``direct = sum_i w_i max(0, n . l_i)`` (n: unit outward normal, l_i: unit direction towards
light i, w_i its share, the shares summing to 1). Nothing here depends on the camera: the same
point has the same colour in every view, so the brightness constancy that photometric losses
assume holds exactly for these diffuse surfaces (a headlight would break it). No shadows.

The renderer receives ``direct`` per vertex (``MeshData.light``) and applies the ambient term
(``render.ambient``) per fragment; :func:`shade` is the same formula for reference and tests.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def direct_light(normals: np.ndarray, lights: Sequence) -> np.ndarray:
    """``normals (V, 3)`` unit, world frame; ``lights``: items with ``.direction (3,)`` (unit,
    towards the light) and ``.intensity``. Returns ``(V,) float32`` in [0, 1] (1 everywhere
    when there are no lights: unlit)."""
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if not len(lights):
        return np.ones(len(n), np.float32)
    # (3, K) in C order: ``n @ L.T`` to the bit, without numpy's slow transposed-operand path.
    LT = np.array([light.direction for light in lights], dtype=np.float64).T.copy()
    w = np.array([light.intensity for light in lights], dtype=np.float64)  # (K,)
    d = n @ LT
    return np.clip(np.maximum(d, 0.0, out=d) @ w, 0.0, 1.0).astype(np.float32)


def shade(direct: np.ndarray, ambient: float) -> np.ndarray:
    """Brightness factor ``ambient + (1 - ambient) * direct`` (same shape, float32)."""
    return (ambient + (1.0 - ambient) * np.asarray(direct, dtype=np.float32)).astype(np.float32)
