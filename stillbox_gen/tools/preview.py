"""``stillbox-gen preview DIR``: what a person looks at before training on 50 GB.

Writes into ``out`` (default ``DIR/preview/``; beside DIR when DIR is a resolution root,
whose folders must all be shards):

- ``contact_sheet.png``: for each of a few scenes spread over the dataset, a caption (scene,
  shard, split, translational speed in m/s and per frame, rotation speed in deg/s and rad/s),
  a row of RGB frames and below it the same frames' depth, colour-mapped by inverse depth
  (near = bright) with the scene's depth range printed;
- ``scene_<shard>_<pos>.gif`` per chosen scene: RGB beside depth, at the scene's frame rate.

Only the chosen shards' ``metadata.json`` are read, so previewing 80 000 scenes is instant.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core.safepath import resolve_inside
from ..dataset.index import SPLITS, Dataset, ResolutionRoot, Sequence, open_resolution_root

CMAP = "magma"
PAD = 6


def pick_root(path: Path, resolution: int | None) -> ResolutionRoot:
    """The resolution root to preview: ``resolution`` of a dataset, else its smallest."""
    path = Path(path)
    if resolution is not None and (path / "dataset.json").is_file():
        return Dataset(path).root(resolution)
    if (path / "dataset.json").is_file() and not (path / "train.txt").is_file():
        ds = Dataset(path)
        return ds.root(min(ds.resolutions))
    return open_resolution_root(path)


def pick_sequences(root: ResolutionRoot, n: int) -> list[tuple[Sequence, str]]:
    """``n`` scenes spread evenly over the root's shards (one per shard while there are enough),
    each with its split name."""
    split_of = {s: sp for sp in SPLITS for s in root.shards(sp)}
    shards = sorted(split_of)
    if not shards:
        return []
    chosen = np.linspace(0, len(shards), num=min(n, len(shards)), endpoint=False).astype(int)
    per = math.ceil(n / len(chosen))
    out = []
    for i in chosen:
        seqs = list(root.iter_shard(shards[i]))
        for j in np.linspace(0, len(seqs), num=min(per, len(seqs)), endpoint=False).astype(int):
            out.append((seqs[j], split_of[shards[i]]))
    return out[:n]


def colorize_depth(depth: np.ndarray, near: float, far: float) -> np.ndarray:
    """``(H, W) float32`` metres -> ``(H, W, 3) uint8``: inverse depth on [1/far, 1/near]
    through the colormap (near = bright); depth <= 0 (no hit) is black."""
    from matplotlib import colormaps

    inv = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-6), 0.0)
    lo, hi = 1.0 / far, 1.0 / near
    t = np.clip((inv - lo) / max(hi - lo, 1e-12), 0, 1)
    rgb = (colormaps[CMAP](t)[..., :3] * 255).astype(np.uint8)
    rgb[depth <= 0] = 0
    return rgb


def depth_range(depths: list[np.ndarray]) -> tuple[float, float]:
    """Robust (2nd, 98th percentile) depth range of a scene's frames, metres."""
    z = np.concatenate([d[d > 0].ravel() for d in depths]) if depths else np.array([1.0])
    near, far = np.percentile(z, [2, 98]) if z.size else (1.0, 2.0)
    return float(near), float(max(far, near * 1.01))


def motion_caption(seq: Sequence) -> str:
    speed = float(np.linalg.norm(seq.velocity))
    w = seq.angular_speed
    return (f"speed {speed:.2f} m/s ({speed * seq.time_step:.3f} m/frame), "
            f"rotation {math.degrees(w):.1f} deg/s ({w:.3f} rad/s)")


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: fixed bitmap font
        return ImageFont.load_default()


def _cell(img: np.ndarray, size: int):
    from PIL import Image

    im = Image.fromarray(img)
    if im.size[0] != size:
        im = im.resize((size, size), Image.NEAREST if size > im.size[0] else Image.BILINEAR)
    return im


def _colorbar(width: int, height: int) -> np.ndarray:
    t = np.linspace(1, 0, width)[None, :].repeat(height, axis=0)  # near (left) -> far (right)
    from matplotlib import colormaps

    return (colormaps[CMAP](t)[..., :3] * 255).astype(np.uint8)


def contact_sheet(chosen: list[tuple[Sequence, str]], frames: int, cell: int, title: str):
    """The contact sheet as a PIL image (see the module docstring)."""
    from PIL import Image, ImageDraw

    font, small = _font(14), _font(12)
    n_cols = max(min(frames, s.length) for s, _ in chosen)
    width = PAD + n_cols * (cell + PAD)
    width = max(width, 560)
    cap_h, lab_h = 40, 16
    block_h = cap_h + lab_h + 2 * (cell + PAD)
    head_h = 48
    sheet = Image.new("RGB", (width, head_h + len(chosen) * block_h), (24, 24, 24))
    draw = ImageDraw.Draw(sheet)
    draw.text((PAD, 6), title, fill=(240, 240, 240), font=font)
    x = PAD
    for part in ("RGB above, depth below. Depth colour: near", None, "far (range per scene)"):
        if part is None:
            sheet.paste(Image.fromarray(_colorbar(100, 10)), (int(x), 30))
            x += 106
        else:
            draw.text((x, 26), part, fill=(200, 200, 200), font=small)
            x += draw.textlength(part, font=small) + 6
    for b, (seq, split) in enumerate(chosen):
        y = head_h + b * block_h
        ks = np.linspace(0, seq.length - 1, num=min(frames, seq.length)).round().astype(int)
        depths = [seq.load_depth(k) for k in ks]
        near, far = depth_range(depths)
        label = f"scene #{seq.scene_index if seq.scene_index is not None else '?'} " \
                f"(shard {seq.shard}, position {seq.position}, {split})"
        draw.text((PAD, y + 4), label, fill=(255, 255, 255), font=font)
        draw.text((PAD, y + 22), f"{motion_caption(seq)}; depth {near:.1f}-{far:.1f} m",
                  fill=(210, 210, 210), font=small)
        for c, (k, z) in enumerate(zip(ks, depths, strict=True)):
            x = PAD + c * (cell + PAD)
            draw.text((x, y + cap_h), f"frame {k}", fill=(180, 180, 180), font=small)
            sheet.paste(_cell(seq.load_image(int(k)), cell), (x, y + cap_h + lab_h))
            y_depth = y + cap_h + lab_h + cell + PAD
            sheet.paste(_cell(colorize_depth(z, near, far), cell), (x, y_depth))
    return sheet


def scene_gif(seq: Sequence, path: Path, cell: int) -> Path:
    """Animated GIF of one scene: RGB | depth side by side, one loop per sequence."""
    from PIL import Image

    depths = [seq.load_depth(k) for k in range(seq.length)]
    near, far = depth_range(depths)
    frames = []
    for k in range(seq.length):
        im = Image.new("RGB", (2 * cell + PAD, cell), (0, 0, 0))
        im.paste(_cell(seq.load_image(k), cell), (0, 0))
        im.paste(_cell(colorize_depth(depths[k], near, far), cell), (cell + PAD, 0))
        frames.append(im.quantize(colors=256, method=Image.Quantize.MEDIANCUT))
    ms = max(20, int(round(seq.time_step * 1000)))
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=ms, loop=0)
    return path


def preview(path: str | Path, out: str | Path | None = None, *, resolution: int | None = None,
            scenes: int = 4, frames: int = 4, gifs: bool = True) -> list[Path]:
    """Write the contact sheet (and GIFs) of the dataset/root at ``path``; return the files."""
    path = Path(path)
    root = pick_root(path, resolution)
    chosen = pick_sequences(root, scenes)
    if not chosen:
        from ..dataset.index import DatasetError

        raise DatasetError(f"{root.path} lists no shards")
    if out is None:  # never inside a resolution root, where every folder must be a shard
        same = path.resolve() == Path(root.path).resolve()
        out = (Path(root.path).parent if same else path) / "preview"
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res = chosen[0][0].resolution[0]
    cell = int(min(max(res, 128), 256))
    title = f"{path.resolve().name} - {res}x{chosen[0][0].resolution[1]} px, " \
            f"{chosen[0][0].hfov_deg:g} deg horizontal FOV"
    sheet_path = out / "contact_sheet.png"
    contact_sheet(chosen, frames, cell, title).save(sheet_path, optimize=True)
    written = [sheet_path]
    if gifs:
        for seq, _ in chosen:
            name = f"scene_{seq.shard.replace('/', '_')}_{seq.position:04d}.gif"
            written.append(scene_gif(seq, resolve_inside(out, name, "preview GIF"), cell))
    return written
