"""Scenes rendered on the fly: a torch ``IterableDataset`` that never touches the disk.

Each scene is rendered by :func:`stillbox_gen.stream.render_scene`, so a streamed frame equals
the on-disk frame of ``stillbox-gen generate`` bit for bit (see there). What a stream yields:
:class:`stillbox_gen.stream.RenderedSequence` objects or, with a ``transform``, whatever the
transform makes of each *chunk* of consecutive scenes (the trainer turns a chunk into shuffled
training samples: :mod:`trainer.data.streaming`).

Partitioning (no scene repeats, reproducible): scenes are grouped in chunks of ``chunk_scenes``
consecutive indices, chunk ``c`` covering ``first_scene + c * chunk_scenes ...``. With ``G =
world * num_workers`` stream copies (DDP ranks x DataLoader workers, ``torch.utils.data.
get_worker_info``), copy ``g = rank * num_workers + worker`` takes chunks ``g, g + G, ...``. The
content of chunk ``c`` depends only on the config and ``c``; the ORDER in which a DataLoader
delivers batches depends on the worker count (it takes batches from workers in turn).
``num_scenes=None`` is an endless stream of new scenes; an integer is one pass over that many
(``repeat=True`` cycles over them, chunk keys keep growing so the transform can draw anew).

Each process (worker) creates its own renderer and texture bank lazily, on first use inside the
process (:mod:`stillbox_gen.factories`); pass ``multiprocessing_context=
stillbox_gen.stream.worker_context(renderer)`` to the DataLoader (a process that loaded OpenGL
must not fork renderer workers).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator

from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from stillbox_gen.core.config import GeneratorConfig
from stillbox_gen.stream import CODECS, RenderedSequence, render_scene, worker_context

from .restarting import RestartingPasses


class SceneStream(IterableDataset):
    """Renders scenes of ``cfg`` inside each DataLoader worker (see the module docstring).

    cfg: the generator config (its seed, scene, trajectory, render and output settings).
    resolution: square size in pixels (default: ``cfg.render.resolutions[0]``).
    first_scene / num_scenes: scene indices ``first_scene, first_scene + 1, ...``; None = endless.
    chunk_scenes: consecutive scenes per chunk (the unit of partitioning and of ``transform``).
    transform: ``transform(sequences: list[RenderedSequence], chunk_key: int) -> iterable of
        samples``; None yields the sequences themselves. If it has ``count(lengths) -> int``
        (samples it makes of a chunk of those sequence lengths), resuming skips whole chunks
        without rendering them.
    renderer: ``"gl"`` (old name ``"pyrender"``) or ``"fake"``
        (:func:`stillbox_gen.factories.make_renderer`).
    codec: ``"disk"`` (RGB through the dataset's image codec) or ``"raw"`` (rendered pixels).
    rank / world: DDP rank and size (default: env ``RANK`` / ``WORLD_SIZE``, set by torchrun).
    repeat: cycle over ``num_scenes`` forever instead of one pass.
    """

    def __init__(self, cfg: GeneratorConfig, resolution: int | None = None, *,
                 first_scene: int = 0, num_scenes: int | None = None, chunk_scenes: int = 1,
                 transform: Callable[[list[RenderedSequence], int], Iterable] | None = None,
                 renderer: str = "gl", codec: str = "disk", rank: int | None = None,
                 world: int | None = None, repeat: bool = False):
        super().__init__()
        cfg.validate()
        if codec not in CODECS:
            raise ValueError(f"codec must be one of {CODECS}, got {codec!r}")
        if chunk_scenes < 1 or first_scene < 0 or (num_scenes is not None and num_scenes < 1):
            raise ValueError("need chunk_scenes >= 1, first_scene >= 0, num_scenes >= 1 or None")
        self.cfg = cfg
        self.resolution = int(resolution or cfg.render.resolutions[0])
        self.first_scene, self.num_scenes = int(first_scene), num_scenes
        self.chunk_scenes, self.transform = int(chunk_scenes), transform
        self.renderer_kind, self.codec, self.repeat = renderer, codec, bool(repeat)
        self.rank = int(os.environ.get("RANK", "0")) if rank is None else int(rank)
        self.world = int(os.environ.get("WORLD_SIZE", "1")) if world is None else int(world)
        self.skip_batches, self.batch_size = 0, 1
        self._bank = self._renderer = None
        self._pid = None

    def __getstate__(self) -> dict:  # spawned workers get no renderer: they make their own
        state = dict(self.__dict__)
        state["_renderer"] = state["_bank"] = state["_pid"] = None
        return state

    # ------------------------------------------------------------------ chunks

    @property
    def chunks_per_pass(self) -> int | None:
        if self.num_scenes is None:
            return None
        return -(-self.num_scenes // self.chunk_scenes)

    def chunk_scenes_of(self, key: int) -> range:
        """Scene indices of chunk ``key`` (keys beyond one pass wrap when ``repeat``)."""
        n = self.chunks_per_pass
        c = key if n is None else key % n
        start = c * self.chunk_scenes
        stop = start + self.chunk_scenes
        if self.num_scenes is not None:
            stop = min(stop, self.num_scenes)
        return range(self.first_scene + start, self.first_scene + stop)

    def _worker(self) -> tuple[int, int]:
        """``(role, num_workers)``. A resumed DataLoader asks its worker 0 first, so worker
        ``w`` plays the role of worker ``(w + skip_batches) % n`` of the interrupted run."""
        info = get_worker_info()
        wid, nw = (info.id, info.num_workers) if info is not None else (0, 1)
        return (wid + self.skip_batches) % nw, nw

    def copy_id(self) -> tuple[int, int]:
        """``(g, G)``: this process's stream copy and the number of copies."""
        role, nw = self._worker()
        return self.rank * nw + role, self.world * nw

    def set_resume(self, batches_done: int, batch_size: int) -> None:
        """Skip what this rank's DataLoader already delivered: ``batches_done`` batches of
        ``batch_size`` (worker ``w`` of ``n`` made batches ``w, w + n, ...``)."""
        self.skip_batches, self.batch_size = int(batches_done), int(batch_size)

    def _skip_samples(self) -> int:
        role, nw = self._worker()
        mine = max(0, -(-(self.skip_batches - role) // nw))  # batches k < skip, k % nw == role
        return mine * self.batch_size

    # ------------------------------------------------------------------ rendering

    def _ensure_renderer(self):
        if self._renderer is None or self._pid != os.getpid():  # new process: own renderer
            from stillbox_gen.factories import make_bank, make_renderer
            from stillbox_gen.world.texture_cache import cache_folder

            # the user's shared texel / mipmap cache: a DataLoader worker starts warm
            self._bank = make_bank(self.cfg, cache_dir=cache_folder(None))
            self._renderer = make_renderer(self.renderer_kind, self.cfg, self._bank)
            self._pid = os.getpid()
        return self._renderer

    def warm_up(self) -> None:
        """Create this process's renderer and every texture of the bank now, which the first
        scenes would otherwise pay for as they use them (a steady-state cost measurement
        starts after this: trainer.feed)."""
        self._ensure_renderer()
        for texture_id in self._bank.ids:
            self._bank.get(texture_id)

    def render(self, scene_index: int) -> RenderedSequence:
        renderer = self._ensure_renderer()
        return render_scene(self.cfg, scene_index, self._bank, renderer, self.resolution,
                            self.codec)

    def close(self) -> None:
        if self._renderer is not None and self._pid == os.getpid():
            self._renderer.close()
        self._renderer = None

    def __iter__(self) -> Iterator:
        g, G = self.copy_id()
        skip = self._skip_samples()  # items (samples or sequences) already delivered
        counter = getattr(self.transform, "count", None)
        n = self.chunks_per_pass
        key = g
        try:
            while n is None or self.repeat or key < n:
                scenes = self.chunk_scenes_of(key)
                if skip and counter is not None:
                    c = int(counter([self.cfg.trajectory.num_frames] * len(scenes)))
                    if skip >= c:  # resume: this chunk was consumed before, don't render it
                        skip -= c
                        key += G
                        continue
                seqs = [self.render(i) for i in scenes]
                items = seqs if self.transform is None else self.transform(seqs, key)
                for item in items:
                    if skip:
                        skip -= 1
                        continue
                    yield item
                key += G
        finally:
            if n is not None and not self.repeat:
                self.close()


def _identity(x):
    return x


def render_scenes(cfg: GeneratorConfig, scene_indices: range, resolution: int | None = None, *,
                  renderer: str = "gl", codec: str = "disk",
                  in_subprocess: bool = True) -> list[RenderedSequence]:
    """Render consecutive scenes (e.g. a fixed validation set) into memory, in order. With
    ``in_subprocess`` the GL context lives in a short-lived worker process, so the caller never
    holds one (it may fork DataLoader workers afterwards)."""
    ds = SceneStream(cfg, resolution, first_scene=scene_indices.start,
                     num_scenes=len(scene_indices), renderer=renderer, codec=codec, rank=0,
                     world=1)
    if not in_subprocess:
        return list(ds)
    loader = DataLoader(ds, batch_size=None, num_workers=1, collate_fn=_identity,
                        multiprocessing_context=worker_context(renderer))
    # a worker that dies is replaced after the scenes already rendered (:mod:`.restarting`)
    return list(RestartingPasses(loader, "validation scene renderer"))
