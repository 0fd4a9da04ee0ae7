"""``stillbox-gen export --format webdataset``: tar shards that stream from object storage.

Layout (the WebDataset convention: a sample is the run of consecutive tar members that share
the name up to the first dot, its ``__key__``)::

    <dst>/
      index.json                  # resolution, fov, splits -> [tar names], samples per tar
      train-000000.tar  train-000001.tar  ...  val-000000.tar  ...
        <key>.jpg                 # the frame's RGB, bytes as stored in the dataset (.png too)
        <key>.depth.npy           # (H, W) float32 planar z-depth, metres (np.load)
        <key>.pose.npy            # (4, 4) float64 T_world_cam, world = frame 0 of the scene
        <key>.intrinsics.npy      # (3, 3) float64 K of the image as stored, pixels
        <key>.flow.npy            # only in datasets generated with --outputs flow (not for
        <key>.normals.npy         #   a scene's last frame), normals, instances: the files
        <key>.instances.png       #   as stored (docs/format.md, "Extra outputs")
        <key>.json                # scene_index, frame, length, time_step, speed (m/s),
                                  #   angular_velocity (rad/s), shard, position, split

``<key>`` = ``<shard>_<position:04d>_<frame:03d>`` (the scene's folder and place in the
dataset, as in the sfmlearner export), one sample per frame; a scene's frames are consecutive
within one tar (a scene never straddles two tars), so a reader can rebuild pairs and windows
from a stream. Tars are deterministic (members in order, mtime 0, no owner names), written
whole to a temp name and renamed. Every member name is lower case: the ``webdataset`` library
lower-cases the extensions it reads, so format 1's ``<key>.K.npy`` could not be selected by
name there; :func:`iter_samples` still reads it (as ``intrinsics.npy``) for format 1 exports.
Read the tars with :func:`iter_samples` (stdlib only) or the ``webdataset`` package (the
README's snippet, run by tests/gen/test_export_wds_library.py)::

    import webdataset as wds
    ds = (wds.WebDataset("sb64/train-{000000..000009}.tar", shardshuffle=False)
          .decode("rgb8").to_tuple("jpg", "depth.npy", "pose.npy", "intrinsics.npy", "json"))
"""

from __future__ import annotations

import io
import json
import os
import tarfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from ..core.progress import bar
from ..core.safepath import ensure_inside
from ..dataset.card_parts import CARD_FILE
from ..dataset.index import SPLITS, DatasetError, ResolutionRoot, Sequence
from .export import ExportError, check_destination, staged
from .preview import pick_root

INDEX_FILE = "index.json"
FORMAT_VERSION = 2  # 2: lower-case member names (intrinsics.npy); 1: <key>.K.npy
MEMBERS = ["<key>.jpg|png", "<key>.depth.npy", "<key>.pose.npy", "<key>.intrinsics.npy",
           "<key>.json"]
# Format 1's member extensions, read under their format 2 names for one format version.
LEGACY_EXTENSIONS = {"K.npy": "intrinsics.npy"}


def sample_key(seq: Sequence, frame: int) -> str:
    """``<shard>_<position>_<frame>``, e.g. ``0003_0012_005`` (no dots: the key ends there)."""
    return f"{seq.shard.replace('.', '-')}_{seq.position:04d}_{frame:03d}"


def _npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def sample_files(seq: Sequence, k: int, split: str) -> list[tuple[str, bytes]]:
    """The members of frame ``k``'s sample, in write order."""
    key = sample_key(seq, k)
    img = ensure_inside(seq.image_files[k], seq.shard_dir, "image", DatasetError)
    meta = {"scene_index": seq.scene_index, "frame": k, "length": seq.length,
            "time_step": seq.time_step, "speed": [float(x) for x in seq.velocity],
            "angular_velocity": [float(x) for x in seq.angular_velocity],
            "shard": seq.shard, "position": seq.position, "split": split}
    extras = []
    for output, files in (seq.extra_files or {}).items():
        if k < len(files):  # flow: none for the last frame
            seq.load_extra(output, k)  # checked (containment, shape) before it is copied
            extras.append((f"{key}.{output}{files[k].suffix}", files[k].read_bytes()))
    return [
        (f"{key}{img.suffix.lower()}", img.read_bytes()),
        (f"{key}.depth.npy", _npy_bytes(seq.load_depth(k).astype(np.float32))),
        (f"{key}.pose.npy", _npy_bytes(np.asarray(seq.poses[k], dtype=np.float64))),
        (f"{key}.intrinsics.npy", _npy_bytes(np.asarray(seq.intrinsics, dtype=np.float64))),
        *extras,
        (f"{key}.json", json.dumps(meta, sort_keys=True).encode()),
    ]


def _write_tar(path: Path, members: Iterable[tuple[str, bytes]]) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with tarfile.open(tmp, "w", format=tarfile.USTAR_FORMAT) as tar:
        for name, data in members:
            info = tarfile.TarInfo(name)
            info.size, info.mtime, info.mode = len(data), 0, 0o644
            tar.addfile(info, io.BytesIO(data))
    os.replace(tmp, path)


def export_webdataset(src: str | Path, dst: str | Path, *, resolution: int | None = None,
                      samples_per_tar: int = 1000, overwrite: bool = False) -> dict[str, int]:
    """Export one resolution root of ``src`` as tar shards (layout above). Returns sample
    counts per split plus ``"frames"`` and ``"tars"``."""
    if samples_per_tar < 1:
        raise ExportError(f"samples per tar must be >= 1, got {samples_per_tar}")
    src, dst = Path(src), Path(dst)
    root = pick_root(src, resolution)
    check_destination(dst, src, overwrite)
    with staged(dst) as stage:  # nothing is left if this fails, parent folders included
        counts, index = _write(root, stage, samples_per_tar)
        (stage / INDEX_FILE).write_text(json.dumps(index, indent=2, sort_keys=True) + "\n")
        (stage / CARD_FILE).write_text(_card(root, index, samples_per_tar), encoding="utf-8")
    return counts


def _write(root: ResolutionRoot, stage: Path, per_tar: int):
    counts: dict[str, int] = {"frames": 0, "tars": 0}
    splits: dict[str, dict] = {}
    first = None
    for split in SPLITS:
        if not (root.path / f"{split}.txt").is_file():
            continue
        tars: list[str] = []
        pending: list[tuple[str, bytes]] = []
        n_pending = n_split = 0

        def flush(split=split, tars=tars) -> None:
            nonlocal pending, n_pending
            if n_pending:
                name = f"{split}-{len(tars):06d}.tar"
                _write_tar(stage / name, pending)
                tars.append(name)
                pending, n_pending = [], 0

        for shard in bar(root.shards(split), desc=f"export {split}", unit="shard"):
            for seq in root.iter_shard(shard):
                first = first or seq
                if n_pending and n_pending + seq.length > per_tar:
                    flush()  # a scene never straddles two tars
                for k in range(seq.length):
                    pending += sample_files(seq, k, split)
                n_pending += seq.length
                n_split += seq.length
        flush()
        counts[split] = n_split
        counts["frames"] += n_split
        counts["tars"] += len(tars)
        splits[split] = {"tars": tars, "samples": n_split}
    index = {"format": "stillbox-webdataset", "format_version": FORMAT_VERSION,
             "samples_per_tar": per_tar, "splits": splits,
             "resolution": list(first.resolution) if first else None,
             "fov": first.hfov_deg if first else None, "members": MEMBERS}
    return counts, index


def _card(root: ResolutionRoot, index: dict, per_tar: int) -> str:
    """The export's dataset card (:mod:`.export_card`): ``configs`` = the tars per split,
    what ``datasets.load_dataset`` and the Hub read."""
    from .export_card import export_card

    splits = index["splits"]
    res = index["resolution"] or [0, 0]
    configs = [{"config_name": str(res[0]), "data_files": [
        {"split": s, "path": f"{s}-*.tar"} for s, v in splits.items() if v["tars"]]}]
    n = sum(v["samples"] for v in splits.values())
    last = max(len(splits.get("train", {}).get("tars", [])) - 1, 0)
    structure = [
        f"WebDataset tar shards, one sample per frame, {res[0]}x{res[1]} px, "
        f"{index['fov'] or 0:g}° horizontal field of view, whole scenes per tar (at most "
        f"{per_tar} samples); a sample's members share the key `<shard>_<pos>_<frame>`:", "",
        "| split | samples | tars |", "|---|---:|---:|",
        *[f"| {s} | {v['samples']} | {len(v['tars'])} |" for s, v in splits.items()], "",
        "```",
        "README.md, index.json        this card; splits -> tar names, sample counts",
        "<split>-000000.tar ...",
        "  <key>.jpg                  RGB as stored (.png if stored so)",
        "  <key>.depth.npy            (H, W) float32 planar z-depth, metres",
        "  <key>.pose.npy             (4, 4) float64 T_world_cam",
        "  <key>.intrinsics.npy       (3, 3) float64 K, pixels",
        "  <key>.json                 scene_index, frame, length, time_step, speed, "
        "angular_velocity, shard, position, split",
        "```",
    ]
    fields = [
        "- `pose.npy`: `T_world_cam` (camera to world), world = the camera frame of the scene's "
        "frame 0, OpenCV camera axes (x right, y down, z forward), metres.",
        "- `depth.npy`: planar z-depth along the optical axis (not range), float32 metres.",
        "- `intrinsics.npy`: `f = W / (2 tan(hfov/2))`, principal point `(W/2, H/2)`, pixels.",
        "- `json`: `speed` (m/s, world frame), `angular_velocity` (rad/s: `R_world_cam(t) = "
        "exp(t [w]x)`), `time_step` (s), `frame` (index in the scene), `scene_index`.",
    ]
    reading = [
        "```python",
        "import webdataset as wds",
        f"ds = (wds.WebDataset(\"pipe:cat train-{{000000..{last:06d}}}.tar\", "
        "shardshuffle=False)",
        "      .decode(\"rgb8\").to_tuple(\"jpg;png\", \"depth.npy\", \"pose.npy\", "
        "\"intrinsics.npy\", \"json\"))",
        "```",
        "",
        "From object storage: `pipe:aws s3 cp s3://bucket/<path>/train-{...}.tar -` (the library "
        "has no `s3://` handler). Hugging Face: `datasets.load_dataset(\"webdataset\", "
        "data_files={\"train\": \"train-*.tar\"})`, or this folder with the `configs` above.",
    ]
    return export_card(root, layout="WebDataset export", configs=configs,
                       command=f"stillbox-gen export DIR --to DST --format webdataset "
                               f"--samples-per-tar {per_tar}", n_examples=n,
                       structure=structure, fields=fields, reading=reading)


def iter_samples(tars: Iterable[str | Path]) -> Iterator[dict]:
    """Samples of the given tar files, in order: ``{"__key__": str, "<ext>": bytes, ...}``
    (extensions as in the layout: ``jpg``, ``depth.npy``, ...; decode ``.npy`` members with
    ``np.load(io.BytesIO(b))``). Format 1 tars' ``K.npy`` comes back as ``intrinsics.npy``.
    Stdlib only; works on any file object tar can read."""
    for path in tars:
        sample: dict = {}
        with tarfile.open(path, "r|") as tar:  # a stream: no seeking (object storage)
            for member in tar:
                if not member.isfile():
                    continue
                key, _, ext = member.name.partition(".")
                if sample and key != sample["__key__"]:
                    yield sample
                    sample = {}
                sample["__key__"] = key
                sample[LEGACY_EXTENSIONS.get(ext, ext)] = tar.extractfile(member).read()
        if sample:
            yield sample
