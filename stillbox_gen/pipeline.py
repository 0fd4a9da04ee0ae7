"""Pure planning and per-scene/per-shard generation: sample -> mesh -> render -> write.

The renderer is passed in (``render.Renderer`` protocol), so the pipeline runs with a fake in
tests. Scene i depends only on ``(config.seed, i)`` (see :mod:`seeding`). :func:`render_frames`
is THE scene -> meshes -> frames step: :func:`generate_shard` writes what it yields, and
:func:`stillbox_gen.stream.render_scene` keeps it in memory, so streamed frames are the disk's
by construction.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .core.config import GeneratorConfig
from .core.splits import SPLITS, SceneSplits
from .dataset import index
from .dataset.writer import ShardWriter, shard_is_complete
from .world.geometry import intrinsics_from_fov
from .world.materials import sample_materials
from .world.scene import Scene, SceneError, SceneJob, sample_scenes
from .world.seeding import scene_rngs
from .world.textures import TextureBank
from .world.trajectory import Motion, sample_motion

SAMPLE_BATCH = 32  #: scenes generate_shard samples at once (build_scenes; specs are small)


@dataclass(frozen=True)
class SceneSpec:
    """Everything random about one scene, drawn from ``(seed, scene_index)``."""

    scene_index: int
    motion: Motion
    scene: Scene


@dataclass(frozen=True)
class ShardResult:
    shard_index: int
    frames: int
    bytes_written: int
    seconds: float
    renderer: dict | None = None  # the renderer's describe(): backend and GL strings


@dataclass(frozen=True, eq=False)
class SceneFrames:
    """One scene rendered at one resolution (square, ``resolution`` px), before any codec.

    poses ``(N, 4, 4) float64`` T_world_cam (world = frame 0's camera); K ``(3, 3) float64``;
    rgb ``(N, H, W, 3) uint8``; depth ``(N, H, W) float32`` planar z-depth, metres (0 = no hit).
    extras: ``output.outputs`` -> array (docs/format.md, "Extra outputs"): ``"flow"`` ``(N - 1,
    H, W, 2) float32`` to the next frame, ``"normals"`` ``(N, H, W, 3) float32`` camera frame,
    ``"instances"`` ``(N, H, W) uint16``; empty without them.
    """

    spec: SceneSpec
    resolution: int
    K: np.ndarray
    poses: np.ndarray
    rgb: np.ndarray
    depth: np.ndarray
    extras: dict = field(default_factory=dict)


def build_scene(cfg: GeneratorConfig, scene_index: int, bank: TextureBank) -> SceneSpec:
    """Draw scene ``scene_index``: motion first, then the texture palette, then the scene,
    then (from their own stream) the primitives' materials."""
    (spec,) = build_scenes(cfg, [scene_index], bank)
    if isinstance(spec, SceneError):
        raise spec
    return spec


def build_scenes(cfg: GeneratorConfig, scene_indices, bank: TextureBank
                 ) -> list[SceneSpec | SceneError]:
    """:func:`build_scene` of each index, sampled as one batch (``world.scene.sample_scenes``:
    the same scenes): its SceneSpec, or the SceneError :func:`build_scene` would raise."""
    m = cfg.materials
    motions, jobs = [], []
    for i in scene_indices:
        rngs = scene_rngs(cfg.seed, i)
        motion = sample_motion(rngs.motion, cfg.trajectory)
        palette = bank.palette(rngs.texture, cfg.scene.textures_per_scene,
                               procedural=m.mode == "matte" or m.procedural_textures)
        motions.append(motion)  # materials: their own stream, drawn once the count is known
        jobs.append(SceneJob(rngs.scene, motion.path_end(), palette, rngs.texture,
                             lambda n, r=rngs.material: sample_materials(r, m, n)))
    scenes = sample_scenes(cfg.scene, jobs)
    return [s if isinstance(s, SceneError) else SceneSpec(i, motion, s)
            for i, motion, s in zip(scene_indices, motions, scenes, strict=True)]


def render_frames(cfg: GeneratorConfig, scene_index: int, bank: TextureBank, renderer,
                  resolutions: tuple[int, ...],
                  spec: SceneSpec | SceneError | None = None) -> Iterator[SceneFrames]:
    """Draw scene ``scene_index``, build what the renderer draws once and render every frame
    at each of ``resolutions`` in turn (one :class:`SceneFrames` per resolution, in that
    order): matte scenes as merged world-frame meshes (format 3's frames), scenes with
    materials as draws of cached mesh templates (:mod:`stillbox_gen.world.instances`).
    ``spec``: :func:`build_scenes`'s item (None: drawn here; a SceneError is raised here)."""
    if spec is None:
        spec = build_scene(cfg, scene_index, bank)
    elif isinstance(spec, SceneError):
        raise spec
    meshes = scene_geometry(cfg, spec)  # the same object for every frame: renderers cache on it
    outputs = cfg.output.outputs
    labels = None  # the id/normal pass's mesh, built once per scene like the meshes
    if "normals" in outputs or "instances" in outputs:
        from .world.label_mesh import instance_mesh
        from .world.meshes import scene_meshes

        # the merged world-frame meshes (the label pass's own layout), in both modes
        labels = instance_mesh(spec.scene, meshes if isinstance(meshes, dict)
                               else scene_meshes(spec.scene))
    poses = spec.motion.poses()
    for r in resolutions:
        K = intrinsics_from_fov(r, r, cfg.render.hfov_deg)
        rgb, depth = renderer.render_sequence(meshes, poses, K, r, r)
        yield SceneFrames(spec, r, K, poses, rgb, depth,
                          extra_outputs(outputs, renderer, labels, depth, poses, K, r))


def extra_outputs(outputs, renderer, labels, depth, poses, K, size: int) -> dict:
    """:class:`SceneFrames` ``extras`` of one scene at one size: flow from the rendered
    ``depth`` and the poses on the CPU (:mod:`world.flow`), normals and ids from the
    renderer's id/normal pass of ``labels`` (``world.label_mesh.InstanceMesh``)."""
    out = {}
    if "flow" in outputs:
        from .world.flow import sequence_flow

        out["flow"] = sequence_flow(depth, K, poses)
    if labels is not None:
        normals, ids = renderer.render_labels(labels, poses, K, size, size)
        out.update({"normals": normals, "instances": ids})
    return {k: out[k] for k in outputs}


def scene_geometry(cfg: GeneratorConfig, spec: SceneSpec):
    """What a renderer draws for ``spec``: ``texture id -> MeshData`` in matte mode, else a
    ``world.instances.SceneDraws`` whose cube map is seen from the middle of the path."""
    if cfg.materials.mode == "matte":
        from .world.meshes import scene_meshes

        return scene_meshes(spec.scene)
    from .world.instances import scene_draws

    return scene_draws(spec.scene, cfg.materials, 0.5 * spec.motion.path_end())


# ----------------------------------------------------------------------------- planning


def scene_counts(cfg: GeneratorConfig) -> dict[int, int]:
    """Scenes per resolution: ``cfg.scene_counts`` aligned with resolutions, else num_scenes."""
    res = cfg.render.resolutions
    if cfg.scene_counts:
        return {r: int(n) for r, n in zip(res, cfg.scene_counts, strict=True)}
    return {r: cfg.num_scenes for r in res}


def scene_splits(cfg: GeneratorConfig) -> SceneSplits:
    """The split of every scene index (:mod:`splits`: by scene, then sharded per split)."""
    return SceneSplits(cfg.output.split_fractions)


def split_shards(cfg: GeneratorConfig) -> dict[str, range]:
    """Shard indices of each split, numbered over the largest resolution's scenes: the train
    shards first, then val, then test. At a smaller resolution each split uses a prefix of its
    range (:func:`shards_at`), so a shard name holds the same scenes at every resolution."""
    per = cfg.output.scenes_per_shard
    counts = scene_splits(cfg).counts(cfg.num_scenes)
    out, start = {}, 0
    for split in SPLITS:
        n = -(-counts[split] // per)
        out[split] = range(start, start + n)
        start += n
    return out


def shards_at(cfg: GeneratorConfig, resolution: int) -> dict[str, range]:
    """Shard indices that hold scenes at ``resolution``, per split."""
    per = cfg.output.scenes_per_shard
    counts = scene_splits(cfg).counts(scene_counts(cfg)[resolution])
    return {s: range(rg.start, rg.start + -(-counts[s] // per))
            for s, rg in split_shards(cfg).items()}


def shard_count(cfg: GeneratorConfig, resolution: int) -> int:
    """Number of shard folders at ``resolution``."""
    return sum(len(rg) for rg in shards_at(cfg, resolution).values())


def _place(cfg: GeneratorConfig, shard_index: int) -> tuple[str, int] | None:
    """``(split, position of the shard in its split)``, or None for an index past the plan."""
    for split, rg in split_shards(cfg).items():
        if shard_index in rg:
            return split, shard_index - rg.start
    return None


def shard_scene_count(cfg: GeneratorConfig, shard_index: int, resolution: int) -> int:
    """``len(shard_scenes(...))`` by arithmetic (O(1), whatever the shard size)."""
    place = _place(cfg, shard_index)
    if place is None:
        return 0
    split, j = place
    per = cfg.output.scenes_per_shard
    n = scene_splits(cfg).counts(scene_counts(cfg)[resolution])[split]
    return max(0, min((j + 1) * per, n) - j * per)


def shard_scenes(cfg: GeneratorConfig, shard_index: int, resolution: int) -> list[int]:
    """Global scene indices of shard ``shard_index`` at ``resolution``, ascending; the position
    in this list is the scene's position in the shard (file names, ``metadata.json``). May be
    empty. At a smaller resolution the list is a prefix of the largest one's."""
    place = _place(cfg, shard_index)
    if place is None:
        return []
    split, j = place
    per, splits = cfg.output.scenes_per_shard, scene_splits(cfg)
    return [splits.nth(split, j * per + k)
            for k in range(shard_scene_count(cfg, shard_index, resolution))]


def shard_resolutions(cfg: GeneratorConfig, shard_index: int) -> tuple[int, ...]:
    """The resolutions that have scenes in shard ``shard_index``, in config order."""
    return tuple(r for r in cfg.render.resolutions
                 if shard_scene_count(cfg, shard_index, r) > 0)


def total_shards(cfg: GeneratorConfig) -> int:
    """Shards of the run (the largest resolution has every one)."""
    return sum(len(rg) for rg in split_shards(cfg).values())


# The plan is never listed: shards are numbered by ranges, and everything below walks them
# lazily or counts them by arithmetic, so planning memory does not grow with the scene count
# (10**12 scenes used to build 2 * 10**10 tuples before the first shard). docs/safety.md,
# "Resources".


def all_shards(cfg: GeneratorConfig) -> Iterator[tuple[int, tuple[int, ...]]]:
    """``(shard_index, resolutions that have scenes in it)`` for every shard of the run, in
    order, lazily."""
    at = {r: shards_at(cfg, r) for r in cfg.render.resolutions}
    for split, rg in split_shards(cfg).items():
        for i in rg:
            yield i, tuple(r for r in cfg.render.resolutions if i in at[r][split])


def pending_shards(cfg: GeneratorConfig, out: Path) -> Iterator[tuple[int, tuple[int, ...]]]:
    """``(shard_index, resolutions still missing)`` for every incomplete shard, in order,
    lazily (each shard's folder is looked at when the shard is drawn)."""
    for s, res in all_shards(cfg):
        missing = tuple(r for r in res if not shard_is_complete(out, r, index.shard_name(s)))
        if missing:
            yield s, missing


def complete_shards(cfg: GeneratorConfig, out: Path, resolution: int) -> Iterator[int]:
    """Indices of this run's shards already published at ``resolution``, read from the
    folder (O(folders on disk), never by walking the plan), in folder order."""
    try:
        entries = os.scandir(Path(out) / str(resolution))
    except (FileNotFoundError, NotADirectoryError):
        return
    with entries:
        for e in entries:
            name = e.name
            if not (name.isascii() and name.isdigit()) or index.shard_name(int(name)) != name:
                continue
            s = int(name)
            if shard_scene_count(cfg, s, resolution) and shard_is_complete(out, resolution, name):
                yield s


@dataclass(frozen=True)
class PlanCounts:
    """What is left of a run: ``shards`` of the run, ``complete`` (published at every
    resolution they have: skipped), ``frames`` still to render (all resolutions)."""

    shards: int
    complete: int
    frames: int

    @property
    def pending(self) -> int:
        return self.shards - self.complete


def plan_counts(cfg: GeneratorConfig, out: Path) -> PlanCounts:
    """:class:`PlanCounts` of the run of ``cfg`` into ``out``: O(1) in the scene count for a
    fresh run, O(shards on disk) for a resumed one; memory O(1) either way."""
    n = cfg.trajectory.num_frames
    counts = scene_counts(cfg)
    frames = sum(c * n for c in counts.values())
    for r in cfg.render.resolutions:
        frames -= sum(shard_scene_count(cfg, s, r) * n for s in complete_shards(cfg, out, r))
    top = next(r for r in cfg.render.resolutions if counts[r] == max(counts.values()))
    complete = sum(
        all(shard_is_complete(out, r, index.shard_name(s)) for r in shard_resolutions(cfg, s))
        for s in complete_shards(cfg, out, top))
    return PlanCounts(total_shards(cfg), complete, frames)


# ----------------------------------------------------------------------------- generation


def generate_shard(
    cfg: GeneratorConfig,
    shard_index: int,
    resolutions: tuple[int, ...],
    out: Path,
    renderer,
    bank: TextureBank,
    on_scene: Callable[[int], None] | None = None,
) -> ShardResult:
    """Render and publish shard ``shard_index`` at each of ``resolutions``.

    Each scene's meshes are built once and reused for all frames and resolutions
    (:func:`render_frames`). Frames go to the staging area; each resolution's shard is
    published atomically when complete. ``on_scene(frames)`` is called after each scene
    (progress).
    """
    t0 = time.perf_counter()
    o = cfg.output
    name = index.shard_name(shard_index)
    writers = {r: ShardWriter(out, r, name, o) for r in resolutions}
    entries: dict[int, list[dict]] = {r: [] for r in resolutions}
    scenes = {r: shard_scenes(cfg, shard_index, r) for r in resolutions}
    positions = {r: {i: pos for pos, i in enumerate(scenes[r])} for r in resolutions}
    frames = 0
    order = max(scenes.values(), key=len)  # the others are prefixes of it
    specs: list = []  # the rest of the current batch, sampled together (build_scenes)
    for n, scene_index in enumerate(order):
        specs = specs or build_scenes(cfg, order[n:n + SAMPLE_BATCH], bank)[::-1]
        spec = specs.pop()
        here = tuple(r for r in resolutions if scene_index in positions[r])
        done_here, description = 0, None
        for fr in render_frames(cfg, scene_index, bank, renderer, here, spec):
            if description is None:  # the same at every resolution: built once, shared
                description = fr.spec.scene.to_dict()
            pos, r, motion = positions[fr.resolution][scene_index], fr.resolution, fr.spec.motion
            writers[r].write_frames(pos, fr.rgb, fr.depth)
            for output, arrays in fr.extras.items():
                for k, a in enumerate(arrays):
                    writers[r].write_extra(output, pos, k, a)
            done_here += len(fr.poses)
            entries[r].append(
                index.scene_entry(
                    scene_pos=pos,
                    num_frames=len(fr.poses),
                    image_ext=o.image_format,
                    depth_ext=o.depth_format,
                    velocity=motion.velocity,
                    angular_velocity=motion.angular_velocity,
                    time_step=motion.time_step,
                    poses=fr.poses,
                    quaternions=motion.quaternions(),
                    intrinsics=fr.K,
                    scene_index=scene_index,
                    seed=cfg.seed,
                    scene=description,
                    outputs=o.outputs,
                )
            )
        frames += done_here
        if on_scene is not None:
            on_scene(done_here)
    written = 0
    for r in resolutions:
        meta = index.shard_metadata(
            hfov_deg=cfg.render.hfov_deg,
            resolution=r,
            scenes=entries[r],
            extra_args=_original_args(cfg),
        )
        writers[r].publish(meta)
        written += writers[r].bytes_written
    describe = getattr(renderer, "describe", None)
    return ShardResult(shard_index, frames, written, time.perf_counter() - t0,
                       describe() if describe is not None else None)


def _original_args(cfg: GeneratorConfig) -> dict:
    """Extra ``metadata.json["args"]`` keys mirroring the original generator's arguments."""
    t = cfg.trajectory
    return {
        "length": t.num_frames,
        "time_step": t.time_step,
        "displacement": list(t.displacement_range),
        "rotation": t.rotation,
        "generator": "stillbox",
    }
