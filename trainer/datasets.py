"""Torch datasets over stillbox data for your own training code: the stable public module.

A batch of training pairs from a generated dataset, in five lines::

    from torch.utils.data import DataLoader
    from trainer.datasets import TrainPairs, load_sequences
    pairs = TrainPairs(load_sequences("data/tiny/64", "train"), frame_shift=3)
    batch = next(iter(DataLoader(pairs, batch_size=8, shuffle=True)))
    print(batch.ref.shape, batch.tgt.shape, batch.target.shape, batch.K.shape)

(``(8, 3, 64, 64)`` uint8 RGB frames, ``(8, 64, 64)`` float32 depth normalised to the nominal
displacement, ``(8, 3, 3)`` intrinsics; every field of :class:`PairSample` gains the batch
dimension.) Generate ``data/tiny`` with ``stillbox-gen generate --preset tiny --out data/tiny``.

What is here (names kept stable across versions; their implementations live in
:mod:`trainer.data.pairs`, :mod:`trainer.data.sequences`, :mod:`trainer.data.stream` and
:mod:`stillbox_gen.stream`):

- **pairs** (supervised DepthNet, Pinard 2017): :func:`load_sequences` (a split of a
  resolution root, ours or the original Still Box), :class:`TrainPairs` (random gap, order
  swap, flips; item ``i`` is a pure function of ``(seed, i)``), :class:`EvalPairs` (fixed
  ``(k, k + shift)`` pairs), samples :class:`PairSample`;
- **sequences** (unsupervised, Pinard 2018): :class:`StillboxSequences` (windows of N frames
  with ground-truth poses, optional depth), :class:`FolderSequences` (real footage in the
  SfMLearner layout), :func:`open_sequences` (either, by what the folder holds), samples
  :class:`SequenceSample`;
- **frames** (dense tasks): :class:`StillboxFrames`, one ``dict`` sample per frame with
  depth, pose, K and, when the dataset has them, ``flow``, ``normals``, ``instances``;
- **streams** (scenes rendered on the fly, no disk): :func:`stream_pairs`,
  :func:`stream_windows` (``IterableDataset``; the same samples as the on-disk datasets of the
  same scenes), :class:`SceneStream` for your own per-chunk transform.

Layouts: torch side ``(B, C, H, W)``; :func:`images_to_float` maps uint8 RGB to [0, 1];
units and frames as in docs/conventions.md (metres, ``T_ref_tgt`` maps target-camera points
into the reference camera, OpenCV axes).
"""

from __future__ import annotations

from stillbox_gen.core.config import GeneratorConfig
from stillbox_gen.core.presets import preset_config
from stillbox_gen.stream import RenderedSequence

from .data.frames import StillboxFrames
from .data.pairs import (
    EvalPairs,
    PairBatch,
    PairSample,
    TrainPairs,
    images_to_float,
    load_sequences,
)
from .data.sequences import FolderSequences, SequenceSample, StillboxSequences, open_sequences
from .data.stream import SceneStream
from .data.streaming import PairChunk, WindowChunk

__all__ = [
    "EvalPairs", "FolderSequences", "PairBatch", "PairSample", "RenderedSequence", "SceneStream",
    "SequenceSample", "StillboxFrames", "StillboxSequences", "TrainPairs", "images_to_float",
    "load_sequences", "open_sequences", "stream_pairs", "stream_windows",
]


def _generator(config: str | GeneratorConfig) -> GeneratorConfig:
    return preset_config(config) if isinstance(config, str) else config


def stream_pairs(config: str | GeneratorConfig = "stillbox", resolution: int | None = None, *,
                 first_scene: int = 0, num_scenes: int | None = None, frame_shift: int = 3,
                 max_depth: float = 100.0, nominal: float = 0.3, seed: int = 0,
                 chunk_scenes: int = 8, renderer: str = "gl") -> SceneStream:
    """Endless (or ``num_scenes``) :class:`PairSample` training pairs of scenes rendered on
    the fly from a preset name or a :class:`GeneratorConfig`, shuffled within chunks of
    ``chunk_scenes`` scenes. Use with ``DataLoader(stream, batch_size=B, num_workers=W)``
    (each worker renders its own chunks; one GL renderer per worker process)."""
    make = PairChunk(frame_shift, max_depth, nominal, seed, swap=True, flips=True)
    return SceneStream(_generator(config), resolution, first_scene=first_scene,
                       num_scenes=num_scenes, chunk_scenes=chunk_scenes, transform=make,
                       renderer=renderer)


def stream_windows(config: str | GeneratorConfig = "stillbox-rot",
                   resolution: int | None = None, *, seq_length: int = 3, gap: int = 1,
                   first_scene: int = 0, num_scenes: int | None = None, seed: int = 0,
                   flips: bool = True, chunk_scenes: int = 8,
                   renderer: str = "gl") -> SceneStream:
    """Like :func:`stream_pairs`, yielding :class:`SequenceSample` training windows of
    ``seq_length`` frames ``gap`` apart (the unsupervised method's samples)."""
    make = WindowChunk(seq_length, gap, seed, flips)
    return SceneStream(_generator(config), resolution, first_scene=first_scene,
                       num_scenes=num_scenes, chunk_scenes=chunk_scenes, transform=make,
                       renderer=renderer)
