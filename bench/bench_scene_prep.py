"""CPU cost of preparing scenes, per item: procedural textures (target < 50 ms per 256x256
texture), scene sampling and meshing (target < 100 ms per scene; ~3.5 ms each for a
``stillbox`` scene on a busy core).

    .venv/bin/python bench/bench_scene_prep.py [--repeats 5] [--size 256] [--scenes 20]

Textures are made on first use in every worker (``TextureBank``), so their cost is start-up
cost; sampling and meshing are paid once per scene. Prints one row per item: best and median
of ``--repeats`` runs, and whether the best meets the target. The timings live here, not in
the unit tests (a timed unit test fails whenever the machine is busy); tests/gen/test_textures.py
and tests/gen/test_meshes.py check correctness.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stillbox_gen.core.config import GeneratorConfig  # noqa: E402
from stillbox_gen.pipeline import build_scene  # noqa: E402
from stillbox_gen.world.meshes import scene_meshes  # noqa: E402
from stillbox_gen.world.textures import PROC_KINDS, TextureBank, procedural_texture  # noqa: E402


def _times(fn, repeats: int, clock=time.perf_counter) -> list[float]:
    out = []
    for n in range(repeats):
        t0 = clock()
        fn(n)
        out.append(1e3 * (clock() - t0))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--scenes", type=int, default=20)
    a = p.parse_args()
    cfg = GeneratorConfig(num_scenes=max(a.scenes, 10)).validate()
    bank = TextureBank.bundled()
    specs = [build_scene(cfg, i, bank) for i in range(a.scenes)]
    rows = [(f"texture {kind} {a.size}^2", 50.0,
             _times(lambda n, k=kind: procedural_texture(k, 100 + n, a.size), a.repeats))
            for kind in PROC_KINDS]
    rows.append(("sample one scene", 100.0,
                 _times(lambda n: build_scene(cfg, 1000 + n, bank), a.repeats)))
    rows.append(("mesh one scene", 100.0,
                 _times(lambda n: scene_meshes(specs[n % len(specs)].scene), a.repeats)))
    # Per scene over --scenes scenes, process CPU time (robust to other processes), as the
    # pipeline pays it: sampling includes the motion's poses and quaternions (metadata).
    k = len(specs)

    def sample_all(n: int) -> None:
        for i in range(k):
            spec = build_scene(cfg, 2000 + n * k + i, bank)  # fresh scenes: nothing cached
            spec.motion.poses(), spec.motion.quaternions()

    rows.append((f"sample + poses, per scene of {k} (CPU)", 100.0,
                 [t / k for t in _times(sample_all, a.repeats, time.process_time)]))
    rows.append((f"mesh, per scene of {k} (CPU)", 100.0,
                 [t / k for t in _times(lambda n: [scene_meshes(sp.scene) for sp in specs],
                                        a.repeats, time.process_time)]))
    print("| item | best ms | median ms | target ms | met |")
    print("|---|---:|---:|---:|---|")
    ok = True
    for name, target, t in rows:
        ok &= min(t) < target
        print(f"| {name} | {min(t):.1f} | {statistics.median(t):.1f} | {target:g} | "
              f"{'yes' if min(t) < target else 'NO'} |")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
