"""Portable runs: the paths a run config names (``data.root``, ``init``) are saved absolute
AND relative to the run folder, and found again from either.

``RUN/config.json`` is the :class:`~trainer.config.RunConfig` JSON with ``data.root`` and
``init`` made absolute, plus ``"relative_paths": {"data.root": "../../data/64", "init": ...}``
(relative to the folder holding the file). Reading it (``fit --resume``, ``fit --config
RUN/config.json``) takes, for each path, the first that exists of: the relative one resolved
against the file's folder (the run and its data moved or copied together), the absolute one
(the run moved alone), the value as it stands (relative to the current folder: a config
written by hand). So a run works from any current folder and after ``mv`` of the run and its
data together. A ``stream:PRESET`` data spec is no path and is left as it is.

``infer.json`` records its checkpoint and images folder the same way
(:func:`both_ways`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

RELATIVE = "relative_paths"
FIELDS = (("data", "root"), (None, "init"))  # (section or None = top level, key)


def _key(section: str | None, key: str) -> str:
    return f"{section}.{key}" if section else key


def _get(d: dict, section: str | None, key: str):
    holder = d.get(section) if section else d
    return holder.get(key) if isinstance(holder, dict) else None


def _set(d: dict, section: str | None, key: str, value) -> None:
    holder = d[section] if section else d
    holder[key] = value


def _is_path(section: str | None, key: str, value) -> bool:
    if not isinstance(value, str) or not value:
        return False
    if (section, key) == ("data", "root"):
        from .data.streaming import resolve_data_arg

        return resolve_data_arg(value) is None  # "stream:PRESET" is no path
    return True


def both_ways(path: str | os.PathLike, base: Path) -> tuple[str, str]:
    """``(absolute, relative to base)`` of ``path`` (as seen from the current folder);
    symlinks are kept as they are (``os.path.abspath``, not ``resolve``)."""
    absolute = os.path.abspath(path)
    return absolute, os.path.relpath(absolute, os.path.abspath(base))


def portable_dict(config: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """``RunConfig.to_dict()`` with its paths absolute, plus :data:`RELATIVE`."""
    d = json.loads(json.dumps(config))  # a deep copy of plain JSON
    rel: dict[str, str] = {}
    for section, key in FIELDS:
        value = _get(d, section, key)
        if _is_path(section, key, value):
            absolute, rel[_key(section, key)] = both_ways(value, run_dir)
            _set(d, section, key, absolute)
    d[RELATIVE] = rel
    return d


def run_config_json(cfg, run_dir: Path) -> str:
    """What ``RUN/config.json`` holds for ``cfg`` (a RunConfig) in ``run_dir``."""
    return json.dumps(portable_dict(cfg.to_dict(), run_dir), indent=2, sort_keys=True) + "\n"


def write_run_config(cfg, run_dir: Path) -> None:
    (Path(run_dir) / "config.json").write_text(run_config_json(cfg, run_dir))


def resolve_saved(data: dict[str, Any], base: Path) -> dict[str, Any]:
    """A saved run config (``base``: the folder of its file) with each path replaced by the
    first candidate that exists (module docstring) and :data:`RELATIVE` dropped. When none
    exists the absolute one is kept, so the one-line error names where the data was."""
    if not isinstance(data, dict):
        return data
    d = dict(data)
    rel = d.pop(RELATIVE, None)
    rel = rel if isinstance(rel, dict) else {}
    for section, key in FIELDS:
        value = _get(d, section, key)
        if not _is_path(section, key, value):
            continue
        candidates = []
        r = rel.get(_key(section, key))
        if isinstance(r, str) and r:
            candidates.append(os.path.normpath(os.path.join(os.path.abspath(base), r)))
        candidates.append(value)
        found = next((c for c in candidates if os.path.exists(c)), value)
        if section:
            d[section] = {**d[section], key: found}
        else:
            d[key] = found
    return d
