"""Depth file size, write and read time, and error: ``.npy`` vs OpenEXR ZIP / PXR24 / none.

Renders real ``stillbox`` scenes (the preset's scene model, flat shading) at each resolution,
then writes every frame's depth in each format into a temp dir. Run on demand (not a test)::

    .venv/bin/python bench/bench_depth_formats.py [--resolutions 64 512] [--scenes 4]

Sizes are bytes per frame on disk (the mean over the frames); "x npy" is how many times
smaller than ``.npy`` (>1 = smaller). Times are per frame, one process, best of ``--repeat``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from stillbox_gen import pipeline
from stillbox_gen.core.presets import preset_config
from stillbox_gen.dataset.exr import EXR_COMPRESSIONS, read_exr_depth, write_exr_depth
from stillbox_gen.factories import make_renderer
from stillbox_gen.world.geometry import intrinsics_from_fov
from stillbox_gen.world.meshes import scene_meshes
from stillbox_gen.world.textures import TextureBank


def render_depths(res: int, scenes: int, frames: int) -> list[np.ndarray]:
    cfg = preset_config("stillbox").override({
        "num_scenes": scenes, "render.resolutions": (res,), "trajectory.num_frames": frames,
    }).validate()
    bank = TextureBank.bundled()
    renderer = make_renderer("gl", cfg, bank)
    K = intrinsics_from_fov(res, res, cfg.render.hfov_deg)
    out = []
    for i in range(scenes):
        spec = pipeline.build_scene(cfg, i, bank)
        meshes = scene_meshes(spec.scene)
        out += [renderer.render(meshes, T, K, res, res)[1] for T in spec.motion.poses()]
    renderer.close()
    return out


def writers():
    def npy(path: Path, d: np.ndarray) -> None:
        with open(path, "wb") as f:
            np.save(f, d, allow_pickle=False)

    yield "npy", ".npy", npy, np.load
    for comp in EXR_COMPRESSIONS:
        yield (f"exr {comp}", ".exr",
               lambda p, d, c=comp: write_exr_depth(p, d, c), read_exr_depth)


def measure(depths: list[np.ndarray], repeat: int) -> list[tuple]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, ext, write, read in writers():
            paths = [Path(tmp) / f"{name.replace(' ', '_')}_{k}{ext}" for k in range(len(depths))]
            best_w = best_r = float("inf")
            for _ in range(repeat):
                t0 = time.perf_counter()
                for p, d in zip(paths, depths, strict=True):
                    write(p, d)
                best_w = min(best_w, time.perf_counter() - t0)
                t0 = time.perf_counter()
                back = [read(p) for p in paths]
                best_r = min(best_r, time.perf_counter() - t0)
            size = np.mean([p.stat().st_size for p in paths])
            rel = max(float(np.max(np.abs(b.astype(np.float64) - d) / d))
                      for b, d in zip(back, depths, strict=True))
            rows.append((name, size, 1e3 * best_w / len(depths), 1e3 * best_r / len(depths), rel))
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolutions", type=int, nargs="+", default=[64, 128, 256, 512])
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    print("| px | format | bytes/frame | x npy | write ms | read ms | max rel. error |")
    print("|---:|---|---:|---:|---:|---:|---:|")
    for res in args.resolutions:
        depths = render_depths(res, args.scenes, args.frames)
        rows = measure(depths, args.repeat)
        npy_size = rows[0][1]
        for name, size, w, r, rel in rows:
            print(f"| {res} | {name} | {size:,.0f} | {npy_size / size:.2f} | {w:.2f} | {r:.2f} "
                  f"| {rel:.1e} |")


if __name__ == "__main__":
    main()
