"""Generation scaling benchmark: frames/s per executor, worker memory over many scenes, and the
time and bytes of the full original-size Still Box extrapolated from measured subsets.

    .venv/bin/python bench/bench_scaling.py                 # ~10 min on 2 cores
    .venv/bin/python bench/bench_scaling.py --quick         # smoke run, ~2 min

Everything uses the real renderer (pyrender on EGL; Mesa llvmpipe here) and the real writer.
Prints markdown tables (recorded in docs/scaling.md) and optionally writes them as JSON.

1. frames/s with 1 worker (in-process), 2 local workers and Ray with 2 CPUs, on the ``tiny``
   preset (more scenes than its default 16) and on a 64 px ``stillbox`` subset: end to end
   (``seconds``: includes starting the worker processes, which a local pool pays on every run)
   and steady state (frames over the shards' own time / workers), each also as a ratio to one
   worker. Ray twice, like for like with the pool: cold (a fresh ``ray.init`` and fresh workers
   inside the clock) and warm (workers started before the clock: what a long-lived cluster
   gives).
2. Worker memory: RSS of each worker after each of its shards over ``--memory-scenes`` scenes
   (64 px stillbox, 2 workers): flat = no leak.
3. Per resolution (stillbox preset, 2 workers): seconds and bytes per scene on a subset,
   extrapolated to the original counts (80000/16000/3200/3200 scenes, 10 frames); and one
   proportional joint run (the counts / ``--full-divisor``, all four resolutions in one run,
   as ``--full`` generates them, each scene's meshes built once for all its resolutions).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stillbox_gen.core.presets import FULL_SCENE_COUNTS, preset_config  # noqa: E402
from stillbox_gen.run import run_generation  # noqa: E402


def gen(cfg, workers: int, executor: str = "local"):
    out = Path(tempfile.mkdtemp(prefix="bench_scaling_"))
    try:
        t0 = time.perf_counter()
        s = run_generation(cfg, out / "ds", workers=workers, quiet=True, executor=executor)
        wall = time.perf_counter() - t0
        assert s.complete, s.failed
        return s, wall
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _ray_init() -> float:
    import ray

    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"LP_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}})
    return time.perf_counter() - t0


def throughput(args) -> list[dict]:
    """Per set: 1 worker, 2 local workers (a pool is started per run: cold), Ray cold (a fresh
    ``ray.init`` and fresh workers inside the clock, like for like with the pool) and Ray warm
    (workers already started: its steady state, start-up reported apart)."""
    rows = []
    sets = {
        "tiny (64 px, 6 frames, rotation)": preset_config("tiny").override(
            {"num_scenes": args.tiny_scenes}),
        "stillbox 64 px subset (10 frames)": preset_config("stillbox").override(
            {"num_scenes": args.subset_scenes, "output.scenes_per_shard": 10}),
    }
    try:
        import ray
    except ImportError:
        ray = None
    ray_init = None
    runs = [("1 worker", 1, "local"), ("2 workers", 2, "local")]
    if ray is not None:
        runs += [("Ray, 2 CPUs, cold", 2, "ray-cold"), ("Ray, 2 CPUs, warm", 2, "ray")]
    for name, cfg in sets.items():
        one = None
        for label, workers, ex in runs:
            extra = 0.0
            if ex == "ray-cold":
                if ray.is_initialized():
                    ray.shutdown()
                extra = _ray_init()  # counted: the pool's start-up is counted too
                ray_init = extra
            if ex == "ray":  # warm the Ray workers (imports, GL) before the clock starts
                gen(cfg.override({"num_scenes": 4, "output.scenes_per_shard": 1,
                                  "output.split_fractions": (1.0, 0.0, 0.0)}), 2, "ray")
            s, wall = gen(cfg, workers, "ray" if ex.startswith("ray") else ex)
            seconds = s.seconds + extra
            # steady state: frames per second of shard work, `workers` shards at a time
            steady = s.frames / (s.shard_seconds / workers)
            row = {"set": name, "executor": label, "frames": s.frames,
                   "seconds": round(seconds, 2), "fps": round(s.frames / seconds, 1),
                   "steady_fps": round(steady, 1), "wall_s": round(wall + extra, 2)}
            one = one or row
            row["x_fps"] = round(row["fps"] / one["fps"], 2)
            row["x_steady"] = round(row["steady_fps"] / one["steady_fps"], 2)
            rows.append(row)
            print(rows[-1], flush=True)
    if ray is not None and ray.is_initialized():
        ray.shutdown()
    return rows, ray_init


def memory(args) -> list[dict]:
    cfg = preset_config("stillbox").override({"num_scenes": args.memory_scenes,
                                              "output.scenes_per_shard": 25})
    s, wall = gen(cfg, 2)
    rows = []
    for pid, trace in s.worker_memory.items():
        rss = [r for r, _ in trace]
        rows.append({"worker": pid, "shards": len(trace), "scenes": 25 * len(trace),
                     "rss_first_mb": round(rss[0] / 1024, 1),
                     "rss_mid_mb": round(rss[len(rss) // 2] / 1024, 1),
                     "rss_last_mb": round(rss[-1] / 1024, 1),
                     "peak_mb": round(max(p for _, p in trace) / 1024, 1)})
        print(rows[-1], flush=True)
    return rows, {"frames": s.frames, "seconds": round(s.seconds, 1),
                  "fps": round(s.frames / s.seconds, 1), "bytes": s.bytes_written}


def per_resolution(args) -> list[dict]:
    rows = []
    subset = {64: args.res_scenes[0], 128: args.res_scenes[1], 256: args.res_scenes[2],
              512: args.res_scenes[3]}
    for r, n in subset.items():
        cfg = preset_config("stillbox").override({"num_scenes": n, "render.resolutions": (r,),
                                                  "output.scenes_per_shard": max(1, n // 8)})
        s, _ = gen(cfg, 2)
        full = FULL_SCENE_COUNTS[r]
        rows.append({"resolution": r, "scenes_measured": n, "fps": round(s.frames / s.seconds, 1),
                     "s_per_scene": s.seconds / n, "bytes_per_scene": s.bytes_written / n,
                     "full_scenes": full, "full_hours": s.seconds / n * full / 3600,
                     "full_gb": s.bytes_written / n * full / 1e9})
        print(rows[-1], flush=True)
    d = args.full_divisor
    counts = tuple(max(1, FULL_SCENE_COUNTS[r] // d) for r in (64, 128, 256, 512))
    cfg = preset_config("stillbox").override({
        "num_scenes": counts[0], "scene_counts": counts, "render.resolutions": (64, 128, 256, 512),
        "output.scenes_per_shard": 10})
    s, _ = gen(cfg, 2)
    joint = {"counts": counts, "seconds": round(s.seconds, 1), "bytes": s.bytes_written,
             "full_hours": s.seconds * d / 3600, "full_gb": s.bytes_written * d / 1e9,
             "fps": round(s.frames / s.seconds, 1)}
    print(joint, flush=True)
    return rows, joint


def markdown(res: dict) -> str:
    out = ["### Throughput (frames/s)", "",
           "| set | executor | frames | seconds | frames/s (vs 1 worker) | steady frames/s "
           "(vs 1 worker) |", "|---|---|---:|---:|---:|---:|"]
    for r in res["throughput"]:
        out.append(f"| {r['set']} | {r['executor']} | {r['frames']} | {r['seconds']} | "
                   f"{r['fps']} ({r['x_fps']}x) | {r['steady_fps']} ({r['x_steady']}x) |")
    if res.get("ray_init_s") is not None:
        out += ["", f"Ray start-up (ray.init, local, 2 CPUs): {res['ray_init_s']:.1f} s, "
                    "counted in the cold row's seconds, not in the warm row's."]
    if "memory_run" not in res:
        return "\n".join(out)
    m = res["memory_run"]
    out += ["", f"### Worker memory over {m['frames'] // 10} scenes (64 px, 2 workers, "
                f"{m['fps']} frames/s)", "",
            "| worker | shards | RSS after 1st shard | RSS mid-run | RSS at end | peak |",
            "|---|---:|---:|---:|---:|---:|"]
    for i, r in enumerate(res["memory"]):
        out.append(f"| {i + 1} | {r['shards']} | {r['rss_first_mb']} MB | {r['rss_mid_mb']} MB | "
                   f"{r['rss_last_mb']} MB | {r['peak_mb']} MB |")
    out += ["", "### Full original Still Box, extrapolated (stillbox preset, 10 frames, 2 workers)",
            "", "| resolution | measured scenes | frames/s | s/scene | MB/scene | full scenes | "
                "full time | full size |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in res["per_resolution"]:
        out.append(f"| {r['resolution']} | {r['scenes_measured']} | {r['fps']} | "
                   f"{r['s_per_scene']:.3f} | {r['bytes_per_scene'] / 1e6:.2f} | "
                   f"{r['full_scenes']} | {r['full_hours']:.2f} h | {r['full_gb']:.1f} GB |")
    tot_h = sum(r["full_hours"] for r in res["per_resolution"])
    tot_gb = sum(r["full_gb"] for r in res["per_resolution"])
    out.append(f"| all | | | | | 102400 | {tot_h:.2f} h | {tot_gb:.1f} GB |")
    j = res["joint"]
    out += ["", f"Joint proportional run (counts {'/'.join(map(str, j['counts']))}, all "
                f"resolutions in one run as `--full` does): {j['seconds']} s, "
                f"{j['bytes'] / 1e6:.1f} MB -> full set {j['full_hours']:.2f} h, "
                f"{j['full_gb']:.1f} GB."]
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke test)")
    ap.add_argument("--json", type=Path, help="also write the results here")
    ap.add_argument("--only", choices=["throughput"], help="run one part only")
    args = ap.parse_args()
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    q = args.quick
    args.tiny_scenes = 32 if q else 96
    args.subset_scenes = 40 if q else 200
    args.memory_scenes = 100 if q else 1000
    args.res_scenes = (40, 16, 8, 4) if q else (400, 160, 48, 32)
    args.full_divisor = 1600 if q else 400
    res: dict = {"cores": len(os.sched_getaffinity(0))}
    res["throughput"], res["ray_init_s"] = throughput(args)
    if args.only == "throughput":
        print("\n" + markdown(res))
        return
    res["memory"], res["memory_run"] = memory(args)
    res["per_resolution"], res["joint"] = per_resolution(args)
    text = markdown(res)
    print("\n" + text)
    if args.json:
        args.json.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
