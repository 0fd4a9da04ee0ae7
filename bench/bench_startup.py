"""CPU time a generating process spends before its first frame, and a one-scene CLI run's CPU.

Run on demand (not a test)::

    .venv/bin/python bench/bench_startup.py --repeat 5
    .venv/bin/python bench/bench_startup.py --compare /tmp/old_checkout   # before / after

Each measurement is a fresh Python process (``sys.executable``), so it includes interpreter
start-up, every import, the texture bank, the GL context and the first scene's meshes:

- ``interpreter + import numpy``: the floor every generating process pays before any project
  code (``python -c "import numpy"``).
- ``worker first frame``: what a pool worker does on its first task (``executors._worker_state``,
  then one frame of scene 0 at 64 px); the child reports ``time.process_time()`` (all its
  threads) right after the frame.
- ``one-scene CLI run``: ``stillbox-gen generate --preset stillbox --scenes 1`` (10 frames,
  64 px, everything written) into a fresh folder; the child's user + system CPU from
  ``resource``.

Cold = an empty texel / mipmap cache (the first process on a machine), warm = the cache a
previous process left (``STILLBOX_CACHE`` points every child at a folder of this run, so the
user's own cache is neither used nor touched). Byte code is compiled once beforehand
(``compileall``), as an installed package has it: with ``PYTHONDONTWRITEBYTECODE=1`` an editable
checkout would otherwise recompile the project's modules in every process (~0.17 s here).

Scenes: the ``stillbox`` preset (the calibrated scene model, lit). With ``--compare DIR`` the
same measurements run with ``PYTHONPATH=DIR`` (another checkout of the project, e.g. ``git
worktree add`` / ``git archive`` of an older commit), interleaved with this tree's, and the
table gives both and their ratio. Medians of ``--repeat`` runs; the machine's load shows as
spread, so compare ratios from one run of this script.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_FIRST_FRAME = textwrap.dedent("""
    import sys, time
    from stillbox_gen.executors import ShardJob, _worker_state
    from stillbox_gen.world.geometry import intrinsics_from_fov
    from stillbox_gen.world.meshes import scene_meshes
    from stillbox_gen.pipeline import build_scene
    from stillbox_gen.core.presets import preset_config
    cfg = preset_config("stillbox").override({"output.split_fractions": (1.0, 0.0, 0.0)})
    cfg, bank, renderer = _worker_state(ShardJob(cfg.to_json(), sys.argv[1]), None)
    spec = build_scene(cfg, 0, bank)
    K = intrinsics_from_fov(64, 64, cfg.render.hfov_deg)
    rgb, depth = renderer.render(scene_meshes(spec.scene), spec.motion.poses()[0], K, 64, 64)
    assert rgb.std() > 1
    print(time.process_time())
""")


def _env(pythonpath: str | None, cache: Path | None = None) -> dict[str, str]:
    env = dict(os.environ)
    if cache is not None:
        env["STILLBOX_CACHE"] = str(cache)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath + os.pathsep + env.get("PYTHONPATH", "")
    return env


def first_frame_cpu(out: Path, pythonpath: str | None, cache: Path) -> float:
    res = subprocess.run([sys.executable, "-c", _FIRST_FRAME, str(out)], capture_output=True,
                         text=True, env=_env(pythonpath, cache), cwd=pythonpath or ROOT,
                         check=True)
    return float(res.stdout.strip().splitlines()[-1])


def _child_cpu(cmd: list[str], pythonpath: str | None, cache: Path | None = None) -> float:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(cmd, capture_output=True, env=_env(pythonpath, cache), cwd=pythonpath or ROOT,
                   check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def cli_run_cpu(out: Path, pythonpath: str | None, cache: Path) -> float:
    return _child_cpu([sys.executable, "-m", "stillbox_gen", "generate", "--preset", "stillbox",
                       "--scenes", "1", "--set", "output.split_fractions=1,0,0", "--out",
                       str(out), "--quiet"], pythonpath, cache)


def numpy_floor_cpu(pythonpath: str | None) -> float:
    return _child_cpu([sys.executable, "-c", "import numpy"], pythonpath)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--compare", metavar="DIR", help="another checkout to measure alongside")
    args = ap.parse_args(argv)
    trees = {"this tree": None}
    if args.compare:
        trees = {"compared": str(Path(args.compare).resolve()), "this tree": None}
    rows: dict[tuple[str, str], list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for path in trees.values():  # byte code, as an installed package has it
            subprocess.run([sys.executable, "-m", "compileall", "-q",
                            str(Path(path or ROOT) / "stillbox_gen")], check=True)
        for i in range(args.repeat):
            for name, path in trees.items():  # interleaved: same load for both trees
                d = tmp / f"{i}-{name.replace(' ', '_')}"
                got = {
                    "interpreter + import numpy": numpy_floor_cpu(path),
                    "worker first frame, cold cache": first_frame_cpu(d / "w", path, d / "c1"),
                    "worker first frame, warm cache": first_frame_cpu(d / "w", path, d / "c1"),
                    "one-scene CLI run, cold cache": cli_run_cpu(d / "a", path, d / "c2"),
                    "one-scene CLI run, warm cache": cli_run_cpu(d / "b", path, d / "c2"),
                }  # in this order: the warm ones read what the cold ones wrote
                for what, v in got.items():
                    rows.setdefault((what, name), []).append(v)
                shutil.rmtree(d)
    print(f"\nCPU seconds (median of {args.repeat}; spread = min..max), stillbox preset, 64 px, "
          f"LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', 'unset')}\n")
    names = list(trees)
    head = " | ".join(names) + (" | this / compared" if len(names) == 2 else "")
    print(f"| measurement | {head} |")
    print("|---|" + "---:|" * (len(names) + (len(names) == 2)))
    for what in dict.fromkeys(k[0] for k in rows):
        cells, med = [], {}
        for n in names:
            v = rows[(what, n)]
            med[n] = statistics.median(v)
            cells.append(f"{med[n]:.2f} ({min(v):.2f}..{max(v):.2f})")
        if len(names) == 2:
            cells.append(f"{med['this tree'] / med['compared']:.2f}")
        print(f"| {what} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
