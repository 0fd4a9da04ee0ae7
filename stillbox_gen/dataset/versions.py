"""Format versions of a dataset: which one a run writes, which ones the reader accepts.

The history is in ``stillbox_gen/__init__.py`` and docs/format.md ("Format versions").
Re-exported by :mod:`index`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .decode import DatasetError


def format_version_of(config: dict) -> int:
    """The format a run of ``config`` (``GeneratorConfig.to_dict()``) writes: format 4 without
    extra outputs (its files exactly), 5 with them (docs/format.md, "Format versions")."""
    from .. import EXTRAS_FORMAT_VERSION, FORMAT_VERSION

    return EXTRAS_FORMAT_VERSION if config.get("output", {}).get("outputs") else FORMAT_VERSION


def check_format(info: Any, path: Path) -> int:
    """The ``format_version`` of a ``dataset.json`` we can read, else DatasetError (one line:
    a newer version asks for a newer stillbox)."""
    from .. import READABLE_FORMAT_VERSIONS

    version = info.get("format_version") if isinstance(info, dict) else None
    if not isinstance(info, dict) or info.get("format") != "stillbox":
        raise DatasetError(f"{path} is not a stillbox dataset.json (no \"format\": \"stillbox\")")
    if isinstance(version, bool) or not isinstance(version, int):
        raise DatasetError(f"{path}: format_version must be an integer, got {version!r}")
    if version not in READABLE_FORMAT_VERSIONS:
        newer = version > max(READABLE_FORMAT_VERSIONS)
        raise DatasetError(
            f"{path}: format_version {version} is "
            + ("newer than this stillbox reads" if newer else "not a known version")
            + f" (reads {', '.join(map(str, READABLE_FORMAT_VERSIONS))})"
            + ("; upgrade stillbox" if newer else ""))
    return version
