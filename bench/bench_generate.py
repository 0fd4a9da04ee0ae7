"""Generator throughput per core: render-only vs end-to-end (sample + mesh + render + write).

Run on demand (not a test), pinned to one core, e.g.::

    LP_NUM_THREADS=0 taskset -c 0 .venv/bin/python bench/bench_generate.py
    LP_NUM_THREADS=0 taskset -c 0 .venv/bin/python bench/bench_generate.py --resolutions 64 512 \
        --jpeg-encoder simplejpeg pillow --stock-pyrender

``LP_NUM_THREADS`` (llvmpipe worker threads) must be set before the process starts; 0 renders
in the calling thread. fps are frames per second of PROCESS CPU time (all threads), which is
the per-core cost and is robust to other processes sharing the machine; wall-clock fps are
printed beside them. Each measurement is the best of ``--repeat`` runs; the e2e / render
column gives the ratio of the best times and, in brackets, the median over repeats of each
repeat's own ratio (its two runs back to back: steadier on a shared machine).

(a) render-only: the same scenes' meshes built beforehand, every frame rendered.
(b) end-to-end: ``stillbox_gen.pipeline.generate_shard`` with the real renderer and texture
    bank into a temp dir: scene sampling, meshing, rendering, JPEG + .npy writing, metadata;
    once per ``--jpeg-encoder`` (``output.jpeg_encoder``), interleaved with (a) in every repeat.
    The temp dir is removed after the clock stops (earlier versions of this script timed its
    removal too: ~0.3 ms of CPU a 64 px scene, ~1 % of its end-to-end time).

(d) with ``--outputs SET [SET ...]`` (e.g. ``flow normals instances flow,normals,instances``):
    end-to-end with ``output.outputs`` = each SET (first ``--jpeg-encoder``), interleaved with
    (a) and (b), and its CPU time as a ratio to (b) without extra outputs: the extra cost of
    each output (normals and instances share one GL pass: either pays for it).

(c) with ``--stock-pyrender``: stock pyrender rendering the same scenes (``bench/stock_pyrender.py``
    in a child process with the same environment, right after (a) and (b) at each size; its
    own best of ``--repeat``), and render-only / stock as a ratio.

Scenes: the ``stillbox`` preset (the calibrated scene model, lit by default, 10 frames a
scene), once per ``--materials`` mode (``original``: the material shader, and the per-scene
cube map rendered whenever a scene is loaded, which render-only pays too since the renderer
holds one scene at a time; ``matte``: format 3's Lambertian program). The renderer and texture
bank are warm for both (a) and (b): start-up is measured by bench/bench_startup.py.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's code, as the other bench scripts (not an install's)

from stillbox_gen.core.config import JPEG_ENCODERS  # noqa: E402
from stillbox_gen.core.presets import preset_config  # noqa: E402
from stillbox_gen.factories import make_renderer  # noqa: E402
from stillbox_gen.world.geometry import intrinsics_from_fov  # noqa: E402


def _timed(fn) -> tuple[float, float]:
    """CPU and wall seconds of ``fn()``; what it returns, if not None, is called after the
    clock stops (the end-to-end runs' removal of their output)."""
    c0, w0 = time.process_time(), time.perf_counter()
    after = fn()
    c, w = time.process_time() - c0, time.perf_counter() - w0
    if after is not None:
        after()
    return c, w


def _best_interleaved(fns: dict, repeat: int) -> tuple[dict[str, tuple[float, float]], dict]:
    """Best (CPU, wall) of ``repeat`` runs of each fn, the fns taking turns in every repeat;
    and every run's CPU seconds per fn (``{name: [s, ...]}``, in repeat order)."""
    runs: dict[str, list] = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            runs[k].append(_timed(fn))
    best = {k: (min(r[0] for r in v), min(r[1] for r in v)) for k, v in runs.items()}
    return best, {k: [r[0] for r in v] for k, v in runs.items()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolutions", type=int, nargs="+", default=[64, 128, 256, 512])
    ap.add_argument("--scenes", type=int, default=6)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--shading", default=preset_config("stillbox").render.shading,
                    choices=["flat", "lit"])
    ap.add_argument("--jpeg-encoder", nargs="+", default=["simplejpeg"], choices=JPEG_ENCODERS)
    ap.add_argument("--materials", nargs="+", default=["original", "matte"],
                    choices=["original", "matte"])
    ap.add_argument("--outputs", nargs="+", default=[], metavar="SET",
                    help="also time end-to-end with these output.outputs sets (comma lists)")
    ap.add_argument("--stock-pyrender", action="store_true",
                    help="also time stock pyrender on the same scenes (child process)")
    args = ap.parse_args(argv)

    from stillbox_gen import pipeline
    from stillbox_gen.world.textures import TextureBank

    rows, out_rows = [], []
    bank = TextureBank.bundled()
    for res in args.resolutions:
        for mode in args.materials:
            row = _measure(args, res, mode, bank, pipeline)
            rows.append(row[:-1])
            out_rows.append((res, mode, row[-1]))
        if args.stock_pyrender:
            rows[-1] = rows[-1][:-1] + (_stock_pyrender(args, res),)

    lp = os.environ.get("LP_NUM_THREADS", "unset")
    print(f"\nstillbox preset scenes, shading={args.shading}  LP_NUM_THREADS={lp}  "
          f"scenes={args.scenes} x {args.frames} frames  "
          f"(fps per CPU-second; wall)\n")
    head = " | ".join(f"end-to-end fps ({e}) | e2e / render ({e}; median of repeats)"
                      for e in args.jpeg_encoder)
    extra = " | stock pyrender fps | render-only / stock" if args.stock_pyrender else ""
    print(f"| px | materials | prims | tris | render-only fps | {head}{extra} |")
    print("|---:|---|---:|---:|---:|" + "---:|---:|" * (len(args.jpeg_encoder) + bool(extra)))
    stocks = {r[0]: r[-1] for r in rows if r[-1] is not None}
    for res, mode, prims, tris, fr, wr, e2e, _ in rows:
        stock = stocks.get(res)
        cells = " | ".join(f"{fe:.0f} (wall {we:.0f}) | {ratio:.2f} ({med:.2f})"
                           for fe, we, ratio, med in e2e)
        if stock is not None:
            cells += (f" | {stock['fps_cpu']:.0f} (wall {stock['fps_wall']:.0f}) | "
                      f"{fr / stock['fps_cpu']:.1f}x")
        print(f"| {res} | {mode} | {prims:.0f} | {tris:.0f} | {fr:.0f} (wall {wr:.0f}) | "
              f"{cells} |")
    if args.outputs:
        print(f"\nextra outputs, end-to-end ({args.jpeg_encoder[0]}), CPU time / the same run "
              "without them\n")
        print("| px | materials | outputs | end-to-end fps | time / without |")
        print("|---:|---|---|---:|---:|")
        for res, mode, extra in out_rows:
            for name, (fps, ratio) in extra.items():
                print(f"| {res} | {mode} | {name} | {fps:.0f} | {ratio:.2f} |")


def _measure(args, res, mode, bank, pipeline) -> tuple:
    """One row: render-only and end-to-end fps at ``res`` with materials ``mode``, and the
    end-to-end cost of each ``--outputs`` set (last item: ``{set: (fps, time / without)}``)."""
    cfgs = {enc: preset_config("stillbox").override({
        "num_scenes": args.scenes, "seed": 0,
        "render.resolutions": (res,), "render.shading": args.shading,
        "materials.mode": mode,
        "trajectory.num_frames": args.frames, "output.scenes_per_shard": args.scenes,
        "output.split_fractions": (1.0, 0.0, 0.0),  # one shard holds every scene
        "output.jpeg_encoder": enc,
    }).validate() for enc in args.jpeg_encoder}
    cfg = cfgs[args.jpeg_encoder[0]]
    renderer = make_renderer("gl", cfg, bank)
    specs = [pipeline.build_scene(cfg, i, bank) for i in range(args.scenes)]
    # What the renderer draws, built beforehand (pipeline.scene_geometry: merged meshes in
    # matte mode, draws of cached templates with materials).
    scenes = [(pipeline.scene_geometry(cfg, s), s.motion.poses()) for s in specs]
    tris = np.mean([_triangles(ms) for ms, _ in scenes])
    prims = np.mean([len(s.scene.primitives) for s in specs])
    K = intrinsics_from_fov(res, res, cfg.render.hfov_deg)
    n_frames = args.scenes * args.frames
    for meshes, poses in scenes:  # warm-up: textures uploaded, programs compiled
        renderer.render(meshes, poses[0], K, res, res)

    def render_only():
        for meshes, poses in scenes:
            for T in poses:
                renderer.render(meshes, T, K, res, res)

    def end_to_end(c):
        tmp = tempfile.TemporaryDirectory()
        pipeline.generate_shard(c, 0, (res,), Path(tmp.name), renderer, bank)
        return tmp.cleanup  # deleting the dataset is no part of generating it: untimed

    fns = {"render": render_only}
    for enc, c in cfgs.items():
        fns[enc] = lambda c=c: end_to_end(c)
    for name in args.outputs:
        c = cfg.override({"output.outputs": tuple(name.split(","))}).validate()
        fns[f"outputs:{name}"] = lambda c=c: end_to_end(c)
    best, runs = _best_interleaved(fns, args.repeat)
    renderer.close()
    cpu_r, wall_r = best["render"]
    base = best[args.jpeg_encoder[0]][0]
    extra = {n: (n_frames / best[f"outputs:{n}"][0], best[f"outputs:{n}"][0] / base)
             for n in args.outputs}
    # Ratio of the best times, and the median of each repeat's own ratio (its render-only and
    # end-to-end runs back to back): on a shared machine the second drifts less.
    return (res, mode, prims, tris, n_frames / cpu_r, n_frames / wall_r,
            [(n_frames / best[e][0], n_frames / best[e][1], cpu_r / best[e][0],
              float(np.median(np.array(runs["render"]) / np.array(runs[e])))) for e in cfgs],
            None, extra)


def _triangles(geometry) -> int:
    """Triangles drawn per frame: merged meshes (dict) or ``world.instances.SceneDraws``."""
    if isinstance(geometry, dict):
        return sum(m.num_faces for m in geometry.values())
    return sum(d.count for d in geometry.draws)


def _stock_pyrender(args, res: int) -> dict:
    """bench/stock_pyrender.py's JSON for the same scenes at ``res`` (its own process)."""
    script = Path(__file__).with_name("stock_pyrender.py")
    out = subprocess.run([sys.executable, str(script), "--resolution", str(res),
                          "--scenes", str(args.scenes), "--frames", str(args.frames),
                          "--repeat", str(args.repeat), "--shading", args.shading],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    main()
