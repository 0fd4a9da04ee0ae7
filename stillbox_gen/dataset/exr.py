"""OpenEXR depth files: float32, one channel ``Z``; ZIP (lossless) or PXR24 (lossy) compression.

Uses the ``OpenEXR`` package (imageio silently writes TIFF when asked for .exr: docs/format.md,
"Depth files").
Compressions (``output.exr_compression``), measured on rendered ``stillbox`` scene depth by
``bench/bench_depth_formats.py`` (docs/rendering.md), size relative to ``.npy``:

- ``zip`` (default): lossless (zlib over 16 scanlines). Barely smaller than ``.npy``: 0.99x
  at 64 px (larger), 1.01x at 128, 1.05x at 256, 1.11x at 512; the low mantissa bits of
  float32 depth are noise to zlib. Slower to write than ``.npy``.
- ``pxr24``: lossy: each float32 is rounded to 24 bits (15 mantissa bits) before zlib, a
  relative error below 2^-16 ~ 1.5e-5 (1.5 mm at 100 m), far below what the networks resolve;
  2.6x smaller than ``.npy`` at 64 px, 3.4x at 128, 4.8x at 256, 7.1x at 512, and faster to
  write than ``zip``.

Any of them is read back by :func:`read_exr_depth` (the file says how it was compressed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.config import EXR_COMPRESSIONS  # noqa: E402  (one list: config validates it)

#: worst relative error of each compression on positive depth (pxr24: 15 stored mantissa bits)
MAX_RELATIVE_ERROR = {"zip": 0.0, "pxr24": 2.0**-16}


def write_exr_depth(path: str | Path, depth: np.ndarray, compression: str = "zip") -> None:
    """Write ``(H, W) float32`` depth to ``path`` with ``compression`` in EXR_COMPRESSIONS."""
    import OpenEXR

    codes = {"zip": OpenEXR.ZIP_COMPRESSION, "pxr24": OpenEXR.PXR24_COMPRESSION}
    if compression not in codes:
        raise ValueError(f"unknown EXR compression {compression!r}; choose from "
                         f"{EXR_COMPRESSIONS}")
    header = {"compression": codes[compression], "type": OpenEXR.scanlineimage}
    data = np.ascontiguousarray(depth, dtype=np.float32)
    with OpenEXR.File(header, {"Z": data}) as f:
        f.write(str(path))


def read_exr_depth(path: str | Path) -> np.ndarray:
    """Read the ``Z`` channel of ``path`` as ``(H, W) float32``."""
    import OpenEXR

    with OpenEXR.File(str(path)) as f:
        channels = f.channels()
        if "Z" not in channels:
            raise ValueError(f"{path}: no Z channel (has {sorted(channels)})")
        return np.array(channels["Z"].pixels, dtype=np.float32)
