"""trainer.data.frames.StillboxFrames: one dict per frame; the extra outputs' keys are there
exactly when the dataset has them, with the documented shapes, dtypes and last-frame flow."""

from __future__ import annotations

import numpy as np
import torch
from fixtures import generate
from torch.utils.data import DataLoader

from trainer.datasets import StillboxFrames

SMALL = ["--preset", "tiny", "--scenes", "4", "--frames", "3", "--scenes-per-shard", "2",
         "--set", "output.split_fractions=0.5,0.25,0.25"]


def test_frames_with_extra_outputs(tmp_path):
    out = generate(tmp_path / "ds", *SMALL, "--outputs", "instances,flow", renderer="fake")
    ds = StillboxFrames(out / "64", "train")
    assert ds.outputs == ("flow", "instances") and len(ds) == 2 * 3
    batch = next(iter(DataLoader(ds, batch_size=3)))  # one scene's three frames
    assert set(batch) == {"rgb", "depth", "K", "T_world_cam", "key", "flow", "instances"}
    assert batch["flow"].shape == (3, 2, 64, 64) and batch["flow"].dtype == torch.float32
    assert batch["instances"].shape == (3, 64, 64) and batch["instances"].dtype == torch.int64
    assert torch.isfinite(batch["flow"][:2]).all()
    assert torch.isnan(batch["flow"][2]).all()  # the last frame has no next frame
    seq = ds.seqs[0]
    want = np.moveaxis(seq.load_extra("flow", 1), -1, 0)
    np.testing.assert_array_equal(batch["flow"][1].numpy(), want)
    np.testing.assert_array_equal(batch["T_world_cam"][1].numpy(), seq.poses[1].astype(np.float32))


def test_frames_without_extra_outputs(tiny_root):
    ds = StillboxFrames(tiny_root, "train")
    assert ds.outputs == ()
    sample = ds[0]
    assert set(sample) == {"rgb", "depth", "K", "T_world_cam", "key"}
    assert sample["rgb"].shape[0] == 3 and sample["rgb"].dtype == torch.uint8
