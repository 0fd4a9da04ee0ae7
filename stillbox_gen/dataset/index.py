"""The dataset schema and reader: the single owner of ``metadata.json`` and ``dataset.json``.

stdlib + numpy only (no GL, no torch): the trainer imports it too. Layout (docs/format.md)::

    <out>/dataset.json
    <out>/<resolution>/{train,val,test}.txt      # shard folder names, every line "\\n"-terminated
    <out>/<resolution>/<shard>/metadata.json
    <out>/<resolution>/<shard>/RGB_<scene:04d>_<frame:02d>.jpg
    <out>/<resolution>/<shard>/Depth_<scene:04d>_<frame:02d>.npy   (or .exr)

Writers build every file's content here: :func:`scene_entry` and :func:`shard_metadata`
(``metadata.json``), :func:`split_list_text`, :func:`dataset_info` (``dataset.json``); the
reader (:class:`Dataset`, :func:`open_resolution_root`) reads them back. Frame files are
decoded by :mod:`stillbox_gen.dataset.decode` (:func:`load_image`, :func:`load_depth`).

The reader also opens the ORIGINAL Still Box (same layout, fewer keys): missing poses are
rebuilt from ``speed``, ``time_step`` and ``orientation``; missing K from ``args.fov``.

A dataset is untrusted input: every file's content is checked before use (:mod:`schema`), every
name read from it must resolve inside its shard / resolution root (:mod:`safepath`, checked
again on the resolved path right before a file is opened), and a file that does not decode, or
decodes to the wrong shape, raises a one-line :class:`DatasetError` naming it.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from collections.abc import Sequence as SequenceT
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from ..core.safepath import check_name, ensure_inside
from ..world.geometry import intrinsics_from_fov, invert_transform, make_transform, matrix_from_quat
from . import extras as extra_files
from . import schema
from .decode import DatasetError, first_line, load_depth, load_extra, load_image
from .versions import check_format, format_version_of  # noqa: F401 - re-exported

METADATA_FILE = "metadata.json"
DATASET_FILE = "dataset.json"
SPLITS = ("train", "val", "test")


# ----------------------------------------------------------------------------- names


def shard_name(shard_index: int) -> str:
    return f"{shard_index:04d}"


def image_name(scene_pos: int, frame: int, ext: str) -> str:
    return f"RGB_{scene_pos:04d}_{frame:02d}.{ext}"


def depth_name(scene_pos: int, frame: int, ext: str) -> str:
    return f"Depth_{scene_pos:04d}_{frame:02d}.{ext}"


def split_list_text(names: SequenceT[str]) -> str:
    """Split-list file content: one name per line, EVERY line (the last too) ends in ``\\n``
    (the original loaders strip the last character of each line)."""
    return "".join(f"{n}\n" for n in names)


def dumps(obj: Any) -> str:
    """Canonical JSON (sorted keys, compact): byte-identical for identical content."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False) + "\n"


# ----------------------------------------------------------------------------- schema


def scene_entry(
    *,
    scene_pos: int,
    num_frames: int,
    image_ext: str,
    depth_ext: str,
    velocity: np.ndarray,
    angular_velocity: np.ndarray,
    time_step: float,
    poses: np.ndarray,
    quaternions: np.ndarray,
    intrinsics: np.ndarray,
    scene_index: int,
    seed: int,
    scene: dict,
    outputs: tuple[str, ...] = (),
) -> dict:
    """One ``metadata.json["scenes"]`` entry: every original field, then our additions.

    velocity ``(3,)`` m/s world frame; angular_velocity ``(3,)`` rad/s; poses ``(N,4,4)``
    T_world_cam; quaternions ``(N,4)`` [w,x,y,z] of R_world_cam; intrinsics ``(3,3)``;
    outputs: the extra outputs written (:mod:`extras`: their file lists; none = format 4's).
    """
    has_rotation = bool(np.any(np.asarray(angular_velocity) != 0))
    return extra_files.scene_keys(outputs, scene_pos, num_frames) | {
        # --- read by the original loaders
        "imgs": [image_name(scene_pos, k, image_ext) for k in range(num_frames)],
        "depth": [depth_name(scene_pos, k, depth_ext) for k in range(num_frames)],
        "speed": [float(x) for x in velocity],
        "time_step": float(time_step),
        "length": int(num_frames),
        "orientation": [[float(x) for x in q] for q in quaternions] if has_rotation else [],
        # --- ours (ignored by the original loaders)
        "angular_velocity": [float(x) for x in angular_velocity],
        "poses": np.asarray(poses, dtype=np.float64).tolist(),
        "intrinsics": np.asarray(intrinsics, dtype=np.float64).tolist(),
        "displacement_per_frame": float(np.linalg.norm(velocity) * time_step),
        "depth_kind": "z",
        "scene_index": int(scene_index),
        "seed": int(seed),
        "scene": scene,
    }


def shard_metadata(
    *, hfov_deg: float, resolution: int, scenes: list[dict], extra_args: dict
) -> dict:
    """A shard's ``metadata.json`` content. ``args.fov`` degrees, ``args.resolution`` [W, H]."""
    args = {"fov": float(hfov_deg), "resolution": [int(resolution), int(resolution)]}
    args.update(extra_args)
    return {"args": args, "scenes": scenes}


def dataset_info(*, config: dict, counts: dict[str, dict], splits: dict[str, dict[str, list]],
                 created: str, last_run: dict | None,
                 environment: dict | None = None) -> dict:
    """``dataset.json`` content (read back by :class:`Dataset`, checked by
    :func:`schema.dataset_info_problems`): format and versions, the resolved generator config
    (``GeneratorConfig.to_dict()``), per resolution (keys are the sizes as strings) the
    ``counts`` (``scenes``, ``shards``, ``frames``, ``split_scenes``) and the shard names of
    each split, and the run facts ``created`` (ISO 8601 UTC) and ``last_run`` (``frames``,
    ``seconds``; None) - the only non-deterministic content of a dataset - and
    ``environment`` (``provenance.environment``: the renderer and library versions)."""
    from .. import __version__

    return {
        "format": "stillbox",
        "format_version": format_version_of(config),
        "generator_version": __version__,
        "config": config,
        "resolutions": list(config["render"]["resolutions"]),
        "counts": counts,
        "splits": splits,
        "created": created,
        "last_run": last_run,
        "environment": environment,
    }


# ----------------------------------------------------------------------------- reader


class SequenceQueries:
    """Pose queries shared by every sequence type (on disk: :class:`Sequence`; rendered in
    memory: ``stream.RenderedSequence``). Needs ``poses (N,4,4)`` and ``angular_velocity``."""

    poses: np.ndarray
    angular_velocity: np.ndarray

    @property
    def angular_speed(self) -> float:
        return float(np.linalg.norm(self.angular_velocity))

    def relative_pose(self, i: int, j: int) -> np.ndarray:
        """``T_i_j (4,4) float64``: maps points in camera frame j into camera frame i."""
        return invert_transform(self.poses[i]) @ self.poses[j]

    def displacement(self, i: int, j: int) -> float:
        """Distance in metres between the camera centres of frames i and j."""
        return float(np.linalg.norm(self.poses[j, :3, 3] - self.poses[i, :3, 3]))


@dataclass(frozen=True)
class Sequence(SequenceQueries):
    """One scene's frame sequence in one resolution root.

    Arrays: ``poses (N,4,4) float64`` T_world_cam (world = frame 0's camera frame);
    ``intrinsics (3,3) float64``; ``velocity (3,)`` m/s world; ``angular_velocity (3,)`` rad/s.
    """

    shard_dir: Path
    shard: str
    position: int  # index in metadata["scenes"] (the number in the file names)
    image_files: tuple[Path, ...]
    depth_files: tuple[Path, ...]
    poses: np.ndarray
    intrinsics: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    time_step: float
    hfov_deg: float
    resolution: tuple[int, int]  # (W, H)
    scene_index: int | None
    seed: int | None
    scene: dict | None
    extra_files: dict | None = None  # output name -> tuple of Paths (:mod:`extras`)

    @property
    def length(self) -> int:
        return len(self.image_files)

    @property
    def outputs(self) -> tuple[str, ...]:
        """The extra outputs this sequence has (``"flow"``, ``"normals"``, ``"instances"``)."""
        return tuple(self.extra_files or ())

    def load_extra(self, output: str, k: int) -> np.ndarray:
        """Frame k's ``output`` (:mod:`extras`): flow ``(H, W, 2) float32`` to frame k+1 (none
        for the last frame), normals ``(H, W, 3) float32``, instances ``(H, W) uint16``.
        DatasetError when the sequence has none, or as for images."""
        files = (self.extra_files or {}).get(output, ())
        if not 0 <= k < len(files):
            why = "the last frame has no next frame" if output == "flow" and files else (
                f"the sequence has {output!r} for frames 0..{len(files) - 1}" if files
                else f"the dataset has no {output!r} (generate with --outputs {output})")
            raise DatasetError(f"{self.shard_dir} scene {self.position}: no {output} for "
                               f"frame {k}: {why}")
        path = ensure_inside(files[k], self.shard_dir, f"{output} file", DatasetError)
        return load_extra(output, path, self.resolution)

    def load_image(self, k: int) -> np.ndarray:
        """``(H, W, 3) uint8`` RGB of frame k (DatasetError if it leaves the shard, does not
        decode or is not ``resolution``)."""
        path = ensure_inside(self.image_files[k], self.shard_dir, "image", DatasetError)
        return load_image(path, self.resolution)

    def load_depth(self, k: int) -> np.ndarray:
        """``(H, W) float32`` z-depth of frame k in metres (same checks as images)."""
        path = ensure_inside(self.depth_files[k], self.shard_dir, "depth file", DatasetError)
        return load_depth(path, self.resolution[::-1])


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DatasetError(f"missing {path}") from None
    except (ValueError, RecursionError) as e:  # JSONDecodeError, UnicodeDecodeError
        raise DatasetError(f"malformed JSON in {path}: {first_line(e)}") from None
    except OSError as e:
        raise DatasetError(f"cannot read {path}: {e.strerror or e}") from None


def _poses_from_original(entry: dict, n: int) -> np.ndarray:
    """Rebuild T_world_cam for an original-format entry (no ``poses`` key)."""
    speed = np.asarray(entry["speed"], dtype=np.float64)
    dt = float(entry["time_step"])
    quats = entry.get("orientation") or []
    rots = [matrix_from_quat(q) for q in quats] if len(quats) == n else [np.eye(3)] * n
    T = np.stack([make_transform(rots[k], speed * dt * k) for k in range(n)])
    return invert_transform(T[0])[None] @ T  # express in frame 0's camera frame


class ResolutionRoot:
    """A folder with ``{train,val,test}.txt`` and shard sub-folders (ours or the original)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_dir():
            raise DatasetError(f"not a directory: {self.path}")
        if not any((self.path / f"{s}.txt").is_file() for s in SPLITS):
            raise DatasetError(
                f"{self.path} has no train.txt/val.txt/test.txt: not a resolution root"
            )
        # Ours has a dataset.json beside the resolution roots (the original Still Box has none).
        index_file = self.path.parent / DATASET_FILE
        self.format_version = (check_format(_read_json(index_file), index_file)
                               if index_file.is_file() else None)

    def shards(self, split: str | None = None) -> list[str]:
        """Shard folder names of ``split`` (None = all splits, in split order); each must stay
        inside the root (DatasetError naming the list and line otherwise)."""
        names: list[str] = []
        for s in SPLITS if split is None else (split,):
            if s not in SPLITS:
                raise DatasetError(f"unknown split {s!r}: choose from {SPLITS}")
            f = self.path / f"{s}.txt"
            if f.is_file():
                ensure_inside(f, self.path, "split list", DatasetError)
                try:
                    lines = f.read_text(encoding="utf-8").splitlines()
                except (OSError, ValueError) as e:
                    raise DatasetError(f"cannot read {f}: {first_line(e)}") from None
                for n, line in enumerate(lines, 1):
                    if line.strip():
                        names.append(check_name(line.strip(), f"{f} line {n}", self.path,
                                                DatasetError))
        return names

    def shard_metadata(self, shard: str) -> dict:
        check_name(shard, "shard", self.path, DatasetError)
        d = ensure_inside(self.path / shard, self.path, "shard", DatasetError)
        return _read_json(ensure_inside(d / METADATA_FILE, d, METADATA_FILE, DatasetError))

    def sequences(self, split: str | None = None) -> list[Sequence]:
        """Every scene of every shard in ``split`` (None = all), in list order."""
        return [seq for shard in self.shards(split) for seq in self.iter_shard(shard)]

    def iter_shard(self, shard: str) -> Iterator[Sequence]:
        meta = self.shard_metadata(shard)
        d = self.path / shard
        label = str(d / METADATA_FILE)
        _raise_first(schema.metadata_problems(meta, label, strict=False))
        args = meta.get("args", {})
        fov = float(args.get("fov", 90.0))
        res = args.get("resolution")
        for pos, e in enumerate(meta["scenes"]):
            _raise_first(schema.scene_problems(e, f"{label} scene {pos}", str(d)))
            imgs = tuple(d / name for name in e["imgs"])
            n = len(imgs)
            if res is None:
                first = ensure_inside(imgs[0], d, "image", DatasetError)
                res = list(load_image(first).shape[1::-1])
            W, H = int(res[0]), int(res[1])
            poses = (
                np.asarray(e["poses"], dtype=np.float64)
                if "poses" in e
                else _poses_from_original(e, n)
            )
            K = (
                np.asarray(e["intrinsics"], dtype=np.float64)
                if "intrinsics" in e
                else intrinsics_from_fov(W, H, fov)
            )
            yield Sequence(
                shard_dir=d,
                shard=shard,
                position=pos,
                image_files=imgs,
                depth_files=tuple(d / name for name in e["depth"]),
                poses=poses,
                intrinsics=K,
                velocity=np.asarray(e["speed"], dtype=np.float64),
                angular_velocity=np.asarray(
                    e.get("angular_velocity", [0.0, 0.0, 0.0]), dtype=np.float64
                ),
                time_step=float(e["time_step"]),
                hfov_deg=fov,
                resolution=(W, H),
                scene_index=e.get("scene_index"),
                seed=e.get("seed"),
                scene=e.get("scene"),
                extra_files={o: tuple(d / name for name in e[o])
                             for o in extra_files.OUTPUTS if o in e} or None,
            )


def _raise_first(problems: list[str]) -> None:
    if problems:
        raise DatasetError(problems[0])


def open_resolution_root(path: str | Path) -> ResolutionRoot:
    """Open a resolution root (``<out>/64``), or a dataset folder holding exactly one."""
    p = Path(path)
    if (p / DATASET_FILE).is_file() and not any((p / f"{s}.txt").is_file() for s in SPLITS):
        ds = Dataset(p)
        if len(ds.resolutions) != 1:
            example = p / str(ds.resolutions[0])
            raise DatasetError(f"{p} holds resolutions {ds.resolutions}: pass one, e.g. {example}")
        return ds.root(ds.resolutions[0])
    return ResolutionRoot(p)


class Dataset:
    """A dataset folder written by stillbox-gen (``dataset.json`` + one root per resolution).
    ``format_version``: checked on opening (:func:`check_format`)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.info = _read_json(self.path / DATASET_FILE)
        _raise_first(schema.dataset_info_problems(self.info, str(self.path / DATASET_FILE)))
        self.format_version = check_format(self.info, self.path / DATASET_FILE)

    @cached_property
    def resolutions(self) -> list[int]:
        return [int(r) for r in self.info["resolutions"]]

    @property
    def config(self) -> dict:
        return self.info["config"]

    def root(self, resolution: int) -> ResolutionRoot:
        if int(resolution) not in self.resolutions:
            raise DatasetError(f"resolution {resolution} not in {self.resolutions}")
        root = self.path / str(int(resolution))
        return ResolutionRoot(ensure_inside(root, self.path, "resolution root", DatasetError))
