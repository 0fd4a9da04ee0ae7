"""Attack beds and the checks every bad input must pass (tests/*/test_attack_*.py).

A "bed" (:func:`make_bed`) is a small plane root (4 shards of one 5-frame 64 px scene,
train/val/test = 2/1/1) in ``tmp/ds/64`` plus, OUTSIDE it, the bait a hostile dataset points
at: ``tmp/outside.jpg`` (a valid frame), ``tmp/outside.npy`` (a valid depth map) and
``tmp/escaped/`` (a valid shard). The crafts (:data:`ESCAPES`) make it hostile in one way
each; :func:`one_line`, :func:`run`, :func:`snapshot` check what every bad input must
satisfy: its exit code, ONE line on stderr (no traceback) naming the problem, nothing written
outside the command's output, nothing of the user's deleted.

Import them from :mod:`fixtures` (which re-exports them) or from here.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from synthetic_roots import write_plane_root

# ----------------------------------------------------------------------------- attack beds


@dataclass
class Bed:
    tmp: Path
    root: Path  # tmp/ds/64

    @property
    def meta(self) -> Path:
        return self.root / "0000" / "metadata.json"

    def edit_meta(self, fn, shard: str = "0000") -> None:
        path = self.root / shard / "metadata.json"
        meta = json.loads(path.read_text())
        fn(meta)
        path.write_text(json.dumps(meta))

    def add_to_split(self, name: str, split: str = "train") -> None:
        f = self.root / f"{split}.txt"
        f.write_text(f.read_text() + f"{name}\n")


def make_bed(tmp: Path, frames: int = 5) -> Bed:
    root = write_plane_root(tmp / "ds" / "64", shards=(2, 1, 1), scenes_per_shard=1,
                           frames=frames)
    shutil.copy(root / "0000" / "RGB_0000_00.jpg", tmp / "outside.jpg")
    shutil.copy(root / "0000" / "Depth_0000_00.npy", tmp / "outside.npy")
    shutil.copytree(root / "0000", tmp / "escaped")
    return Bed(tmp, root)


# ----------------------------------------------------------------------------- crafts
# Each makes the bed hostile in one way and returns a string the error must mention.


def imgs_dotdot(b: Bed) -> str:
    b.edit_meta(lambda m: m["scenes"][0]["imgs"].__setitem__(1, "../../../outside.jpg"))
    return "../../../outside.jpg"


def imgs_absolute(b: Bed) -> str:
    b.edit_meta(lambda m: m["scenes"][0]["imgs"].__setitem__(0, str(b.tmp / "outside.jpg")))
    return "absolute"


def depth_dotdot(b: Bed) -> str:
    b.edit_meta(lambda m: m["scenes"][0]["depth"].__setitem__(2, "../../../outside.npy"))
    return "../../../outside.npy"


def depth_absolute(b: Bed) -> str:
    b.edit_meta(lambda m: m["scenes"][0]["depth"].__setitem__(0, str(b.tmp / "outside.npy")))
    return "absolute"


def split_dotdot(b: Bed) -> str:
    b.add_to_split("../../escaped")
    return "../../escaped"


def split_absolute(b: Bed) -> str:
    b.add_to_split(str(b.tmp / "escaped"))
    return "absolute"


def symlinked_frame(b: Bed) -> str:
    f = b.root / "0000" / "RGB_0000_01.jpg"
    f.unlink()
    f.symlink_to(b.tmp / "outside.jpg")
    return "outside"


def symlinked_shard(b: Bed) -> str:
    shutil.rmtree(b.root / "0001")
    (b.root / "0001").symlink_to(b.tmp / "escaped")
    return "outside"


def symlinked_metadata(b: Bed) -> str:
    m = b.root / "0000" / "metadata.json"
    shutil.copy(m, b.tmp / "outside_meta.json")
    m.unlink()
    m.symlink_to(b.tmp / "outside_meta.json")
    return "outside"


ESCAPES = [imgs_dotdot, imgs_absolute, depth_dotdot, depth_absolute, split_dotdot,
           split_absolute, symlinked_frame, symlinked_shard, symlinked_metadata]


# ----------------------------------------------------------------------------- assertions


def snapshot(top: Path, skip: tuple[Path, ...] = ()) -> dict[str, str]:
    """Every path under ``top`` (outside ``skip``) -> a digest of its content / link target."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(top):
        d = Path(dirpath)
        if any(d == s or s in d.parents for s in skip):
            dirnames[:] = []
            continue
        for name in dirnames + filenames:
            p = d / name
            if p in skip:
                continue
            if p.is_symlink():
                out[str(p)] = "-> " + os.readlink(p)
            elif p.is_file():
                out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
            else:
                out[str(p)] = "dir"
    return out


def one_line(err: str, rc: int, want_rc: int, *needles: str) -> str:
    """Assert exit code ``want_rc`` and a single stderr line with every needle; return it."""
    lines = err.strip().splitlines()
    assert rc == want_rc, (rc, err)
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def run(main, argv: list[str], capsys) -> tuple[int, str, str]:
    """Run a CLI's ``main`` in-process; ``(exit code, stdout, stderr)``."""
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def dead_pid() -> int:
    """A process id that no process has right now."""
    pid = 4_000_000
    while Path(f"/proc/{pid}").exists():
        pid -= 1
    return pid


def nan_depths(root: Path, shards: tuple[str, ...], everywhere: bool) -> None:
    """Make ground truth invalid in ``shards``: the first row NaN and one pixel inf, or (with
    ``everywhere``) every pixel NaN."""
    for s in shards:
        for f in sorted((root / s).glob("Depth_*.npy")):
            z = np.load(f)
            if everywhere:
                z[:] = np.nan
            else:
                z[0], z[5, 5] = np.nan, np.inf
            np.save(f, z)
