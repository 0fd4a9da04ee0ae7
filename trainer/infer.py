"""Metric depth for a folder of ordinary frames (e.g. a stabilised drone video).

Frames are the image files of ``--images`` in name order. Frame ``k`` (for ``k >= shift``) is
paired with frame ``k - shift``; with ``displacement`` the camera travel between consecutive
frames (metres, e.g. speed / fps), the pair's displacement is ``shift * displacement`` and the
metric depth of frame ``k`` is ``output * shift * displacement / D0``. Written per frame:
``<stem>.npy`` (``(H, W) float32`` metres, input resolution) and ``<stem>.png`` (colour map,
near = bright), plus ``infer.json`` with the parameters. The first ``shift`` frames get no depth.
A monocular checkpoint (SfMLearner) sees frame ``k`` in a window of its ``seq_length``
frames ``shift`` apart centred on ``k``; its depth is scaled by ``shift * displacement`` over
its pose network's displacement between frames ``k - shift`` and ``k`` (the "P" scale); the
first and last ``shift * (seq_length // 2)`` frames get no depth.
Images run at their own size (any size >= 64 px; multiples of 64 avoid cropping inside the
net); the network assumes a field of view like its training data's (90 deg for Still Box).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from stillbox_gen.core.progress import bar

from .data.pairs import depthnet_input, hwc_to_chw
from .data.sequences import SequenceSample
from .device import resolve_device
from .eval.evaluate import load_for_eval
from .logging_utils import colorize
from .run_paths import both_ways

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


#: metres between consecutive frames, at most (1000 km: far beyond any camera; larger values
#: turn the float32 depth maps into inf)
MAX_DISPLACEMENT = 1e6


class InferError(ValueError):
    """Bad inference input (one-line message)."""


def list_frames(images: str | Path) -> list[Path]:
    d = Path(images)
    if not d.is_dir():
        raise InferError(f"--images {d} is not a directory")
    return sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


def _load(path: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))
    except (UnidentifiedImageError, OSError) as e:
        raise InferError(f"cannot read image {path}: {type(e).__name__}") from None


def check_inputs(images: str | Path, displacement: float, frame_shift: int | None,
                 out: str | Path) -> tuple[list[Path], tuple[int, int]]:
    """Validate everything that can be checked before loading a network or writing a file.
    Returns (frames, (H, W))."""
    if not (0 < displacement <= MAX_DISPLACEMENT):
        raise InferError(f"--displacement {displacement} must be a positive number of metres, "
                         f"at most {MAX_DISPLACEMENT:g}")
    if frame_shift is not None and frame_shift < 1:
        raise InferError(f"--frame-shift {frame_shift} must be >= 1")
    frames = list_frames(images)
    need = (frame_shift or 1) + 1
    if len(frames) < need:
        raise InferError(f"--images {images} holds {len(frames)} image(s); need at least {need}")
    o = Path(out)
    if o.exists() and (not o.is_dir() or any(o.iterdir())):
        raise InferError(f"--out {o} exists and is not an empty directory")
    from stillbox_gen.dataset.writer import output_dir_problem

    problem = output_dir_problem(o)  # a read-only filesystem included (access() says EROFS)
    if problem:
        raise InferError(f"--out: {problem}")
    from PIL import Image

    sizes = set()
    for p in frames:
        try:
            with Image.open(p) as im:  # header only: a decompression bomb is never decoded
                sizes.add(im.size)
                pixels = im.size[0] * im.size[1]
        except Image.DecompressionBombError:
            pixels = None
        except OSError as e:
            raise InferError(f"cannot read image {p}: {type(e).__name__}") from None
        if pixels is None or (Image.MAX_IMAGE_PIXELS and pixels > Image.MAX_IMAGE_PIXELS):
            raise InferError(f"image {p} is too large to decode safely (over "
                             f"{Image.MAX_IMAGE_PIXELS} pixels): shrink the frames")
    if len(sizes) != 1:
        raise InferError(f"--images {images}: frames differ in size {sorted(sizes)}")
    W, H = sizes.pop()
    if min(W, H) < 64:
        raise InferError(f"frames are {W}x{H}; DepthNet needs at least 64x64")
    return frames, (H, W)


@torch.no_grad()
def infer(checkpoint: str | Path, images: str | Path, displacement: float, out: str | Path,
          frame_shift: int | None = None, device: str = "auto", batch_size: int = 8) -> list[Path]:
    """Run the checkpoint's depth network over the frames (see module doc). Returns the
    ``.npy`` paths written. Raises InferError / CheckpointError before writing anything when
    inputs are bad."""
    frames, _ = check_inputs(images, displacement, frame_shift, out)
    dev = resolve_device(device)
    models = load_for_eval(checkpoint, dev)
    cfg = models.cfg
    mono = models.pair is None  # SfMLearner: windows, scale from its pose network
    shift = int(frame_shift or (models.gap if mono else cfg.data.frame_shift))
    half = models.frames // 2 if mono else 0
    first, last = (half * shift, len(frames) - half * shift) if mono else (shift, len(frames))
    need = 2 * half * shift + 1 if mono else shift + 1
    if len(frames) < need:
        raise InferError(f"--images holds {len(frames)} frames; frame shift {shift} needs "
                         f"at least {need}")
    pair_m = shift * float(displacement)
    out = Path(out)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        return _infer_into(out, frames, models, cfg, mono, shift, half, first, last, pair_m,
                           dev, batch_size, checkpoint, images, displacement)
    except BaseException:  # a failed run leaves no partial outputs (--out was new or empty)
        for p in out.iterdir():
            if p.is_file() and not p.is_symlink() and p.suffix in (".npy", ".png", ".json"):
                p.unlink(missing_ok=True)
        if created:
            try:
                out.rmdir()
            except OSError:
                pass
        raise


def _infer_into(out, frames, models, cfg, mono, shift, half, first, last, pair_m, dev,
                batch_size, checkpoint, images, displacement) -> list[Path]:
    """The body of :func:`infer` once its inputs are checked: writes into ``out``."""
    cache: dict[int, torch.Tensor] = {}

    def frame(k: int) -> torch.Tensor:
        if k not in cache:
            cache[k] = hwc_to_chw(_load(frames[k]))
            cache.pop(k - 2 * shift * max(1, half) - batch_size, None)  # bounded memory
        return cache[k]

    def depth_of(ks: list[int]) -> torch.Tensor:
        if not mono:
            ref = torch.stack([frame(k - shift) for k in ks]).to(dev)
            tgt = torch.stack([frame(k) for k in ks]).to(dev)
            return models.pair(depthnet_input(ref, tgt)).float() * (
                pair_m / cfg.data.nominal_displacement)
        imgs = torch.stack([torch.stack([frame(k + j * shift) for j in range(-half, half + 1)])
                            for k in ks]).to(dev)  # (B, N, 3, H, W) uint8
        n = len(ks)
        batch = SequenceSample(imgs, None, None, None, None,
                               torch.full((n,), half, dtype=torch.long, device=dev), None,
                               None, None)
        ref = torch.full((n,), half - 1, dtype=torch.long, device=dev)  # the frame before
        p = models.predict(batch, ref, models.modes[0])
        return p.depth * (pair_m / p.output_displacement)[:, None, None]

    written = []
    targets = list(range(first, last))
    for s in bar(range(0, len(targets), batch_size), desc="infer", unit="batch"):
        ks = targets[s : s + batch_size]
        depth = depth_of(ks).cpu().numpy()
        if not np.isfinite(depth).all():
            raise InferError(f"non-finite depth for frames {frames[ks[0]].name}..: the network "
                             f"output times the displacement overflows; check --displacement")
        for k, dmap in zip(ks, depth, strict=True):
            stem = frames[k].stem
            np.save(out / f"{stem}.npy", dmap.astype(np.float32))
            _save_png(out / f"{stem}.png", colorize(dmap))
            written.append(out / f"{stem}.npy")
    (ck_abs, ck_rel), (im_abs, im_rel) = both_ways(checkpoint, out), both_ways(images, out)
    info = {"checkpoint": ck_abs, "images": im_abs, "frames": len(frames),
            "relative_paths": {"checkpoint": ck_rel, "images": im_rel},  # to this folder
            "method": cfg.method, "frame_shift": shift,
            "displacement_per_frame_m": float(displacement), "pair_displacement_m": pair_m,
            "scale": ("pair displacement / the pose network's |t| (frame k - shift vs k)"
                      if mono else "pair displacement / nominal displacement"),
            "nominal_displacement_m": cfg.data.nominal_displacement,
            "outputs": [p.name for p in written]}
    (out / "infer.json").write_text(json.dumps(info, indent=2) + "\n")
    return written


def _save_png(path: Path, rgb: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(rgb).save(path)
