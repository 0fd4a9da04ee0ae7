"""``stillbox-gen export``: our data in other codebases' layouts. Format ``sfmlearner``::

    <dst>/
      train.txt  val.txt  test.txt   # scene folder names, one per line, EVERY line "\\n"-ended
                                     # (test.txt only when the dataset has a test split)
      <shard>_<pos>/                 # one folder per scene, e.g. 0003_0012
        000000.jpg 000001.jpg ...    # the frames, bytes copied unchanged (.png if stored so)
        000000.npy ...               # depth of the same-name frame: (H, W) float32 z-depth, m
        cam.txt                      # K, 3 rows of 3 numbers, for the images as stored
        poses.txt                    # one line per frame: 12 numbers, row-major 3x4 [R | t]
                                     #   of T_world_cam (camera -> world), world = the camera
                                     #   frame of frame 0 (line 1 is [I | 0])
        orientation.txt              # one line per frame: "w x y z" quaternion of R_world_cam
                                     #   (for orientation-supervised training, as from an IMU)

This is the layout of SfMLearner-style sequence folders (SfmLearner-Pytorch's
``SequenceFolder`` reads ``cam.txt`` and the frames; its validation reads same-name ``.npy``
depth) and exactly what ``trainer.data.sequences.FolderSequences`` reads. The pose convention
is ours (docs/conventions.md): ``T_i_j = inv(T_world_cam[i]) @ T_world_cam[j]`` maps frame-j
camera points into frame i; OpenCV camera axes (x right, y down, z forward), metres.

The export is staged in ``<dst>.partial-<pid>`` and renamed to ``dst`` when complete
(:func:`staged`, shared with the WebDataset export): an interrupted export leaves no
half-written ``dst``, a failed one nothing at all, and the next export to ``dst`` removes the
stage a killed one left. ``link="hard"`` hard-links frames (and ``.npy`` depth) instead of
copying them (same filesystem only: checked before anything is written).

Safety (docs/safety.md): every file exported is read through the dataset reader's checks (its
name resolves inside its shard; metadata well-formed), every folder written resolves inside the
stage; ``overwrite`` replaces ``dst`` only when everything in it is what an export writes.
"""

from __future__ import annotations

import errno
import glob
import os
import re
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..core.progress import bar
from ..core.safepath import ensure_inside, is_inside, remove_stale, resolve_inside
from ..dataset.card_parts import CARD_FILE
from ..dataset.index import SPLITS, DatasetError, ResolutionRoot, Sequence, split_list_text
from ..dataset.ownership import is_our_card
from ..world.geometry import quat_from_matrix
from .preview import pick_root

FORMATS = ("sfmlearner",)
LINKS = ("copy", "hard", "symlink")


class ExportError(DatasetError):
    """Bad export destination or options (one line; the CLI exits 2)."""


def scene_folder_name(seq: Sequence) -> str:
    return f"{seq.shard.replace('/', '_')}_{seq.position:04d}"


#: the files at the top of a webdataset or gltf export
_WDS_FILE = re.compile(r"^((train|val|test)-\d{6}\.tar|index\.json|scene_\d{6}\.glb)$")
#: what an export writes inside a scene folder (anything else in ``dst`` is not ours)
_EXPORT_FILE = re.compile(r"^(\d{6}\.[A-Za-z0-9]+|cam\.txt|poses\.txt|orientation\.txt)$")


def foreign_entry(dst: Path) -> Path | None:
    """The first entry of ``dst`` that an export does not write (None: all of it is ours)."""
    for p in sorted(dst.iterdir()):
        if p.is_symlink():
            return p
        if p.is_file() and (p.name in {f"{s}.txt" for s in SPLITS} or _WDS_FILE.match(p.name)
                            or (p.name == CARD_FILE and is_our_card(p))):
            continue
        if not p.is_dir():
            return p
        for q in sorted(p.iterdir()):
            if q.is_dir() or not _EXPORT_FILE.match(q.name):
                return q
    return None


def check_destination(dst: Path, src: Path, overwrite: bool, link: str = "copy") -> None:
    dst, src = Path(dst).absolute(), Path(src).absolute()
    if is_inside(dst, src):
        raise ExportError(f"export destination {dst} is inside the dataset {src}: choose another")
    if dst.is_symlink() or (dst.exists() and not dst.is_dir()):
        raise ExportError(f"export destination {dst} exists and is not a directory")
    if dst.is_dir() and any(dst.iterdir()):
        if not overwrite:
            raise ExportError(f"export destination {dst} is not empty; pass --overwrite")
        foreign = foreign_entry(dst)
        if foreign is not None:
            raise ExportError(f"export destination {dst} holds {foreign}, which no export "
                              "wrote: --overwrite only replaces an earlier export")
    parent = dst.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ExportError(f"export destination {dst} is not writable")
    if link == "hard" and os.stat(src).st_dev != os.stat(parent).st_dev:
        raise ExportError(f"--link hard: {src} and {dst} are on different filesystems; "
                          "use --link copy or --link symlink")


@contextmanager
def staged(dst: Path) -> Iterator[Path]:
    """The stage-and-publish of every folder export: yields an empty ``<dst>.partial-<pid>``
    to write into; when the block ends, ``dst`` is replaced by it in one rename (the caller
    has checked with :func:`check_destination` that ``dst`` holds only an earlier export).
    If the block fails (an error, a full disk, Ctrl-C), the stage goes, and so does every
    parent folder the stage needed that did not exist before: nothing is left. Stages of
    killed exports to ``dst`` (their process is gone) are removed first."""
    remove_stale(dst.parent, f"{glob.escape(dst.name)}.partial-*")  # left by a killed export
    stage = dst.parent.absolute() / f"{dst.name}.partial-{os.getpid()}"
    if stage.exists():  # this process's own, from an earlier failed call
        shutil.rmtree(stage)
    created = stage  # the topmost folder this export creates: removed again on failure
    while not created.parent.exists():
        created = created.parent
    stage.mkdir(parents=True)
    try:
        yield stage
        if dst.exists():
            shutil.rmtree(dst)
        os.replace(stage, dst)
    except BaseException:
        shutil.rmtree(created, ignore_errors=True)
        raise


def export_sfmlearner(src: str | Path, dst: str | Path, *, resolution: int | None = None,
                      link: str = "copy", overwrite: bool = False) -> dict[str, int]:
    """Export one resolution root of ``src`` to ``dst`` (layout above). Returns counts
    ``{"scenes", "frames"}`` per split as ``{"train": n, ...}`` plus ``"frames"``."""
    if link not in LINKS:
        raise ExportError(f"unknown link mode {link!r}: choose from {LINKS}")
    src, dst = Path(src), Path(dst)
    root = pick_root(src, resolution)
    check_destination(dst, src, overwrite, link)
    with staged(dst) as stage:
        counts, lists = _write(root, stage, link)
        (stage / CARD_FILE).write_text(_card(root, counts, lists, link), encoding="utf-8")
    return counts


def _write(root: ResolutionRoot, stage: Path, link: str):
    """Write the scene folders and split lists: (counts, split -> scene folder names)."""
    counts: dict[str, int] = {"frames": 0}
    lists: dict[str, list[str]] = {}
    first = None
    for split in SPLITS:
        if not (root.path / f"{split}.txt").is_file():
            continue
        names = []
        for shard in bar(root.shards(split), desc=f"export {split}", unit="shard"):
            for seq in root.iter_shard(shard):
                first = first or (seq.resolution, seq.hfov_deg,
                                  seq.image_files[0].suffix.lower() if seq.length else ".jpg")
                names.append(scene_folder_name(seq))
                counts["frames"] += _write_scene(seq, stage / names[-1], link)
        if names or split != "test":
            (stage / f"{split}.txt").write_text(split_list_text(names))
            counts[split] = len(names)
            lists[split] = names
    return counts, (lists, first)


def _card(root: ResolutionRoot, counts: dict, written, link: str) -> str:
    """The export's dataset card (:mod:`.export_card`)."""
    from .export_card import export_card

    lists, first = written
    (w, h), fov, ext = first if first else ((0, 0), 0.0, ".jpg")
    configs = [{"config_name": str(w), "data_files": [
        {"split": s, "path": [f"{n}/*{ext}" for n in names]}
        for s, names in lists.items() if names]}] if first else []
    for c in configs:
        c["drop_labels"] = True
    rows = [f"| {s} | {counts[s]} |" for s in lists]
    structure = [
        f"SfMLearner-style sequence folders, {w}x{h} px, {fov:g}° horizontal field of view, "
        f"{counts['frames']} frames:", "",
        "| split | scenes |", "|---|---:|", *rows, "",
        "```",
        "README.md                    this card",
        "train.txt val.txt test.txt   scene folder names, one per line",
        f"<shard>_<pos>/000000{ext} ... the frames",
        "<shard>_<pos>/000000.npy ... (H, W) float32 z-depth of the same-name frame, metres",
        "<shard>_<pos>/cam.txt        K (3 rows of 3), pixels",
        "<shard>_<pos>/poses.txt      per frame 12 numbers: row-major 3x4 [R | t] of "
        "T_world_cam, metres",
        "<shard>_<pos>/orientation.txt  per frame the w x y z quaternion of R_world_cam",
        "```",
    ]
    fields = [
        "- `poses.txt`: `T_world_cam` (camera to world), world = the camera frame of frame 0 "
        "(line 1 is `[I | 0]`); `T_i_j = inv(T_world_cam[i]) @ T_world_cam[j]`.",
        "- Camera frame: OpenCV axes, x right, y down, z forward; SI units (metres).",
        "- Depth: planar z-depth along the optical axis, float32 metres (not range).",
        "- `cam.txt`: `f = W / (2 tan(hfov/2))`, principal point `(W/2, H/2)`.",
    ]
    reading = [
        "`trainer.data.sequences.FolderSequences` of the stillbox package reads this folder; "
        "SfmLearner-Pytorch's `SequenceFolder` reads `cam.txt` and the frames. The header's "
        "`configs` give the Hub's viewer the frames of each split.",
    ]
    return export_card(root, layout="SfMLearner-layout export", configs=configs,
                       command=f"stillbox-gen export DIR --to DST --format sfmlearner --link "
                               f"{link}", n_examples=counts["frames"], structure=structure,
                       fields=fields, reading=reading)


def _place(src: Path, dst: Path, link: str) -> None:
    try:
        if link == "hard":
            os.link(src, dst)
        elif link == "symlink":
            os.symlink(src.absolute(), dst)
        else:
            shutil.copyfile(src, dst)
    except OSError as e:
        if e.errno == errno.EXDEV:
            raise ExportError(f"--link hard: cannot link {src} into {dst.parent}: different "
                              "filesystems; use --link copy or --link symlink") from None
        raise


def _write_scene(seq: Sequence, d: Path, link: str) -> int:
    d = resolve_inside(d.parent, d.name, "export scene folder", ExportError)
    d.mkdir()
    for k, (img, dep) in enumerate(zip(seq.image_files, seq.depth_files, strict=True)):
        img = ensure_inside(img, seq.shard_dir, "image", DatasetError)
        dep = ensure_inside(dep, seq.shard_dir, "depth file", DatasetError)
        _place(img, d / f"{k:06d}{img.suffix.lower()}", link)
        if dep.suffix == ".npy":
            _place(dep, d / f"{k:06d}.npy", link)
        else:  # EXR: SfMLearner-style readers np.load depth
            np.save(d / f"{k:06d}.npy", seq.load_depth(k).astype(np.float32), allow_pickle=False)
    # "+ 0.0" turns -0.0 into 0.0 (prints "0", not "-0")
    np.savetxt(d / "cam.txt", seq.intrinsics + 0.0, fmt="%.12g")
    P = seq.poses[:, :3, :4].reshape(len(seq.poses), 12)
    np.savetxt(d / "poses.txt", P + 0.0, fmt="%.12g")
    quats = np.stack([quat_from_matrix(T[:3, :3]) for T in seq.poses])
    np.savetxt(d / "orientation.txt", quats + 0.0, fmt="%.12g")
    return seq.length
