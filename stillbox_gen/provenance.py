"""What a dataset was made with, recorded in ``dataset.json["environment"]`` and the card.

The byte-identity of a dataset (same config, same files) holds for one renderer, driver and
set of encoders: ``renderer`` is the GL implementation that rendered the shards (backend and
the ``GL_VENDOR`` / ``GL_RENDERER`` / ``GL_VERSION`` strings, which name the Mesa release on
Mesa), ``libraries`` the versions of the packages whose output lands in the files. No host
name, user name or path is recorded.

Workers report their renderer with each shard (``pipeline.ShardResult.renderer``); the run
keeps the latest in ``<out>/.stillbox/renderer.json`` so that a resumed run whose shards were
all rendered before still records it.
"""

from __future__ import annotations

import json
import platform
from importlib import metadata
from pathlib import Path

from .dataset.writer import STATE_DIR, atomic_write_text

RENDERER_FILE = "renderer.json"
# distribution name -> key in dataset.json (the packages that shape the bytes written)
LIBRARIES = {"stillbox": "stillbox", "numpy": "numpy", "pillow": "Pillow",
             "simplejpeg": "simplejpeg", "OpenEXR": "OpenEXR"}


def library_versions() -> dict[str, str | None]:
    """``{"python", "stillbox", "numpy", "Pillow", "simplejpeg", "OpenEXR"}`` -> version
    (None when not installed). ``stillbox`` is the package's own ``__version__`` (a source
    checkout has no installed distribution)."""
    from . import __version__

    out: dict[str, str | None] = {"python": platform.python_version()}
    for dist, key in LIBRARIES.items():
        if key == "stillbox":
            out[key] = __version__
            continue
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[key] = None
    return out


def save_renderer(out: Path, renderer: dict) -> None:
    """Keep the renderer a worker reported (atomically; the latest wins)."""
    atomic_write_text(Path(out) / STATE_DIR / RENDERER_FILE,
                      json.dumps(renderer, sort_keys=True) + "\n")


def load_renderer(out: Path) -> dict | None:
    """The renderer saved by :func:`save_renderer`, else the one an earlier ``dataset.json``
    recorded, else None."""
    for path, pick in ((Path(out) / STATE_DIR / RENDERER_FILE, lambda d: d),
                       (Path(out) / "dataset.json",
                        lambda d: (d.get("environment") or {}).get("renderer"))):
        try:
            found = pick(json.loads(path.read_text()))
        except (OSError, ValueError, AttributeError):
            continue
        if isinstance(found, dict):
            return found
    return None


def environment(out: Path) -> dict:
    """``{"renderer": {...} | None, "libraries": {...}}`` for ``dataset.json``."""
    return {"renderer": load_renderer(out), "libraries": library_versions()}
