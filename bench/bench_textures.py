"""Procedural texture cost: milliseconds per 256x256 texture, per kind (target: < 50 ms).

    .venv/bin/python bench/bench_textures.py [--repeats 5] [--size 256]

Textures are made on first use in every worker (``TextureBank``), so their cost is start-up
cost. Prints one row per kind: the best and the median of ``--repeats`` fresh seeds, and
whether the best meets the target. The timing lives here, not in the unit tests (a timed
unit test fails whenever the machine is busy); tests/gen/test_textures.py checks correctness.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stillbox_gen.textures import PROC_KINDS, procedural_texture  # noqa: E402

TARGET_MS = 50.0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--size", type=int, default=256)
    a = p.parse_args()
    print(f"| kind | best ms | median ms | best < {TARGET_MS:g} ms |")
    print("|---|---:|---:|---|")
    ok = True
    for kind in PROC_KINDS:
        times = []
        for n in range(a.repeats):
            t0 = time.perf_counter()
            procedural_texture(kind, 100 + n, a.size)
            times.append(1e3 * (time.perf_counter() - t0))
        best = min(times)
        ok &= best < TARGET_MS
        print(f"| {kind} | {best:.1f} | {statistics.median(times):.1f} | "
              f"{'yes' if best < TARGET_MS else 'NO'} |")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
