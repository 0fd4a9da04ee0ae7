"""On-the-fly scenes (stillbox_gen.stream, trainer.data.streaming): streamed samples equal on-disk
samples, scenes are partitioned across workers and ranks without repeats, resume is exact,
and both methods train from a stream."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from fixtures import generate
from torch.utils.data import DataLoader

from stillbox_gen.core.config import GeneratorConfig
from stillbox_gen.core.presets import preset_config
from stillbox_gen.dataset.index import Dataset
from stillbox_gen.stream import worker_context
from trainer.config import ConfigError, DataConfig, TrainConfig
from trainer.data.pairs import TrainPairs
from trainer.data.stream import SceneStream, render_scenes
from trainer.data.streaming import (
    PairChunk,
    make_train_loader,
    parse_stream_spec,
    sequence_windows,
    train_datasets,
)
from trainer.methods import run_config

SMALL = ["--preset", "tiny", "--scenes", "3", "--frames", "4", "--scenes-per-shard", "3",
         "--resolutions", "32", "--seed", "5", "--set", "output.split_fractions=1,0,0"]


@pytest.fixture(scope="module")
def disk_and_stream(tmp_path_factory):
    """The same 3 scenes written by the generator (JPEG) and rendered by the stream."""
    out = generate(tmp_path_factory.mktemp("stream") / "ds", *SMALL)
    ds = Dataset(out)
    cfg = GeneratorConfig.from_dict(ds.config)
    disk = sorted(ds.root(32).sequences(), key=lambda s: s.scene_index)
    streamed = render_scenes(cfg, range(3), in_subprocess=True)
    return cfg, disk, streamed


def test_streamed_frames_equal_on_disk_bit_for_bit(disk_and_stream):
    cfg, disk, streamed = disk_and_stream
    assert cfg.output.image_format == "jpg"
    assert [s.scene_index for s in streamed] == [s.scene_index for s in disk] == [0, 1, 2]
    for a, b in zip(disk, streamed, strict=True):
        assert a.length == b.length == 4
        for k in range(a.length):
            np.testing.assert_array_equal(a.load_image(k), b.load_image(k))
            np.testing.assert_array_equal(a.load_depth(k), b.load_depth(k))
        for name in ("poses", "intrinsics", "velocity", "angular_velocity"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert (a.time_step, a.hfov_deg, a.resolution, a.seed) == \
            (b.time_step, b.hfov_deg, b.resolution, b.seed)
        assert a.scene == b.scene
        assert a.displacement(0, 3) == b.displacement(0, 3)


def test_raw_codec_differs_from_jpeg_round_trip(disk_and_stream):
    """The round trip matters: raw rendered pixels are not what the disk reader returns."""
    cfg, disk, _ = disk_and_stream
    raw = render_scenes(cfg, range(1), codec="raw", in_subprocess=True)[0]
    np.testing.assert_array_equal(raw.load_depth(1), disk[0].load_depth(1))
    assert not np.array_equal(raw.load_image(1), disk[0].load_image(1))
    err = np.abs(raw.load_image(1).astype(int) - disk[0].load_image(1).astype(int)).mean()
    assert err < 8  # JPEG q95 noise, not another image


def test_training_samples_equal_on_disk(disk_and_stream):
    """Supervised pairs and unsupervised windows from streamed scenes equal the on-disk ones."""
    _, disk, streamed = disk_and_stream
    a, b = TrainPairs(disk, frame_shift=1, seed=3), TrainPairs(streamed, frame_shift=1, seed=3)
    for i in range(len(a)):
        for x, y in zip(a[i], b[i], strict=True):
            torch.testing.assert_close(x, y, rtol=0, atol=0)
    a = sequence_windows(disk, 3, 1, train=True, seed=2, with_depth=True)
    b = sequence_windows(streamed, 3, 1, train=True, seed=2, with_depth=True)
    assert len(a) == len(b) == 3 * 2
    for i in range(len(a)):
        for x, y in zip(a[i], b[i], strict=True):
            torch.testing.assert_close(x, y, rtol=0, atol=0)


def _fake_cfg(frames: int = 3) -> GeneratorConfig:
    return preset_config("tiny").override({"trajectory.num_frames": frames,
                                           "render.resolutions": (16,)})


def _identity(x):
    return x


def _scene_ids(ds, workers: int) -> list[int]:
    loader = DataLoader(ds, batch_size=None, num_workers=workers, collate_fn=_identity,
                        multiprocessing_context=worker_context(ds.renderer_kind))
    return [s.scene_index for s in loader]


def test_two_workers_yield_every_scene_once():
    cfg = _fake_cfg()
    ds = SceneStream(cfg, first_scene=4, num_scenes=11, chunk_scenes=2, renderer="fake",
                     rank=0, world=1)
    ids = _scene_ids(ds, workers=2)
    assert len(ids) == 11 and sorted(ids) == list(range(4, 15))
    # two DDP ranks (in-process here): disjoint, and together every scene once
    r0, r1 = ([s.scene_index for s in SceneStream(cfg, num_scenes=11, chunk_scenes=2,
                                                  renderer="fake", rank=r, world=2)]
              for r in (0, 1))
    assert r0 == [0, 1, 4, 5, 8, 9] and r1 == [2, 3, 6, 7, 10]


def test_stream_resume_matches_uninterrupted():
    cfg = _fake_cfg(frames=4)
    make = PairChunk(frame_shift=1, max_depth=100.0, nominal=0.3, seed=0, swap=True, flips=True)

    def batches(skip: int, n: int, workers: int):
        ds = SceneStream(cfg, chunk_scenes=2, transform=make, renderer="fake", rank=0, world=1)
        it = iter(make_train_loader(ds, 3, workers, seed=0, start_step=skip))
        return [next(it) for _ in range(n)]

    for workers, skip in ((2, 3), (0, 3)):  # worker w of 2 made batches w, w + 2, ...
        full = batches(0, skip + 3, workers)
        resumed = batches(skip, 3, workers)
        for x, y in zip(full[skip:], resumed, strict=True):
            torch.testing.assert_close(x.ref, y.ref, rtol=0, atol=0)
            torch.testing.assert_close(x.T_ref_tgt, y.T_ref_tgt, rtol=0, atol=0)


def test_stream_spec_parsing(tmp_path, disk_and_stream):
    disk_json = disk_and_stream[1][0].shard_dir.parents[1] / "dataset.json"
    spec = parse_stream_spec("stream:stillbox-rot:resolution=32,val_scenes=3,"
                             "trajectory.angular_speed_range=[0,0.3],seed=7,renderer=fake")
    assert spec.resolution == 32 and spec.val_scenes == 3 and spec.renderer == "fake"
    g = spec.generator
    assert g.render.resolutions == (32,) and g.seed == 7
    assert g.trajectory.angular_speed_range == (0.0, 0.3) and g.trajectory.num_frames == 20
    f = tmp_path / "s.json"
    f.write_text(json.dumps({"preset": "tiny", "config": {"trajectory": {"num_frames": 5}},
                             "chunk_scenes": 3}))
    spec = parse_stream_spec(f"stream:{f}")
    assert spec.chunk_scenes == 3 and spec.generator.trajectory.num_frames == 5
    spec = parse_stream_spec(f"stream:{disk_json}")  # a dataset.json: its generator config
    assert spec.generator.seed == 5 and spec.resolution == 32
    for bad in ("stream:nope", "stream:tiny:val_scenes=0", "stream:tiny:render.hfov_deg=200",
                "stream:tiny:oops", "stream:tiny:resolution=8", "stream:tiny:resolution=x"):
        with pytest.raises(ConfigError):
            parse_stream_spec(bad)


@pytest.mark.parametrize("method,workers", [("supervised", 1), ("unsupervised", 0)])
def test_few_training_steps_from_a_stream(tmp_path, method, workers):
    """fit() on ``--data stream:...``: supervised with a rendering worker, unsupervised
    in-process (GL-free renderer to keep it short: pyrender equality is tested above)."""
    renderer = "fake"
    from trainer.loop import fit
    from trainer.methods import get_method

    opts = get_method(method).options_class()
    if method == "unsupervised":
        opts = dataclasses.replace(opts, num_scales=1)  # one warp scale: a faster step
    root = (f"stream:tiny:resolution=64,val_scenes=2,chunk_scenes=2,renderer={renderer},"
            "trajectory.num_frames=4")
    cfg = run_config(method=method, options=opts,
                    data=DataConfig(root=root, workers=workers, frame_shift=1),
                    train=TrainConfig(max_steps=2, batch_size=2, val_every=2, log_every=1,
                                      image_every=0, device="cpu")).validate()
    train, _ = train_datasets(get_method(method), cfg)
    assert isinstance(train, SceneStream) and train.first_scene == 2  # val scenes excluded
    results = fit(cfg, tmp_path / "run")
    assert (tmp_path / "run" / "last.pt").is_file()
    assert np.isfinite(results["abs_rel"])
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["data"]["root"] == root
