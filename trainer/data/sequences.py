"""N-frame sequence datasets for the unsupervised method: our datasets and real footage folders.

A sample is a window of ``N`` frames ``k, k+g, ..., k+(N-1)g`` of one scene (``g`` = frame gap).
Two sources:

- :class:`StillboxSequences`: a stillbox (or original Still Box) resolution root, read through
  :mod:`stillbox_gen.dataset.index`; full ground-truth poses (and optionally depth).
- :class:`FolderSequences`: real footage in the SfMLearner layout::

      root/train.txt, root/val.txt        # scene folder names, one per line
      root/<scene>/*.jpg|*.png            # frames, in file-name order
      root/<scene>/cam.txt                # K, 3x3 (9 numbers), for the images as stored
      root/<scene>/orientation.txt        # optional IMU: one "w x y z" quaternion of
                                          #   R_world_cam per frame (any world frame)
      root/<scene>/poses.txt              # optional GT: 12 numbers per frame, the 3x4 T_world_cam

Images are optionally resized to ``image_size = (H, W)``; K then follows the pixel-centre rule
(:func:`stillbox_gen.world.geometry.scale_intrinsics`). Samples are :class:`SequenceSample` named
tuples, batched by torch's default collate and moved with :func:`trainer.data.pairs.batch_to`; the
numpy -> torch layout change goes through :func:`trainer.data.pairs.hwc_to_chw` (the one place).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from torch.utils.data import Dataset

from stillbox_gen.core.safepath import is_inside, resolve_inside
from stillbox_gen.dataset import index
from stillbox_gen.world.geometry import invert_transform, matrix_from_quat, scale_intrinsics

from .pairs import hwc_to_chw

IMAGE_EXTS = (".jpg", ".jpeg", ".png")


class SequenceSample(NamedTuple):
    """One window (batched by the default collate: every field gains a leading ``B``).

    imgs: ``(N, 3, H, W) uint8`` RGB frames in temporal order (convert on the device with
        :func:`trainer.data.pairs.images_to_float`).
    K: ``(3, 3) float32`` intrinsics of the (resized, flipped) images.
    poses: ``(N, 4, 4) float32`` ``T_w_i`` with w = the window's FIRST frame, so that
        ``T_i_j = inv(poses[i]) @ poses[j]``; rotation = identity where unknown, translation NaN
        where unknown.
    has_rotation, has_translation: ``() bool``, which parts of ``poses`` are measured.
    tgt, ref: ``() int64`` target and reference positions in the window (``tgt != ref``):
        random per training sample, ``(N // 2, 0)`` otherwise.
    depth: ``(N, 1, H, W) float32`` metres when loaded, else an empty ``(0,)`` tensor.
    key: ``(3,) int64`` (scene number in the dataset, first frame, frame gap).
    """

    imgs: torch.Tensor
    K: torch.Tensor
    poses: torch.Tensor
    has_rotation: torch.Tensor
    has_translation: torch.Tensor
    tgt: torch.Tensor
    ref: torch.Tensor
    depth: torch.Tensor
    key: torch.Tensor


SequenceBatch = SequenceSample  # same structure, batched (torch's default collate)


# ----------------------------------------------------------------------------- helpers

_FLIP_X = np.diag([-1.0, 1.0, 1.0, 1.0])  # mirror of camera coordinates (x right)


def _resize_rgb(rgb: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    if size is None or tuple(rgb.shape[:2]) == tuple(size):
        return rgb
    from PIL import Image

    H, W = size
    return np.asarray(Image.fromarray(rgb).resize((W, H), Image.BILINEAR))


def _resize_depth(depth: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    """Nearest-neighbour at pixel centres (never blends depths across edges)."""
    if size is None or tuple(depth.shape) == tuple(size):
        return depth
    H, W = size
    h, w = depth.shape
    rows = np.clip(np.floor((np.arange(H) + 0.5) * h / H), 0, h - 1).astype(int)
    cols = np.clip(np.floor((np.arange(W) + 0.5) * w / W), 0, w - 1).astype(int)
    return depth[rows][:, cols]


def _windows(length: int, n: int, gap: int) -> list[int]:
    return list(range(length - (n - 1) * gap))


class _Windows(Dataset):
    """Shared sampling: item ``index`` (``% len`` picks the window, as with
    :class:`trainer.data.pairs.StepSampler`) draws target, reference and flip from
    ``numpy.random.default_rng([seed, index])`` when ``train`` (else tgt = N // 2, ref = 0)."""

    def __init__(self, seq_length: int, gap: int, train: bool, seed: int, flips: bool,
                 image_size: tuple[int, int] | None):
        if seq_length < 2 or gap < 1:
            raise index.DatasetError(f"need seq_length >= 2 and gap >= 1, got {seq_length}, {gap}")
        self.seq_length, self.gap, self.train = int(seq_length), int(gap), bool(train)
        self.seed, self.flips = int(seed), bool(flips)
        self.image_size = None if image_size is None else tuple(image_size)
        self.items: list[tuple[int, int]] = []

    def __len__(self) -> int:
        return len(self.items)

    def _load(self, scene: int, frames: list[int]):  # -> rgbs, K, T_world, has_r, has_t, depths
        raise NotImplementedError

    def __getitem__(self, i: int) -> SequenceSample:
        scene, k = self.items[int(i) % len(self.items)]
        n = self.seq_length
        frames = [k + j * self.gap for j in range(n)]
        rgbs, K, T_world, has_r, has_t, depths = self._load(scene, frames)
        K = np.asarray(K, dtype=np.float64)
        if self.image_size is not None and tuple(rgbs[0].shape[:2]) != self.image_size:
            h, w = rgbs[0].shape[:2]
            K = scale_intrinsics(K, self.image_size[1] / w, self.image_size[0] / h)
            rgbs = [_resize_rgb(x, self.image_size) for x in rgbs]
            depths = None if depths is None else [_resize_depth(d, self.image_size) for d in depths]
        poses = invert_transform(T_world[0])[None] @ T_world  # window-local: w = first frame
        tgt, ref, flip = n // 2, 0, False
        if self.train:
            rng = np.random.default_rng([self.seed, int(i)])
            tgt = int(rng.integers(0, n))
            ref = int(rng.integers(0, n - 1))
            ref += ref >= tgt
            flip = self.flips and bool(rng.uniform() < 0.5)
        imgs = np.stack(rgbs)  # (N, H, W, 3)
        if flip:  # mirror u -> W-1-u: conjugate poses by the mirror, cx -> W-1-cx
            imgs = imgs[:, :, ::-1]
            depths = None if depths is None else [d[:, ::-1] for d in depths]
            poses = _FLIP_X @ poses @ _FLIP_X
            K = K.copy()
            K[0, 2] = imgs.shape[2] - 1 - K[0, 2]
        if not has_t:
            poses[:, :3, 3] = np.nan
        depth = torch.zeros(0) if depths is None else \
            torch.from_numpy(np.ascontiguousarray(np.stack(depths)[:, None], dtype=np.float32))
        return SequenceSample(
            imgs=hwc_to_chw(imgs), K=torch.from_numpy(K.astype(np.float32)),
            poses=torch.from_numpy(poses.astype(np.float32)),
            has_rotation=torch.tensor(bool(has_r)), has_translation=torch.tensor(bool(has_t)),
            tgt=torch.tensor(tgt), ref=torch.tensor(ref), depth=depth,
            key=torch.tensor([scene, k, self.gap]),
        )


# ----------------------------------------------------------------------------- datasets


class StillboxSequences(_Windows):
    """Windows of ``seq_length`` frames, ``gap`` apart, from a stillbox resolution root (ours or
    the original Still Box): full ground-truth poses; depth of every frame with ``with_depth``."""

    def __init__(self, root: str | Path, split: str, seq_length: int = 3, gap: int = 1, *,
                 train: bool = False, seed: int = 0, flips: bool = True,
                 with_depth: bool = False, image_size: tuple[int, int] | None = None):
        super().__init__(seq_length, gap, train, seed, flips, image_size)
        self._set_sequences(index.open_resolution_root(root).sequences(split), with_depth,
                            f"split {split!r} of {root}")

    @classmethod
    def from_sequences(cls, sequences, seq_length: int = 3, gap: int = 1, *,
                       train: bool = False, seed: int = 0, flips: bool = True,
                       with_depth: bool = False,
                       image_size: tuple[int, int] | None = None) -> StillboxSequences:
        """The same windows over given :class:`stillbox_gen.dataset.index.Sequence` objects (e.g.
        streamed ones) instead of a resolution root."""
        self = cls.__new__(cls)
        _Windows.__init__(self, seq_length, gap, train, seed, flips, image_size)
        self._set_sequences(list(sequences), with_depth, "these sequences")
        return self

    def _set_sequences(self, seqs, with_depth: bool, where: str) -> None:
        self.seqs, self.with_depth = seqs, bool(with_depth)
        self.items = [(s, k) for s, q in enumerate(self.seqs)
                      for k in _windows(q.length, self.seq_length, self.gap)]
        if not self.items:
            raise index.DatasetError(f"no {self.seq_length}-frame window (gap {self.gap}) in "
                                     f"{where}")

    def angular_speed(self, scene: int) -> float:
        return self.seqs[scene].angular_speed

    def _load(self, scene, frames):
        q = self.seqs[scene]
        depths = [q.load_depth(f) for f in frames] if self.with_depth else None
        return ([q.load_image(f) for f in frames], q.intrinsics, q.poses[frames], True, True,
                depths)


@dataclass(frozen=True)
class FolderScene:
    name: str
    frames: tuple[Path, ...]
    K: np.ndarray  # (3, 3) of the stored images
    rotations: np.ndarray | None  # (n, 3, 3) R_world_cam (IMU or GT), or None
    translations: np.ndarray | None  # (n, 3) camera centres in the world frame (GT), or None
    size: tuple[int, int] | None = None  # (W, H) of every frame (from their headers)


def _frame_size(path: Path) -> tuple[int, int]:
    """``(W, H)`` from an image's header (nothing decoded); DatasetError naming the file."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            return tuple(im.size)
    except Exception as e:  # noqa: BLE001 - a decoder error (or a bomb) is the file's problem
        raise index.DatasetError(f"{path}: image does not decode ({type(e).__name__}: "
                                 f"{str(e).splitlines()[0] if str(e) else ''})") from None


def _numbers(path: Path, per_row: int) -> np.ndarray:
    """``(n, per_row)`` finite float64 from a text file (DatasetError naming it otherwise)."""
    if not is_inside(path, path.parent):
        raise index.DatasetError(f"{path}: resolves outside {path.parent} (symlink leaving "
                                 "the dataset)")
    try:
        a = np.loadtxt(path, dtype=np.float64, ndmin=2)
        a = a.reshape(-1, per_row) if a.size % per_row == 0 and a.size else None
    except (OSError, ValueError) as e:
        raise index.DatasetError(f"{path}: not a table of numbers ({e})") from None
    if a is None or not np.isfinite(a).all():
        raise index.DatasetError(f"{path}: expected finite numbers, {per_row} per entry")
    return a


def read_folder_scene(path: Path) -> FolderScene:
    """Read one SfMLearner-layout scene folder (see the module docstring). Frames and text
    files must resolve inside the folder (docs/safety.md)."""
    if not path.is_dir():
        raise index.DatasetError(f"{path}: listed scene folder is missing")
    frames = tuple(sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXTS))
    if not frames:
        raise index.DatasetError(f"no frames in {path}")
    for p in frames:
        if not is_inside(p, path):
            raise index.DatasetError(f"{p}: resolves outside {path} (symlink leaving the "
                                     "dataset)")
    cam = path / "cam.txt"
    if not cam.is_file():
        raise index.DatasetError(f"missing {cam}")
    K = _numbers(cam, 9)
    if len(K) != 1:
        raise index.DatasetError(f"{cam}: expected the 9 numbers of one 3x3 K")
    K = K.reshape(3, 3)
    rot = trans = None
    if (path / "poses.txt").is_file():
        P = _numbers(path / "poses.txt", 12).reshape(-1, 3, 4)
        rot, trans = P[:, :, :3], P[:, :, 3]
    elif (path / "orientation.txt").is_file():
        q = _numbers(path / "orientation.txt", 4)
        rot = np.stack([matrix_from_quat(x) for x in q])
    n = len(rot) if rot is not None else len(frames)
    if n != len(frames):
        raise index.DatasetError(f"{path}: {len(frames)} frames but {n} poses/orientations")
    size = _frame_size(frames[0])
    for p in frames[1:]:  # frames of one scene are stacked into windows: one size
        if _frame_size(p) != size:
            w, h = _frame_size(p)
            raise index.DatasetError(f"{p}: frame is {w}x{h}, the scene's first frame "
                                     f"{frames[0].name} is {size[0]}x{size[1]}")
    return FolderScene(path.name, frames, K, rot, trans, size)


class FolderSequences(_Windows):
    """Windows of ``seq_length`` frames from real footage in the SfMLearner layout."""

    def __init__(self, root: str | Path, split: str, seq_length: int = 3, gap: int = 1, *,
                 train: bool = False, seed: int = 0, flips: bool = True,
                 image_size: tuple[int, int] | None = None):
        super().__init__(seq_length, gap, train, seed, flips, image_size)
        root = Path(root)
        lst = root / f"{split}.txt"
        if not lst.is_file():
            raise index.DatasetError(f"missing {lst}")
        try:
            names = [x.strip() for x in lst.read_text(encoding="utf-8").splitlines() if x.strip()]
        except (OSError, ValueError) as e:
            raise index.DatasetError(f"cannot read {lst}: {e}") from None
        self.scenes = [read_folder_scene(resolve_inside(root, n, f"{lst} scene {n!r}",
                                                        index.DatasetError)) for n in names]
        self.items = [(s, k) for s, sc in enumerate(self.scenes)
                      for k in _windows(len(sc.frames), self.seq_length, self.gap)]
        if not self.items:
            raise index.DatasetError(f"no {seq_length}-frame window in split {split!r} of {root}")
        if self.image_size is None:  # batches stack windows of every scene: one size
            first = self.scenes[0]
            for sc in self.scenes[1:]:
                if sc.size != first.size:
                    raise index.DatasetError(
                        f"{sc.frames[0]}: scene {sc.name} is {sc.size[0]}x{sc.size[1]}, scene "
                        f"{first.name} {first.size[0]}x{first.size[1]}: resize the footage "
                        "to one size")

    def _load(self, scene, frames):
        sc = self.scenes[scene]
        T = np.tile(np.eye(4), (len(frames), 1, 1))
        if sc.rotations is not None:
            T[:, :3, :3] = sc.rotations[frames]
        if sc.translations is not None:
            T[:, :3, 3] = sc.translations[frames]
        return ([index.load_image(sc.frames[f], sc.size) for f in frames], sc.K, T,
                sc.rotations is not None, sc.translations is not None, None)


def is_footage_folder(root: str | Path, split: str = "train") -> bool:
    """True when the first entry of ``root/<split>.txt`` is a scene folder with ``cam.txt``."""
    p = Path(root)
    lst = p / f"{split}.txt"
    if not lst.is_file():
        return False
    try:
        first = next((x.strip() for x in lst.read_text(encoding="utf-8").splitlines()
                      if x.strip()), None)
    except (OSError, ValueError):
        return False
    return first is not None and "\x00" not in first and (p / first / "cam.txt").is_file()


def open_sequences(root: str | Path, split: str, seq_length: int = 3, gap: int = 1,
                   **kw) -> _Windows:
    """A stillbox root or an SfMLearner-layout footage folder (``kw``: the datasets' keyword
    arguments; ``with_depth`` is an error for footage, which has no depth)."""
    if is_footage_folder(root, split):
        if kw.pop("with_depth", False):
            raise index.DatasetError(f"{root} is a footage folder: it has no depth")
        return FolderSequences(root, split, seq_length, gap, **kw)
    return StillboxSequences(root, split, seq_length, gap, **kw)
