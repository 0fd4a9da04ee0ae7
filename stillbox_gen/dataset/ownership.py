"""What a generation run wrote, can prove it wrote, and may therefore delete or replace.

``generate --overwrite`` deletes only these, everything else is the user's:

- ``<out>/dataset.json`` when it is our index (a JSON object with ``"format": "stillbox"``),
  ``<out>/README.md`` when it is our dataset card (its title, after the YAML header, is
  ``# stillbox dataset``);
- ``<out>/.stillbox/`` (run state: config, lock, staging), when it is a real folder;
- in each resolution root ``<out>/<res>/`` (the config's resolutions and those of the run being
  replaced): the split lists ``{train,val,test}.txt`` (regular files), temp files of atomic
  writes (``.<name>.tmp-<pid>``) and our shards: a real folder (not a symlink) whose
  ``metadata.json`` we wrote (``args.generator == "stillbox"``) and that holds nothing but
  that file and the files it lists. The root folder itself goes once empty;
- ``<out>/preview/`` (what ``stillbox-gen preview`` writes by default, describing the data being
  replaced): its ``contact_sheet.png`` and ``scene_*.gif`` when they are regular files with a
  PNG / GIF signature; anything else in it is the user's and kept, and the folder goes once
  empty. A ``preview`` that is a symlink or a file is left alone (it is not in the way).

Anything else in the way (a foreign file or folder in a resolution root, a ``dataset.json``
or ``.stillbox`` that is not ours, a symlink where a folder of ours belongs) makes the run refuse
before anything is deleted (:func:`overwrite_plan`). A resumed run (no ``--overwrite``) replaces
only incomplete shards, so a folder without ``metadata.json`` in a resolution root is never
ours (shards are published by an atomic rename) and is refused too (:func:`resume_problem`).
Nothing here follows a symlink when deleting.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

from .card_parts import CARD_FILE, CARD_TITLE, strip_header
from .index import DATASET_FILE, METADATA_FILE, SPLITS
from .writer import STATE_DIR

PREVIEW_DIR = "preview"  # stillbox-gen preview's default output folder
_PREVIEW_FILES = {".png": b"\x89PNG\r\n\x1a\n", ".gif": b"GIF8"}
_PREVIEW_NAME = re.compile(r"^(contact_sheet\.png|scene_[A-Za-z0-9_-]+\.gif)$")

_TEMP = re.compile(r"^\..+\.tmp-\d+$")
_SPLIT_FILES = {f"{s}.txt" for s in SPLITS}


def _json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None


def is_our_index(path: Path) -> bool:
    info = _json(path) if path.is_file() and not path.is_symlink() else None
    return isinstance(info, dict) and info.get("format") == "stillbox"


def is_our_card(path: Path) -> bool:
    """A card stillbox wrote: its first line after the optional ``---`` YAML header is
    :data:`CARD_TITLE` (cards before the header had it as their first line)."""
    try:
        if path.is_symlink() or path.stat().st_size > 64 << 20:
            return False
        text = path.read_text(encoding="utf-8")
    except (OSError, ValueError):
        return False
    return strip_header(text).split("\n", 1)[0] == CARD_TITLE


def is_our_shard(d: Path) -> bool:
    """See the module docstring: our metadata.json, and no file it does not list."""
    if d.is_symlink() or not d.is_dir():
        return False
    meta = _json(d / METADATA_FILE)
    if not (isinstance(meta, dict) and isinstance(meta.get("args"), dict)
            and meta["args"].get("generator") == "stillbox"
            and isinstance(meta.get("scenes"), list)):
        return False
    listed = {METADATA_FILE}
    for e in meta["scenes"]:
        if not isinstance(e, dict):
            return False
        for key in ("imgs", "depth"):
            names = e.get(key)
            if isinstance(names, list):
                listed.update(n for n in names if isinstance(n, str))
    return all(p.name in listed and p.is_file() and not p.is_symlink() for p in d.iterdir())


def is_our_preview_file(p: Path) -> bool:
    """A preview image stillbox wrote: its name, a regular file, the format's signature."""
    if p.is_symlink() or not p.is_file() or not _PREVIEW_NAME.match(p.name):
        return False
    magic = _PREVIEW_FILES[p.suffix]
    try:
        with open(p, "rb") as f:
            return f.read(len(magic)) == magic
    except OSError:
        return False


def _ours_in_root(p: Path) -> bool:
    if p.is_symlink():
        return False
    if p.is_file():
        return p.name in _SPLIT_FILES or bool(_TEMP.match(p.name))
    return is_our_shard(p)


def previous_resolutions(out: Path) -> list[int]:
    """Resolutions of the run being replaced (its dataset.json / saved config), if readable."""
    found: list[int] = []
    info = _json(out / DATASET_FILE)
    if isinstance(info, dict) and isinstance(info.get("resolutions"), list):
        found += [r for r in info["resolutions"] if isinstance(r, int)]
    cfg = _json(out / STATE_DIR / "config.json")
    if isinstance(cfg, dict) and isinstance(cfg.get("render"), dict):
        res = cfg["render"].get("resolutions")
        found += [r for r in res if isinstance(r, int)] if isinstance(res, list) else []
    return [r for r in found if not isinstance(r, bool) and r > 0]


def overwrite_plan(out: Path, resolutions) -> tuple[list[tuple[Path, str]], str | None]:
    """``(what --overwrite deletes, None)``, or ``([], why)`` naming the first foreign entry
    in the way (then nothing may be deleted). Entries are ``(path, how)``, ``how`` one of
    ``"file"``, ``"tree"`` (one of our shards), ``"state"`` (``.stillbox``: all but the lock),
    ``"root"`` (an emptied resolution root: removed only if empty)."""
    out = Path(out)
    doomed: list[tuple[Path, str]] = []
    index = out / DATASET_FILE
    if index.exists() or index.is_symlink():
        if not is_our_index(index):
            return [], f"{index} was not written by stillbox-gen"
        doomed.append((index, "file"))
    card = out / CARD_FILE
    if card.exists() or card.is_symlink():
        if not is_our_card(card):
            return [], f"{card} is not the dataset card stillbox-gen writes"
        doomed.append((card, "file"))
    state = out / STATE_DIR
    if state.exists() or state.is_symlink():
        if state.is_symlink() or not state.is_dir():
            return [], f"{state} is not a stillbox run-state folder"
        doomed.append((state, "state"))
    for r in sorted({int(r) for r in resolutions} | set(previous_resolutions(out))):
        root = out / str(r)
        if not (root.exists() or root.is_symlink()):
            continue
        if root.is_symlink() or not root.is_dir():
            return [], f"{root} is not a resolution root written by stillbox-gen"
        for p in sorted(root.iterdir()):
            if not _ours_in_root(p):
                return [], f"{p} was not written by stillbox-gen"
            doomed.append((p, "file" if p.is_file() else "tree"))
        doomed.append((root, "root"))
    preview = out / PREVIEW_DIR
    if preview.is_dir() and not preview.is_symlink():
        doomed += [(p, "file") for p in sorted(preview.iterdir()) if is_our_preview_file(p)]
        doomed.append((preview, "root"))
    return doomed, None


def resume_problem(out: Path, resolutions) -> str | None:
    """Why a resumed run in ``out`` would replace something that is not ours, else None."""
    out = Path(out)
    index = out / DATASET_FILE
    if (index.exists() or index.is_symlink()) and not is_our_index(index):
        return f"{index} was not written by stillbox-gen"
    card = out / CARD_FILE
    if (card.exists() or card.is_symlink()) and not is_our_card(card):
        return f"{card} is not the dataset card stillbox-gen writes (it would be replaced)"
    for r in resolutions:
        root = out / str(r)
        if root.is_symlink() or (root.exists() and not root.is_dir()):
            return f"{root} is not a resolution root written by stillbox-gen"
        if not root.is_dir():
            continue
        for p in sorted(root.iterdir()):
            if p.is_symlink() or (p.is_dir() and not (p / METADATA_FILE).is_file()):
                return f"{p} was not written by stillbox-gen (no {METADATA_FILE})"
            if p.name in _SPLIT_FILES and not p.is_file():
                return f"{p} is in the way of the split list"
    return None


def delete(doomed: list[tuple[Path, str]], lock: Path) -> None:
    """Carry out an :func:`overwrite_plan` (``lock``: the held lock file, kept)."""
    for p, how in doomed:
        if how == "state":
            for q in p.iterdir():
                if q != lock:
                    _remove(q)
        elif how == "root":
            try:
                p.rmdir()
            except OSError:  # something appeared meanwhile: it is not ours, keep it
                pass
        else:
            _remove(p)


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)
    else:
        p.unlink(missing_ok=True)
