"""What a well-formed ``metadata.json`` / ``dataset.json`` holds: types, shapes, finiteness,
safe file names. One place for the rules; the reader (:mod:`index`) raises the first problem as
a one-line ``DatasetError``, ``verify`` reports every problem.

Checked, per shard ``metadata.json`` (docs/format.md, "Rules the original loaders impose"):

- the file is a JSON object; ``args`` an object; ``args.fov`` a finite number in (0, 180)
  degrees; ``args.resolution`` two integers ``[W, H]`` in [1, 65536] (both required by
  ``verify``, optional for the reader, which opens the original Still Box: fov defaults to 90,
  the resolution to the first image's); ``scenes`` a list;
- per scene: an object; ``imgs`` a non-empty list of file names, ``depth`` as many names
  ending in ``.npy`` / ``.exr``, every name relative and inside the shard
  (:func:`stillbox_gen.core.safepath.check_name`); ``speed`` 3 finite numbers (m/s);
  ``time_step`` a finite number > 0 (s); ``length`` (optional) an integer; ``orientation``
  (optional) ``[]`` or one ``[w, x, y, z]`` of finite numbers per frame; ``angular_velocity``
  (optional) 3 finite numbers; ``poses`` (optional) ``(N, 4, 4)`` finite; ``intrinsics``
  (optional) ``(3, 3)`` finite; ``scene_index`` / ``seed`` (optional) integers or null;
  ``scene`` (optional) an object or null; ``flow`` / ``normals`` / ``instances`` (optional,
  :mod:`extras`) lists of ``length - 1`` / ``length`` / ``length`` safe names with the
  output's suffix. Booleans are never numbers.

``dataset.json``: a JSON object; ``resolutions`` a non-empty list of distinct integers in
[1, 65536]; ``counts`` (optional) ``{res: {scenes, shards, frames: int, ...}}``; ``splits``
(optional) ``{res: {split: [names]}}``; ``config`` (optional) an object.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..core.safepath import check_name
from .extras import entry_problems

DEPTH_SUFFIXES = (".npy", ".exr")
COUNT_KEYS = ("scenes", "shards", "frames")  # what verify compares; other count keys are free
MAX_SIZE = 65536


def short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters (messages stay one short line)."""
    r = repr(value)
    return r if len(r) <= limit else r[: limit - 3] + "..."


def is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def is_number(v: Any) -> bool:
    """A finite int or float (not a bool)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:  # an int too large for a float
        return False


def array_problem(value: Any, shape: tuple[int, ...], field: str) -> str | None:
    """None if ``value`` is a (nested) list of finite numbers of ``shape``, else the problem."""
    try:
        a = np.asarray(value)
    except (ValueError, TypeError, OverflowError):  # ragged nesting
        return f"{field} must be numbers of shape {shape}, got a ragged list"
    if a.dtype.kind not in "iuf":
        return f"{field} must be numbers of shape {shape}, got {short(value)}"
    if a.shape != shape:
        return f"{field} must have shape {shape}, got {a.shape}"
    if not np.all(np.isfinite(a)):
        return f"{field} holds non-finite values"
    return None


def metadata_problems(meta: Any, label: str, *, strict: bool) -> list[str]:
    """Problems of a shard's ``metadata.json`` content outside its scenes (``strict``: ``args``
    must have ``fov`` and ``resolution``, as ``verify`` requires). ``label`` names the file."""
    if not isinstance(meta, dict):
        return [f"{label}: must hold a JSON object, got {short(meta)}"]
    out = []
    args = meta.get("args", {} if not strict else None)
    if not isinstance(args, dict):
        out.append(f"{label}: args must be an object, got {short(args)}")
        args = {}
    if "fov" in args or strict:
        fov = args.get("fov")
        if not (is_number(fov) and 0 < fov < 180):
            out.append(f"{label}: args.fov must be a number of degrees in (0, 180), "
                       f"got {short(fov)}")
    if "resolution" in args or strict:
        res = args.get("resolution")
        if not (isinstance(res, list) and len(res) == 2
                and all(is_int(x) and 1 <= x <= MAX_SIZE for x in res)):
            out.append(f"{label}: args.resolution must be [W, H] integers, got {short(res)}")
    if not isinstance(meta.get("scenes"), list):
        out.append(f"{label}: scenes must be a list, got {short(meta.get('scenes'))}")
    return out


def scene_problems(e: Any, label: str, shard_dir: str) -> list[str]:
    """Problems of one ``metadata.json["scenes"]`` entry (see the module docstring).
    ``label`` names the entry (``<file> scene <pos>``); ``shard_dir`` is where its names live."""
    if not isinstance(e, dict):
        return [f"{label}: must be an object, got {short(e)}"]
    out: list[str] = []
    n = None
    for key in ("imgs", "depth"):
        names = e.get(key)
        if not isinstance(names, list) or not names:
            out.append(f"{label}: {key} must be a non-empty list of file names, "
                       f"got {short(names)}")
            continue
        for k, name in enumerate(names):
            try:
                check_name(name, f"{label} {key}[{k}]", shard_dir)
            except ValueError as err:
                out.append(str(err))
                break
            if key == "depth" and not name.endswith(DEPTH_SUFFIXES):
                out.append(f"{label} depth[{k}]: {name!r} is not a .npy or .exr file")
                break
        n = len(names) if n is None else n
        if len(names) != n:
            out.append(f"{label}: {len(e['imgs'])} imgs but {len(names)} depth files")
    if "length" in e and not is_int(e["length"]):
        out.append(f"{label}: length must be an integer, got {short(e['length'])}")
    for key, shape in (("speed", (3,)), ("angular_velocity", (3,)), ("poses", (n, 4, 4)),
                       ("intrinsics", (3, 3))):
        if key in e or key == "speed":
            if None in shape:
                continue  # no frame count to check the poses against
            why = array_problem(e.get(key), shape, key)
            if why:
                out.append(f"{label}: {why}")
    if not (is_number(e.get("time_step")) and e["time_step"] > 0):
        out.append(f"{label}: time_step must be a number of seconds > 0, "
                   f"got {short(e.get('time_step'))}")
    q = e.get("orientation", [])
    if q != [] and n is not None:
        why = array_problem(q, (n, 4), "orientation")
        if why is None and not np.all(np.linalg.norm(np.asarray(q, dtype=float), axis=1) > 0):
            why = "orientation holds a zero quaternion"
        if why:
            out.append(f"{label}: {why} ([] or one [w, x, y, z] per frame)")
    for key in ("scene_index", "seed"):
        if e.get(key) is not None and not is_int(e[key]):
            out.append(f"{label}: {key} must be an integer, got {short(e[key])}")
    if e.get("scene") is not None and not isinstance(e["scene"], dict):
        out.append(f"{label}: scene must be an object, got {short(e['scene'])}")
    return out + entry_problems(e, label, shard_dir, n)


def dataset_info_problems(info: Any, label: str) -> list[str]:
    """Problems of a ``dataset.json`` content (see the module docstring)."""
    if not isinstance(info, dict):
        return [f"{label}: must hold a JSON object, got {short(info)}"]
    out = []
    res = info.get("resolutions")
    if not (isinstance(res, list) and res and all(is_int(r) and 1 <= r <= MAX_SIZE for r in res)
            and len(set(res)) == len(res)):
        out.append(f"{label}: resolutions must be a list of distinct integers, got {short(res)}")
    counts = info.get("counts", {})
    if not (isinstance(counts, dict) and all(
            isinstance(c, dict) and all(is_int(c[k]) for k in COUNT_KEYS if k in c)
            for c in counts.values())):
        out.append(f"{label}: counts must map resolutions to integer counts, got {short(counts)}")
    splits = info.get("splits", {})
    if not (isinstance(splits, dict) and all(
            isinstance(s, dict) and all(isinstance(v, list) and all(isinstance(x, str) for x in v)
                                        for v in s.values()) for s in splits.values())):
        out.append(f"{label}: splits must map resolutions to lists of names, got {short(splits)}")
    if not isinstance(info.get("config", {}), dict):
        out.append(f"{label}: config must be an object, got {short(info.get('config'))}")
    return out
