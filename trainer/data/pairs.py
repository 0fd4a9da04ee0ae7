"""Frame-pair datasets over a resolution root, and THE numpy (H, W, C) <-> torch (C, H, W) edge.

Reading goes through :mod:`stillbox_gen.dataset.index` (ours or the original Still Box). Samples are
:class:`PairSample` named tuples of CPU tensors; the DataLoader's default collate stacks them
into the same structure with a leading batch dimension (a :class:`PairBatch`).

Randomness: no global RNG. Training sample ``index`` (which also encodes the epoch, see
:class:`StepSampler`) draws its gap, order swap and flips from
``numpy.random.default_rng([seed, index])``, so the data stream is a pure function of
``(seed, step)``: identical for any worker count, and resumable exactly.
"""

from __future__ import annotations

from collections.abc import Iterator
from collections.abc import Sequence as SequenceT
from typing import NamedTuple

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from stillbox_gen.dataset.index import DatasetError, Sequence, open_resolution_root

# Flip matrices acting on camera coordinates (x right, y down, z forward).
_FLIP_X = np.diag([-1.0, 1.0, 1.0, 1.0])
_FLIP_Y = np.diag([1.0, -1.0, 1.0, 1.0])


class PairSample(NamedTuple):
    """One input pair (batched: every field gains a leading ``B``).

    ref, tgt: ``(3, H, W) uint8`` RGB, the first and second input frame (depth is the tgt's).
    target: ``(H, W) float32`` tgt depth normalised to the nominal displacement, clipped to
        ``[0, max_depth]`` (all ``max_depth`` when the two frames coincide).
    depth: ``(H, W) float32`` tgt planar z-depth in metres (raw ground truth, for metrics).
    displacement: ``() float32`` metres between the two camera centres.
    T_ref_tgt: ``(4, 4) float32`` maps tgt camera-frame points into the ref camera frame
        (after flips, so it describes the flipped images).
    K: ``(3, 3) float32`` intrinsics of the (flipped) images.
    angular_speed: ``() float32`` rad/s, ``|w|`` of the scene.
    gap: ``() int64`` ``|j - i|`` frames between the two inputs.
    """

    ref: torch.Tensor
    tgt: torch.Tensor
    target: torch.Tensor
    depth: torch.Tensor
    displacement: torch.Tensor
    T_ref_tgt: torch.Tensor
    K: torch.Tensor
    angular_speed: torch.Tensor
    gap: torch.Tensor


PairBatch = PairSample  # same structure, batched


# ----------------------------------------------------------------------------- layout edge


def hwc_to_chw(image: np.ndarray) -> torch.Tensor:
    """``(H, W, C)`` or ``(N, H, W, C)`` numpy -> ``(C, H, W)`` / ``(N, C, H, W)`` torch, same
    dtype, contiguous copy."""
    a = np.ascontiguousarray(np.moveaxis(image, -1, -3))
    return torch.from_numpy(a)


def chw_to_hwc(t: torch.Tensor) -> np.ndarray:
    """``(C, H, W)`` / ``(B, C, H, W)`` torch -> ``(H, W, C)`` / ``(B, H, W, C)`` numpy (CPU)."""
    return np.ascontiguousarray(t.detach().cpu().movedim(-3, -1).numpy())


def images_to_float(x: torch.Tensor) -> torch.Tensor:
    """uint8 ``(..., 3, H, W)`` in 0..255 -> float32 in [0, 1] (do it on the device)."""
    return x.float().div_(255.0) if x.dtype == torch.uint8 else x.float()


def depthnet_input(ref: torch.Tensor, tgt: torch.Tensor) -> torch.Tensor:
    """``(B, 3, H, W)`` x2 (uint8 or float in [0, 1]) -> DepthNet input ``(B, 6, H, W)`` float."""
    return torch.cat([images_to_float(ref), images_to_float(tgt)], dim=1)


def stabilized_ref(batch: PairBatch) -> torch.Tensor:
    """First frame warped by the ground-truth rotation (K R_ref_tgt K^-1): the first image as
    seen with the second frame's orientation, so only translation is left. ``(B, 3, H, W)``
    float in [0, 1]."""
    from ..geometry import rotation_warp

    ref = images_to_float(batch.ref)
    warped, _ = rotation_warp(ref, batch.T_ref_tgt[:, :3, :3].float(), batch.K.float())
    return warped


def pair_input(batch: PairBatch, stabilize: bool) -> torch.Tensor:
    """DepthNet input ``(B, 6, H, W)`` float [0, 1] of a batch, optionally GT-stabilised."""
    ref = stabilized_ref(batch) if stabilize else batch.ref
    return depthnet_input(ref, batch.tgt)


# ----------------------------------------------------------------------------- targets


def normalized_target(depth: np.ndarray, displacement: float, nominal: float,
                      max_depth: float) -> np.ndarray:
    """Depth for the nominal displacement: ``clip(depth * nominal / displacement, 0, max)``.

    ``depth (H, W) float32`` metres; ``displacement`` metres between the two frames (from the
    poses, so varying speeds work; with constant speed this is the 2017 ``depth * shift / gap``).
    A zero displacement (gap 0) gives ``max_depth`` everywhere (infinitely far, clipped).
    Non-finite depth (NaN, inf: invalid ground truth) gives NaN, which the losses leave out.
    """
    if displacement <= 1e-9:
        out = np.full(depth.shape, max_depth, dtype=np.float32)
    else:
        out = np.clip(depth * np.float32(nominal / displacement), 0.0, max_depth)
    return np.where(np.isfinite(depth), out, np.float32(np.nan)).astype(np.float32)


def flip_sample(ref: np.ndarray, tgt: np.ndarray, depth: np.ndarray, T_ref_tgt: np.ndarray,
                K: np.ndarray, horizontal: bool, vertical: bool):
    """Flip images ``(H, W, 3)`` and depth ``(H, W)``; conjugate the pose by the mirror (so the
    displacement component along the flipped axis changes sign) and mirror K's principal point
    (``cx -> W - 1 - cx``). Returns the five arrays (copies only where flipped)."""
    H, W = depth.shape
    K = K.copy()
    for on, axis, F, c, size in ((horizontal, 1, _FLIP_X, 0, W), (vertical, 0, _FLIP_Y, 1, H)):
        if on:
            ref, tgt, depth = (np.flip(a, axis) for a in (ref, tgt, depth))
            T_ref_tgt = F @ T_ref_tgt @ F
            K[c, 2] = size - 1 - K[c, 2]
    return ref, tgt, depth, T_ref_tgt, K


# ----------------------------------------------------------------------------- datasets


def load_sequences(root: str, split: str) -> list[Sequence]:
    """Sequences of ``split`` under resolution root ``root``; DatasetError when empty."""
    seqs = open_resolution_root(root).sequences(split)
    if not seqs:
        raise DatasetError(f"split {split!r} of {root} has no sequences")
    return seqs


class _PairBase(Dataset):
    def __init__(self, sequences: SequenceT[Sequence], frame_shift: int, max_depth: float,
                 nominal: float):
        self.sequences = list(sequences)
        self.shift = int(frame_shift)
        self.max_depth = float(max_depth)
        self.nominal = float(nominal)

    def _make(self, seq: Sequence, i: int, j: int, hflip: bool = False,
              vflip: bool = False) -> PairSample:
        """Pair (first = frame i, second = frame j); depth/target of frame j."""
        ref, tgt, depth = seq.load_image(i), seq.load_image(j), seq.load_depth(j)
        if not np.isfinite(depth).any():
            where = getattr(seq, "depth_files", None)
            where = where[j] if where else f"scene {seq.scene_index} frame {j}"
            raise DatasetError(f"{where}: depth has no finite pixel (invalid ground truth)")
        T = seq.relative_pose(i, j)
        d = seq.displacement(i, j)
        ref, tgt, depth, T, K = flip_sample(ref, tgt, depth, T, seq.intrinsics, hflip, vflip)
        target = normalized_target(depth, d, self.nominal, self.max_depth)
        return PairSample(
            ref=hwc_to_chw(ref), tgt=hwc_to_chw(tgt),
            target=torch.from_numpy(np.ascontiguousarray(target)),
            depth=torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32)),
            displacement=torch.tensor(d, dtype=torch.float32),
            T_ref_tgt=torch.from_numpy(T.astype(np.float32)),
            K=torch.from_numpy(K.astype(np.float32)),
            angular_speed=torch.tensor(seq.angular_speed, dtype=torch.float32),
            gap=torch.tensor(abs(j - i), dtype=torch.int64),
        )


class TrainPairs(_PairBase):
    """2017 training pairs. Each scene contributes ``length`` items per epoch; item ``index``
    (``index % len(self)`` selects the scene, the rest seeds the draws) picks a first frame
    ``i ~ U{0..N-1}``, a gap ``g ~ U{0..2*shift}``, ``j = min(N-1, i+g)``, swaps the order with
    probability 1/2 and flips horizontally / vertically with probability 1/2 each.

    ``min_gap >= 1`` draws exact gaps instead: ``g ~ U{min_gap..max_gap}`` (``max_gap`` 0 =
    ``2*shift``; both capped at ``N-1``), then ``i ~ U{0..N-1-g}``, ``j = i+g``, so no pair has
    gap 0 (a target of ``max_depth`` everywhere) and no gap is shortened at a scene's end.
    ``min_gap`` 0 with ``max_gap`` > 0 is the 2017 draw with another top gap."""

    def __init__(self, sequences, frame_shift=3, max_depth=100.0, nominal=0.3, seed=0,
                 swap=True, flips=True, min_gap=0, max_gap=0):
        super().__init__(sequences, frame_shift, max_depth, nominal)
        self.seed, self.swap, self.flips = int(seed), bool(swap), bool(flips)
        self.min_gap = int(min_gap)
        self.max_gap = int(max_gap) or 2 * self.shift
        if not 0 <= self.min_gap <= self.max_gap:
            raise ValueError(f"training gaps {min_gap}..{self.max_gap}: need 0 <= min <= max")
        self.items = np.repeat(np.arange(len(self.sequences)),
                               [s.length for s in self.sequences])

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> PairSample:
        seq = self.sequences[self.items[index % len(self.items)]]
        rng = np.random.default_rng([self.seed, int(index)])
        n = seq.length
        if self.min_gap == 0:  # the 2017 draw (its random stream kept as it was)
            i = int(rng.integers(0, n))
            j = min(n - 1, i + int(rng.integers(0, self.max_gap + 1)))
        else:
            g = int(rng.integers(min(self.min_gap, n - 1), min(self.max_gap, n - 1) + 1))
            i = int(rng.integers(0, n - g))
            j = i + g
        swap, hf, vf = rng.uniform(size=3) < 0.5
        if self.swap and swap:
            i, j = j, i
        return self._make(seq, i, j, bool(self.flips and hf), bool(self.flips and vf))


class EvalPairs(_PairBase):
    """Deterministic pairs ``(i, i + shift)`` for every valid i of every scene, no
    augmentation; optionally ``max_pairs`` evenly spaced ones."""

    def __init__(self, sequences, frame_shift=3, max_depth=100.0, nominal=0.3, max_pairs=0):
        super().__init__(sequences, frame_shift, max_depth, nominal)
        pairs = [(s, i) for s, q in enumerate(self.sequences)
                 for i in range(q.length - frame_shift)]
        if max_pairs and len(pairs) > max_pairs:
            pick = np.linspace(0, len(pairs) - 1, max_pairs).round().astype(int)
            pairs = [pairs[k] for k in pick]
        if not pairs:
            raise DatasetError(f"no sequence is longer than frame_shift={frame_shift}")
        self.pairs = pairs

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, index: int) -> PairSample:
        s, i = self.pairs[index]
        return self._make(self.sequences[s], i, i + self.shift)


# ----------------------------------------------------------------------------- loading


class StepSampler(Sampler[int]):
    """Infinite, resumable, rank-partitioned sampler (a DistributedSampler for step-based
    training). The global stream visits epoch ``e`` in the order
    ``default_rng([seed, e]).permutation(n)``, yielding ``e * n + item`` (the dataset takes
    ``% n``, the rest makes each epoch's draws new). Rank ``r`` of ``world`` takes global
    positions ``r, r + world, ...``; ``start`` skips this rank's first samples (resume)."""

    def __init__(self, n: int, seed: int, rank: int = 0, world: int = 1, start: int = 0):
        self.n, self.seed, self.rank, self.world, self.start = n, seed, rank, world, start

    def __iter__(self) -> Iterator[int]:
        k = self.start
        perm_epoch, perm = -1, None
        while True:
            g = k * self.world + self.rank
            e, pos = divmod(g, self.n)
            if e != perm_epoch:
                perm, perm_epoch = np.random.default_rng([self.seed, e]).permutation(self.n), e
            yield e * self.n + int(perm[pos])
            k += 1


def train_loader(ds: Dataset, batch_size: int, workers: int, seed: int, rank: int = 0,
                 world: int = 1, start_step: int = 0, pin_memory: bool = False) -> DataLoader:
    """Infinite training loader starting at ``start_step`` (batches of this rank)."""
    sampler = StepSampler(len(ds), seed, rank, world, start=start_step * batch_size)
    return DataLoader(ds, batch_size=batch_size, sampler=sampler, num_workers=workers,
                      pin_memory=pin_memory, drop_last=True, persistent_workers=workers > 0,
                      prefetch_factor=4 if workers > 0 else None)


def eval_loader(ds: Dataset, batch_size: int, workers: int, pin_memory: bool = False) -> DataLoader:
    return DataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=workers,
                      pin_memory=pin_memory, drop_last=False)


def batch_to(batch, device: torch.device, non_blocking: bool = True):
    """Move every tensor of a (nested) NamedTuple / dict / list batch to ``device``."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=non_blocking)
    if isinstance(batch, tuple) and hasattr(batch, "_fields"):
        return type(batch)(*(batch_to(b, device, non_blocking) for b in batch))
    if isinstance(batch, dict):
        return {k: batch_to(v, device, non_blocking) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(batch_to(b, device, non_blocking) for b in batch)
    return batch
