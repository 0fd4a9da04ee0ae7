"""Decoders of a dataset's frame files: RGB images and depth maps (``.npy`` / ``.exr``).

Every failure is a one-line :class:`DatasetError` naming the file (a dataset is untrusted
input); expected sizes are checked before decoding. Used by :mod:`stillbox_gen.dataset.index` (whose
sequences read through them; the extra outputs' files too: :func:`load_extra`) and the tools
that read files by name (:mod:`reproject`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import extras, schema


class DatasetError(ValueError):
    """A dataset on disk is missing, malformed or inconsistent (one-line message)."""


def first_line(e: BaseException) -> str:
    """The first line of an exception's message ("" when it has none)."""
    text = str(e).strip()
    return text.splitlines()[0] if text else ""


def load_image(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """``(H, W, 3) uint8`` RGB of an image file; ``size`` = the expected ``(W, H)``, checked
    before decoding (a decompression bomb is refused from its header). DatasetError naming
    the file when it cannot be read."""
    from PIL import Image  # local: keeps `import stillbox_gen.dataset.index` light

    try:
        with Image.open(path) as im:
            if size is not None and tuple(im.size) != tuple(size):
                raise DatasetError(f"{path}: image is {im.size[0]}x{im.size[1]}, expected "
                                   f"{size[0]}x{size[1]}")
            return np.asarray(im.convert("RGB"))
    except DatasetError:
        raise
    except Exception as e:  # noqa: BLE001 - any decoder error is the file's problem
        raise DatasetError(f"{path}: image does not decode ({type(e).__name__}: "
                           f"{first_line(e)})") from None


def load_depth(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """``(H, W) float32`` depth of a ``.npy`` / ``.exr`` file (``shape`` = expected
    ``(H, W)``). DatasetError naming the file when it cannot be read or has another shape."""
    path = Path(path)
    if path.suffix not in schema.DEPTH_SUFFIXES:
        raise DatasetError(f"unsupported depth file {path}")
    try:
        if path.suffix == ".npy":
            z = np.load(path, allow_pickle=False)
        else:
            from .exr import read_exr_depth

            z = read_exr_depth(path)
    except Exception as e:  # noqa: BLE001 - any decoder error is the file's problem
        raise DatasetError(f"{path}: depth does not decode ({type(e).__name__}: "
                           f"{first_line(e)})") from None
    if hasattr(z, "close") and not isinstance(z, np.ndarray):  # an .npz archive named .npy
        z.close()
    if not isinstance(z, np.ndarray) or z.ndim != 2 or z.dtype.kind not in "fiu" or (
            shape is not None and z.shape != tuple(shape)):
        want = f"({shape[0]}, {shape[1]})" if shape is not None else "(H, W)"
        raise DatasetError(f"{path}: depth is {getattr(z, 'dtype', '?')} "
                           f"{getattr(z, 'shape', '?')}, expected numbers of shape {want}")
    return z.astype(np.float32, copy=False)


def load_extra(output: str, path: Path, size: tuple[int, int]) -> np.ndarray:
    """One frame's extra ``output`` file (:mod:`extras`) -> ``(H, W, C) float32`` or
    ``(H, W) uint16`` (``size`` = ``(W, H)``, checked). DatasetError naming the file when it
    does not decode or has another shape or type."""
    W, H = size
    try:
        if output == "instances":
            from PIL import Image

            with Image.open(path) as im:
                if tuple(im.size) != (W, H) or im.format != "PNG" or im.mode not in (
                        "I;16", "I"):
                    raise DatasetError(f"{path}: {im.format} {im.mode} {im.size[0]}x"
                                       f"{im.size[1]}, expected a 16-bit PNG of {W}x{H}")
                a = np.asarray(im)
            if a.min(initial=0) < 0 or a.max(initial=0) > 65535:
                raise DatasetError(f"{path}: instance ids outside 0..65535")
            return a.astype(np.uint16)
        a = np.load(path, allow_pickle=False)
    except DatasetError:
        raise
    except Exception as e:  # noqa: BLE001 - any decoder error is the file's problem
        raise DatasetError(f"{path}: {output} does not decode ({type(e).__name__}: "
                           f"{first_line(e)})") from None
    want = (H, W, extras.CHANNELS[output])
    if not isinstance(a, np.ndarray) or a.dtype != np.float32 or a.shape != want:
        raise DatasetError(f"{path}: {output} is {getattr(a, 'dtype', '?')} "
                           f"{getattr(a, 'shape', '?')}, expected float32 {want}")
    return a
