"""Scenes rendered into memory, the generator side of streaming (no torch, no files).

Scene ``i`` of a config is the scene ``stillbox-gen generate`` writes as scene ``i``, made by
the same code (:func:`stillbox_gen.pipeline.render_frames`) and, with ``codec="disk"``
(default), its RGB passed through the writer's encoder
(:func:`stillbox_gen.dataset.writer.encode_image`) and decoded as
:func:`stillbox_gen.dataset.decode.load_image` does, so a rendered frame equals the
on-disk frame bit for bit. Depth is the rendered float32 array itself, as the lossless files
(``.npy``, ``.exr`` with ZIP or no compression) hold it; files written with
``exr_compression="pxr24"`` differ from it by < 1.5e-5 relative.

:func:`render_scene` gives a :class:`RenderedSequence`, which has the reading interface of
:class:`stillbox_gen.dataset.index.Sequence` (``load_image``, ``load_depth``, ``poses``,
``intrinsics``, ``relative_pose``, ``displacement``, ``length``, ...) with the frames in
memory. The torch ``IterableDataset`` that renders scenes inside DataLoader workers is the
trainer's (:class:`trainer.data.stream.SceneStream`): this package never imports torch.

A process that already loaded OpenGL (it rendered something) must not fork renderer workers:
a forked child's EGL/OSMesa initialisation hangs. :func:`worker_context` gives the
multiprocessing context to start such workers with (``"spawn"`` then, the fast default fork
otherwise).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass

import numpy as np

from . import gl
from .core.config import GeneratorConfig, OutputConfig
from .dataset import index
from .dataset.index import SequenceQueries
from .dataset.writer import encode_image
from .pipeline import render_frames

CODECS = ("disk", "raw")


@dataclass(frozen=True, eq=False)
class RenderedSequence(SequenceQueries):
    """One scene rendered in memory, with the reading interface of ``index.Sequence``.

    images ``(N, H, W, 3) uint8`` RGB (after the codec round trip with ``codec="disk"``);
    depths ``(N, H, W) float32`` planar z-depth, metres; poses ``(N, 4, 4) float64``
    T_world_cam (world = frame 0's camera); intrinsics ``(3, 3) float64``; velocity ``(3,)``
    m/s (world); angular_velocity ``(3,)`` rad/s; resolution ``(W, H)``. ``shard`` is
    ``"stream"`` and ``position`` the scene index (there are no files).
    """

    images: np.ndarray
    depths: np.ndarray
    poses: np.ndarray
    intrinsics: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    time_step: float
    hfov_deg: float
    resolution: tuple[int, int]
    scene_index: int
    seed: int
    scene: dict | None
    shard: str = "stream"

    @property
    def position(self) -> int:
        return self.scene_index

    @property
    def length(self) -> int:
        return len(self.images)

    def load_image(self, k: int) -> np.ndarray:
        """``(H, W, 3) uint8`` RGB of frame k (a fresh, writable copy, like a file read)."""
        return self.images[k].copy()

    def load_depth(self, k: int) -> np.ndarray:
        """``(H, W) float32`` z-depth of frame k in metres (a fresh, writable copy)."""
        return self.depths[k].copy()


def codec_round_trip(rgb: np.ndarray, output: OutputConfig) -> np.ndarray:
    """``(H, W, 3) uint8`` -> the same image after writing it as the writer does and reading
    it as the reader does (PNG is lossless: returned unchanged)."""
    if output.image_format == "png":
        return rgb
    from PIL import Image

    data = encode_image(rgb, output)
    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im.convert("RGB"))


def render_scene(cfg: GeneratorConfig, scene_index: int, bank, renderer,
                 resolution: int | None = None, codec: str = "disk") -> RenderedSequence:
    """Render scene ``scene_index`` of ``cfg`` at ``resolution`` (default: the first of
    ``cfg.render.resolutions``) as the generator would (see the module docstring)."""
    if codec not in CODECS:
        raise ValueError(f"codec must be one of {CODECS}, got {codec!r}")
    r = int(resolution or cfg.render.resolutions[0])
    (fr,) = render_frames(cfg, scene_index, bank, renderer, (r,))
    spec, rgb, depth = fr.spec, fr.rgb, fr.depth
    if codec == "disk":
        rgb = np.stack([codec_round_trip(x, cfg.output) for x in rgb])
    rgb, depth = np.ascontiguousarray(rgb, np.uint8), np.ascontiguousarray(depth, np.float32)
    rgb.setflags(write=False)
    depth.setflags(write=False)
    # metadata.json stores JSON: round-trip the description so it compares equal to disk's
    scene = json.loads(index.dumps(spec.scene.to_dict()))
    return RenderedSequence(
        images=rgb, depths=depth, poses=fr.poses, intrinsics=fr.K,
        velocity=np.asarray(spec.motion.velocity, np.float64),
        angular_velocity=np.asarray(spec.motion.angular_velocity, np.float64),
        time_step=float(spec.motion.time_step), hfov_deg=float(cfg.render.hfov_deg),
        resolution=(r, r), scene_index=int(scene_index), seed=int(cfg.seed), scene=scene)


def worker_context(renderer: str = "gl") -> str | None:
    """``multiprocessing_context`` for DataLoaders whose workers render with ``renderer``:
    ``"spawn"`` when they use GL and this process has loaded GL (:func:`stillbox_gen.gl.loaded`:
    forked children of a GL process hang), else None (the default fork, much faster to start)."""
    return "spawn" if renderer != "fake" and gl.loaded() else None
