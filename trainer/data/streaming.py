"""Train on scenes rendered on the fly: ``--data stream:PRESET[:key=value,...]`` or
``--data stream:CONFIG.json`` -> torch datasets for any method (its ``stream_datasets`` hook
builds them with :func:`open_stream` and a chunk transform of this module).

The spec names a generator preset (:mod:`stillbox_gen.core.presets`) and optional overrides:

- generator keys: any dotted :class:`stillbox_gen.core.config.GeneratorConfig` field
  (``trajectory.num_frames=10``, ``trajectory.angular_speed_range=[0,0.3]``) and ``seed``;
- stream keys (:class:`StreamSpec`): ``resolution`` (px, default the preset's first),
  ``val_scenes`` (validation set size, default 8), ``chunk_scenes`` (scenes mixed in one
  worker's shuffle pool, default 8), ``samples_per_scene`` (training samples drawn per rendered
  scene, default 0 = one per frame, as an on-disk epoch does), ``scenes`` (0 = endless new
  scenes; N = cycle over N scenes), ``renderer`` (pyrender | fake), ``codec`` (disk | raw).

Example: ``stillbox-train fit --data stream:stillbox-rot:resolution=64,val_scenes=16 ...``.
A JSON file holds ``{"preset": ..., "config": {partial generator config}, <stream keys>}`` (a
``dataset.json`` works too: its ``config`` is used). The spec string is what the run config
saves (``data.root``), so a resumed or repeated run renders the same scenes.

Scenes ``0 .. val_scenes-1`` are the validation set (rendered once, in a short-lived worker
process); training streams scenes ``val_scenes, val_scenes + 1, ...`` (never a validation
scene). Samples are made by the trainer's own datasets
(:class:`trainer.data.pairs.TrainPairs`, :class:`trainer.data.pairs.EvalPairs`, the
unsupervised windows), so they equal the on-disk samples of the same scenes.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from torch.utils.data import IterableDataset

from stillbox_gen.core.config import GeneratorConfig
from stillbox_gen.core.dataclass_io import deep_merge, parse_value
from stillbox_gen.core.presets import preset_config
from stillbox_gen.factories import RENDERER_CHOICES
from stillbox_gen.stream import worker_context

from ..errors import ConfigError
from .pairs import TrainPairs, train_loader
from .sequences import StillboxSequences
from .stream import SceneStream, render_scenes

PREFIX = "stream:"


@dataclass(frozen=True)
class StreamSpec:
    """A parsed ``--data stream:...`` value (see the module docstring)."""

    generator: GeneratorConfig
    resolution: int
    val_scenes: int = 8
    chunk_scenes: int = 8
    samples_per_scene: int = 0
    scenes: int = 0
    renderer: str = "gl"
    codec: str = "disk"


_STREAM_KEYS = {f.name for f in fields(StreamSpec)} - {"generator"}


def is_stream(root: str) -> bool:
    return isinstance(root, str) and root.startswith(PREFIX)


def parse_stream_spec(text: str) -> StreamSpec:
    """``stream:PRESET[:k=v,...]`` or ``stream:FILE.json`` -> :class:`StreamSpec`
    (ConfigError, one line, when invalid)."""
    if not is_stream(text):
        raise ConfigError(f"not a stream spec: {text!r} (expected {PREFIX}PRESET[:key=value,...])")
    body = text[len(PREFIX):]
    if body.endswith(".json"):
        try:
            data = json.loads(Path(body).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ConfigError(f"cannot read stream config {body}: {e}") from None
        if not isinstance(data, dict):
            raise ConfigError(f"stream config {body} must hold a JSON object")
        if data.get("format") == "stillbox":  # a dataset.json: its generator config only
            data = {"config": data.get("config", {})}
        preset, gen, stream = data.pop("preset", "tiny"), data.pop("config", {}), data
    else:
        preset, _, rest = body.partition(":")
        gen, stream = {}, {}
        # split on commas that start a new "key=" (values may hold commas: [0,0.3])
        for item in (re.split(r",(?=\s*[A-Za-z_][\w.]*=)", rest) if rest else []):
            key, eq, value = item.partition("=")
            if not eq:
                raise ConfigError(f"stream spec item {item!r} is not key=value")
            stream[key.strip()] = parse_value(value.strip())
    gen_over = {k: v for k, v in stream.items() if k not in _STREAM_KEYS}
    stream = {k: v for k, v in stream.items() if k in _STREAM_KEYS}
    try:
        cfg = preset_config(preset or "tiny")
        if gen:
            cfg = GeneratorConfig.from_dict(deep_merge(cfg.to_dict(), gen))
        cfg = cfg.override(gen_over).validate()
        res = int(stream.pop("resolution", cfg.render.resolutions[0]))
        cfg = cfg.override({"render.resolutions": (res,), "scene_counts": ()}).validate()
        spec = StreamSpec(cfg, res, **{k: (str(v) if k in ("renderer", "codec") else int(v))
                                       for k, v in stream.items()})
    except (ValueError, TypeError) as e:  # stillbox_gen's ConfigError is a ValueError
        raise ConfigError(f"stream spec {text!r}: {e}") from None
    if spec.val_scenes < 1 or spec.chunk_scenes < 1 or spec.samples_per_scene < 0 \
            or spec.scenes < 0:
        raise ConfigError(f"stream spec {text!r}: need val_scenes, chunk_scenes >= 1 and "
                          "samples_per_scene, scenes >= 0")
    if spec.renderer not in RENDERER_CHOICES or spec.codec not in ("disk", "raw"):
        raise ConfigError(f"stream spec {text!r}: renderer gl|fake, codec disk|raw")
    return spec


def resolve_data_arg(root: str) -> StreamSpec | None:
    """For ``fit``'s checks: the parsed spec when ``root`` is a stream, else None."""
    return parse_stream_spec(root) if is_stream(root) else None


# ----------------------------------------------------------------------------- sample makers


def _chunk_seed(seed: int, key: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(key), 0x57]).generate_state(1)[0])


def _shuffled(ds, seed: int, key: int, count: int):
    """``count`` items of map-style ``ds`` (item ``j % len``) in a per-chunk random order."""
    order = np.random.default_rng([int(seed), int(key), 0x0D]).permutation(count)
    return (ds[int(j)] for j in order)


@dataclass(frozen=True)
class PairChunk:
    """Supervised samples of a chunk: :class:`trainer.data.pairs.TrainPairs` over its sequences
    (seed derived from ``(seed, chunk)``), ``samples_per_scene`` per scene (0 = its length)."""

    frame_shift: int
    max_depth: float
    nominal: float
    seed: int
    swap: bool
    flips: bool
    samples_per_scene: int = 0
    min_gap: int = 0
    max_gap: int = 0

    def count(self, lengths: list[int]) -> int:
        return sum(self.samples_per_scene or n for n in lengths)

    def __call__(self, seqs, key: int):
        ds = TrainPairs(seqs, self.frame_shift, self.max_depth, self.nominal,
                        seed=_chunk_seed(self.seed, key), swap=self.swap, flips=self.flips,
                        min_gap=self.min_gap, max_gap=self.max_gap)
        return _shuffled(ds, self.seed, key, self.count([s.length for s in seqs]))


def sequence_windows(sequences, seq_length: int = 3, gap: int = 1, **kw) -> StillboxSequences:
    """:class:`trainer.data.sequences.StillboxSequences` windows over given sequences (in memory
    or on disk): same windows, sampling and samples as over a resolution root."""
    return StillboxSequences.from_sequences(sequences, seq_length, gap, **kw)


@dataclass(frozen=True)
class WindowChunk:
    """Unsupervised samples of a chunk: training windows (:func:`sequence_windows`)."""

    seq_length: int
    gap: int
    seed: int
    flips: bool
    image_size: tuple[int, int] | None = None
    samples_per_scene: int = 0
    with_depth: bool = False  # the unsupervised --supervise-depth trains on depth

    def count(self, lengths: list[int]) -> int:
        per = [max(0, n - (self.seq_length - 1) * self.gap) for n in lengths]  # windows
        return sum(self.samples_per_scene or p for p in per)

    def __call__(self, seqs, key: int):
        ds = sequence_windows(seqs, self.seq_length, self.gap, train=True,
                             seed=_chunk_seed(self.seed, key), flips=self.flips,
                             image_size=self.image_size, with_depth=self.with_depth)
        return _shuffled(ds, self.seed, key, self.count([s.length for s in seqs]))


# ----------------------------------------------------------------------------- datasets


def open_stream(spec: StreamSpec, make: Callable, make_val: Callable,
                in_subprocess: bool = True) -> tuple[SceneStream, object]:
    """``(train IterableDataset, validation Dataset)`` on ``spec``: training scenes
    ``spec.val_scenes, ...`` streamed through the chunk transform ``make`` (e.g.
    :class:`PairChunk`, :class:`WindowChunk`), and ``make_val(sequences)`` of the validation
    scenes ``0 .. val_scenes-1``, rendered now (in a short-lived worker process with
    ``in_subprocess``, so that this process holds no GL context when it forks loaders)."""
    train = SceneStream(spec.generator, spec.resolution, first_scene=spec.val_scenes,
                        num_scenes=spec.scenes or None, chunk_scenes=spec.chunk_scenes,
                        transform=make, renderer=spec.renderer, codec=spec.codec,
                        repeat=True)
    val_seqs = render_scenes(spec.generator, range(spec.val_scenes), spec.resolution,
                             renderer=spec.renderer, codec=spec.codec,
                             in_subprocess=in_subprocess)
    return train, make_val(val_seqs)


def train_datasets(method, cfg):
    """What ``fit`` trains and validates on: ``method.stream_datasets`` for a ``stream:``
    data root, ``method.train_datasets`` for a folder."""
    if is_stream(cfg.data.root):
        return method.stream_datasets(cfg, parse_stream_spec(cfg.data.root))
    return method.train_datasets(cfg)


def make_train_loader(ds, batch_size: int, workers: int, seed: int, rank: int = 0,
                      world: int = 1, start_step: int = 0, pin_memory: bool = False):
    """:func:`trainer.data.pairs.train_loader` for map-style datasets; for a stream, a DataLoader
    without sampler (the stream partitions itself across ranks and workers) that resumes
    after ``start_step`` batches."""
    if not isinstance(ds, IterableDataset):
        return train_loader(ds, batch_size, workers, seed, rank, world, start_step, pin_memory)
    from torch.utils.data import DataLoader

    ds.rank, ds.world = rank, world
    ds.set_resume(start_step, batch_size)
    return DataLoader(ds, batch_size=batch_size, num_workers=workers, pin_memory=pin_memory,
                      drop_last=True, persistent_workers=workers > 0,
                      prefetch_factor=4 if workers > 0 else None,
                      multiprocessing_context=worker_context(ds.renderer_kind) if workers else None)
