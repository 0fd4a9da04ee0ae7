"""Procedural textures ``proc:<kind>:<n>``: tileable, detailed and byte-deterministic.

Split from :mod:`textures` (the bank), which re-exports these names. Every texture is a
``(S, S, 3) uint8`` C-contiguous array, row 0 = top. Tileable (wraps seamlessly under REPEAT),
full of high-frequency detail (depth from motion needs parallax that flat colour does not carry)
and byte-deterministic: PCG64 draws keyed by the id, and only IEEE-exact elementwise arithmetic
(+, -, *, /, sqrt, floor; no sin/exp/pow, whose last bit may vary with the CPU's SIMD code
path), so the same id gives the same bytes in every process.
"""

from __future__ import annotations

import zlib

import numpy as np

PROC_KINDS = ("noise", "checker", "stripes", "cells", "marble")
DEFAULT_SIZE = 256


class TextureError(ValueError):
    """A texture id or texture directory cannot be resolved. The message names it."""


def procedural_ids(count: int) -> tuple[str, ...]:
    """The first ``count`` procedural ids: kinds in turn, seeds 0, 1, ... (``proc:noise:0``,
    ``proc:checker:0``, ..., ``proc:marble:0``, ``proc:noise:1``, ...)."""
    return tuple(f"proc:{PROC_KINDS[i % len(PROC_KINDS)]}:{i // len(PROC_KINDS)}"
                 for i in range(count))


def procedural_texture(kind: str, n: int, size: int = DEFAULT_SIZE) -> np.ndarray:
    """Texture ``proc:<kind>:<n>`` as ``(size, size, 3) uint8``. Tileable; depends only on
    ``(kind, n, size)``; the random draws do not depend on ``size``, so sizes show the same
    pattern at different resolutions."""
    if kind not in _GENERATORS:
        raise TextureError(f"unknown procedural texture kind {kind!r}; choose from {PROC_KINDS}")
    rng = np.random.default_rng([zlib.crc32(kind.encode()), int(n)])
    x = (np.arange(size, dtype=np.float64) + 0.5) / size  # texel centres in [0, 1)
    img = _GENERATORS[kind](rng, x)
    out = np.clip(img * 255.0 + 0.5, 0.0, 255.0).astype(np.uint8)
    return np.ascontiguousarray(out)


def _smooth(f: np.ndarray) -> np.ndarray:
    return f * f * (3.0 - 2.0 * f)


def _lattice_interp(lat: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Periodic smoothstep interpolation of a ``(g, g)`` lattice at texel coords ``x`` (S,)."""
    g = lat.shape[0]
    t = x * g
    i0 = np.floor(t).astype(np.int64)
    f = _smooth(t - i0)
    i0 %= g
    i1 = (i0 + 1) % g
    a = lat[:, i0] * (1.0 - f) + lat[:, i1] * f  # (g, S): interpolated along columns
    return a[i0, :] * (1.0 - f)[:, None] + a[i1, :] * f[:, None]  # (S, S)


def _fbm(rng: np.random.Generator, x: np.ndarray, base: int, octaves: int,
         gain: float) -> np.ndarray:
    """Multi-octave periodic value noise, normalised to [0, 1]. Lattice ``base * 2**o``."""
    out = np.zeros((x.size, x.size))
    amp = 1.0
    for o in range(octaves):
        g = base * 2**o
        out += amp * _lattice_interp(rng.random((g, g)), x)
        amp *= gain
    return _normalise(out)


def _normalise(f: np.ndarray) -> np.ndarray:
    lo, hi = f.min(), f.max()
    return (f - lo) / (hi - lo) if hi > lo else np.zeros_like(f)


def _palette(rng: np.random.Generator, k: int) -> np.ndarray:
    """``(k, 3)`` colours in [0, 1] alternating dark and bright, so ramps have contrast."""
    col = rng.random((k, 3))
    bright = np.where(np.arange(k) % 2 == 0, rng.uniform(0.15, 0.45, k), rng.uniform(0.8, 1.0, k))
    return col / np.maximum(col.max(axis=1, keepdims=True), 1e-6) * bright[:, None]


def _ramp(t: np.ndarray, colours: np.ndarray) -> np.ndarray:
    """Piecewise-linear colour ramp: t (S, S) in [0, 1] -> (S, S, 3)."""
    k = colours.shape[0]
    s = np.clip(t, 0.0, 1.0) * (k - 1)
    i0 = np.minimum(np.floor(s).astype(np.int64), k - 2)
    f = (s - i0)[..., None]
    return colours[i0] * (1.0 - f) + colours[i0 + 1] * f


def _tri(q: np.ndarray) -> np.ndarray:
    """Triangle wave of period 1 in [0, 1] (a sin-free, bit-exact periodic profile)."""
    return np.abs(2.0 * (q - np.floor(q)) - 1.0)


def _detail(rng: np.random.Generator, x: np.ndarray, depth: float) -> np.ndarray:
    """Fine luminance grain in [1 - depth, 1], (S, S, 1): keeps large flat areas textured."""
    return (1.0 - depth + depth * _fbm(rng, x, 16, 4, 0.7))[..., None]


def _gen_noise(rng: np.random.Generator, x: np.ndarray) -> np.ndarray:
    base = int(rng.integers(2, 7))
    field = _fbm(rng, x, base, 7, float(rng.uniform(0.6, 0.75)))
    img = _ramp(field, _palette(rng, 5))
    # Independent per-channel noise: colour variation that is not a function of luminance.
    tint = np.stack([_fbm(rng, x, 8, 4, 0.6) for _ in range(3)], axis=-1)
    return (0.75 * img + 0.25 * tint) * _detail(rng, x, 0.6)


def _gen_checker(rng: np.random.Generator, x: np.ndarray) -> np.ndarray:
    k = int(rng.integers(6, 25))
    colours = _palette(rng, k * k).reshape(k, k, 3)
    rng.shuffle(colours.reshape(-1, 3))  # no dark/bright diagonal order
    ci = np.floor(x * k).astype(np.int64) % k
    img = colours[ci[:, None], ci[None, :]]
    parity = ((ci[:, None] + ci[None, :]) % 2)[..., None]
    return img * (0.7 + 0.3 * parity) * _detail(rng, x, 0.5)


def _gen_stripes(rng: np.random.Generator, x: np.ndarray) -> np.ndarray:
    a, b = 0, 0
    while a == 0 and b == 0:
        a, b = (int(v) for v in rng.integers(-3, 4, 2))
    m = int(rng.integers(3, 9))  # stripes per repeat along the wave vector
    warp = _fbm(rng, x, 3, 4, 0.5)
    q = m * (a * x[:, None] + b * x[None, :]) + float(rng.uniform(0.5, 2.0)) * warp
    img = _ramp(_smooth(_tri(q)), _palette(rng, 4))
    return img * _detail(rng, x, 0.55)


def _gen_cells(rng: np.random.Generator, x: np.ndarray) -> np.ndarray:
    g = int(rng.integers(6, 17))
    jitter = rng.random((g, g, 2))
    colours = _palette(rng, g * g)
    rng.shuffle(colours)
    t = x * g
    ci = np.floor(t).astype(np.int64)
    d1 = np.full((x.size, x.size), np.inf)
    d2 = np.full_like(d1, np.inf)
    idx = np.zeros(d1.shape, dtype=np.int64)
    for di in (-1, 0, 1):  # 3x3 neighbour cells of the jittered grid (rows)
        for dj in (-1, 0, 1):
            ni = (ci + di)[:, None]
            nj = (ci + dj)[None, :]
            wi, wj = ni % g, nj % g  # wrapped lookups: the texture tiles
            dy = ni + jitter[wi, wj, 0] - t[:, None]
            dx = nj + jitter[wi, wj, 1] - t[None, :]
            d = dx * dx + dy * dy
            closer = d < d1
            d2 = np.where(closer, d1, np.minimum(d2, d))
            idx = np.where(closer, wi * g + wj, idx)
            d1 = np.where(closer, d, d1)
    edge = np.clip((np.sqrt(d2) - np.sqrt(d1)) / 0.12, 0.0, 1.0)[..., None]
    img = colours[idx] * (0.35 + 0.65 * edge)
    return img * _detail(rng, x, 0.5)


def _gen_marble(rng: np.random.Generator, x: np.ndarray) -> np.ndarray:
    a, b = (int(v) for v in rng.integers(1, 4, 2))
    turb = _fbm(rng, x, 4, 6, 0.6)
    q = 0.5 * (a * x[:, None] + b * x[None, :]) * int(rng.integers(2, 5)) * 2 + 2.5 * turb
    v = 1.0 - _tri(q)
    v = v * v * v  # thin bright veins (integer power: exact)
    img = _ramp(0.35 * turb + 0.65 * v, _palette(rng, 3))
    return img * _detail(rng, x, 0.35)


_GENERATORS = {
    "noise": _gen_noise,
    "checker": _gen_checker,
    "stripes": _gen_stripes,
    "cells": _gen_cells,
    "marble": _gen_marble,
}
assert tuple(_GENERATORS) == PROC_KINDS
