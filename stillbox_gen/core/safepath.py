"""The containment rule: every name read from a dataset stays inside the folder it belongs to.

A dataset is untrusted input (downloaded, shared, mounted from elsewhere). Names come from its
files: shard names from the split lists, ``imgs`` / ``depth`` entries from ``metadata.json``,
scene folders from an SfMLearner-layout ``train.txt``. Each name must resolve inside its base
folder (a shard, a resolution root, a dataset folder):

- :func:`check_name` (cheap, no file system access, used while parsing): the name is a
  non-empty string without NUL, not absolute, and ``..`` components do not climb out of the
  base;
- :func:`ensure_inside` (used right before a file is opened, copied or linked): the path with
  every symlink followed must still lie inside the base with its symlinks followed
  (:func:`resolve_inside` does both checks at once). So a symlinked dataset folder works, but
  a symlink *inside* a dataset that points elsewhere (``RGB_0000_00.jpg -> /etc/passwd``) is
  refused like ``../../x``.

Both raise ``error`` (the caller's one-line exception class) with a message naming the file or
field and the base. Writers use :func:`resolve_inside` too, for names they derive from a
dataset (export's scene folders, preview's GIFs).

Stale temporary files: :func:`remove_stale` deletes ``<name>.tmp<PID>`` / ``.partial-<PID>``
style leftovers of killed processes (the PID no longer runs).
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path


def check_name(name: object, what: str, base: str | Path,
               error: type[Exception] = ValueError) -> str:
    """``name`` as a ``str`` if it is a relative name that stays inside ``base`` lexically.

    what: the field it came from, for the message (e.g. ``"…/metadata.json scene 0 imgs[3]"``).
    """
    if not isinstance(name, str) or not name:
        raise error(f"{what}: expected a file name, got {name!r}")
    if "\x00" in name:
        raise error(f"{what}: file name {name!r} contains a NUL character")
    if os.path.isabs(name) or name.startswith(("/", "\\")):
        raise error(f"{what}: absolute name {name!r} refused (names must stay inside {base})")
    norm = os.path.normpath(name)
    if norm == ".." or norm.startswith(".." + os.sep) or norm == ".":
        raise error(f"{what}: name {name!r} leaves {base} (names must stay inside it)")
    return name


def is_inside(path: str | Path, base: str | Path) -> bool:
    """Whether ``path`` lies in ``base`` (or is ``base``) after following every symlink."""
    real, root = os.path.realpath(path), os.path.realpath(base)
    return real == root or real.startswith(root.rstrip(os.sep) + os.sep)


def resolve_inside(base: str | Path, name: object, what: str,
                   error: type[Exception] = ValueError) -> Path:
    """``base / name`` if ``name`` passes :func:`check_name` and the path resolves inside
    ``base`` (symlinks followed); else ``error``."""
    return ensure_inside(Path(base) / check_name(name, what, base, error), base, what, error)


def ensure_inside(path: str | Path, base: str | Path, what: str,
                  error: type[Exception] = ValueError) -> Path:
    """``path`` (built from ``base`` and names already checked with :func:`check_name`) if it
    resolves inside ``base``; else ``error`` naming both."""
    if not is_inside(path, base):
        raise error(f"{what}: {path} resolves to {os.path.realpath(path)}, outside {base} "
                    "(a symlink leaving the dataset is refused)")
    return Path(path)


# ----------------------------------------------------------------------------- leftovers

_PID = re.compile(r"(?:\.tmp-?|\.partial-)(\d+)$")


def pid_alive(pid: int) -> bool:
    """Whether a process with this id runs on this machine (the caller's own pid counts)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, belongs to someone else
        return True
    return True


def remove_stale(folder: str | Path, pattern: str) -> list[Path]:
    """Delete the entries of ``folder`` matching the glob ``pattern`` whose name ends in a
    ``.tmp<PID>`` / ``.tmp-<PID>`` / ``.partial-<PID>`` of a process that no longer runs.
    Symlinks are unlinked, never followed. Returns what was removed."""
    removed = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    for p in folder.glob(pattern):
        m = _PID.search(p.name)
        if m is None or pid_alive(int(m.group(1))):
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        removed.append(p)
    return removed
