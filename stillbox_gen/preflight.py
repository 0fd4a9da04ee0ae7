"""The checks a generation run makes before it writes anything (:func:`preflight`), and the
run's one-line error (:class:`RunError`).

Everything that can fail on bad input runs here, in this order: the config, the output
folder (writable, not a file), foreign files in the way (:mod:`dataset.ownership`), a saved
run with another config, the free space (a lower bound: depth files only, O(1) in the scene
count), and the first :data:`PREFLIGHT_SCENES` scenes (impossible constraints show there).
The plan itself is never listed (:func:`pipeline.plan_counts`), so the scene count has no
limit here but the free space.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterable
from pathlib import Path

from .core.config import GeneratorConfig
from .dataset import ownership
from .dataset.writer import STATE_DIR, existing_ancestor, output_dir_problem
from .pipeline import build_scene, complete_shards, scene_counts, shard_scene_count

PREFLIGHT_SCENES = 4


class RunError(RuntimeError):
    """A run cannot start (bad output directory, config mismatch). One-line message."""


def preflight(cfg: GeneratorConfig, out: Path, bank, overwrite: bool,
              space_check: bool = True) -> None:
    """Raise RunError/ConfigError/SceneError before anything is written."""
    cfg.validate()
    out = Path(out)
    problem = output_dir_problem(out)
    if problem:
        raise RunError(problem)
    saved = out / STATE_DIR / "config.json"
    if overwrite:
        _, foreign = ownership.overwrite_plan(out, cfg.render.resolutions)
    else:
        foreign = ownership.resume_problem(out, cfg.render.resolutions)
    if foreign:
        raise RunError(f"{foreign}: move it away or choose another --out (stillbox-gen never "
                       "deletes or replaces files it did not write)")
    if saved.is_file() and not overwrite:
        try:
            previous = json.loads(saved.read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError) as e:
            raise RunError(f"{saved} is unreadable ({type(e).__name__}), so {out} cannot be "
                           "resumed; pass --overwrite to replace that run") from None
        if previous != json.loads(cfg.to_json()):
            diff = _first_difference(previous, json.loads(cfg.to_json()))
            raise RunError(
                f"{out} holds a dataset generated with a different config ({diff}); "
                "use another --out or pass --overwrite"
            )
    elif out.is_dir() and any(out.iterdir()) and not saved.is_file() and not overwrite:
        raise RunError(f"output directory {out} is not empty and holds no stillbox run; "
                       "pass --overwrite")
    if space_check:
        need = remaining_bytes(cfg, out, fresh=overwrite or not saved.is_file())
        ancestor = existing_ancestor(out)
        free = shutil.disk_usage(ancestor).free
        if need > free:
            raise RunError(f"not enough space in {ancestor}: the run needs at least "
                           f"{_size(need)} (depth files alone), {_size(free)} free; "
                           "free space, choose another --out or pass --no-space-check")
    # Impossible scene constraints show up on the first scenes: fail before writing anything.
    for i in range(min(PREFLIGHT_SCENES, cfg.num_scenes)):
        build_scene(cfg, i, bank)


def min_bytes_needed(cfg: GeneratorConfig, todo: Iterable[tuple[int, tuple[int, ...]]]) -> int:
    """A LOWER bound on the bytes ``todo`` will write: depth files only (npy exactly; EXR at
    1/8 of raw float32, a conservative compression ratio)."""
    n = cfg.trajectory.num_frames
    total = 0
    for shard, res in todo:
        for r in res:
            total += shard_scene_count(cfg, shard, r) * n * _depth_bytes(cfg, r)
    return total


def _depth_bytes(cfg: GeneratorConfig, r: int) -> int:
    return 4 * r * r + 128 if cfg.output.depth_format == "npy" else r * r // 2


def remaining_bytes(cfg: GeneratorConfig, out: Path, fresh: bool) -> int:
    """:func:`min_bytes_needed` of what is left to generate, without listing the shards: O(1)
    in the scene count for a fresh run, O(shards on disk) for a resumed one."""
    n = cfg.trajectory.num_frames
    total = sum(c * n * _depth_bytes(cfg, r) for r, c in scene_counts(cfg).items())
    for r in () if fresh else cfg.render.resolutions:
        total -= sum(shard_scene_count(cfg, s, r) for s in complete_shards(cfg, out, r)) \
            * n * _depth_bytes(cfg, r)
    return total


def _size(n: int) -> str:
    """Bytes as a short human figure: 1.23 GB, 45.6 MB, 789 kB, 12 B."""
    for unit, f in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= f:
            return f"{n / f:.3g} {unit}" if n < 100 * f else f"{n / f:.0f} {unit}"
    return f"{n} B"


def _first_difference(a, b, prefix: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                return _first_difference(a.get(k), b.get(k), f"{prefix}{k}.")
    return f"{prefix.rstrip('.')}: {a!r} then, {b!r} now"
