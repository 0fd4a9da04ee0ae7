"""Tests of trainer.data.sequences: windows, poses, resizing, flips, footage folders."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from fixtures import write_box_root, write_footage_folder

from stillbox_gen.dataset.index import DatasetError
from stillbox_gen.world.geometry import scale_intrinsics
from trainer import geometry as G
from trainer.data.pairs import images_to_float
from trainer.data.sequences import FolderSequences, StillboxSequences, open_sequences
from trainer.geometry import gt_relative_poses
from trainer.methods.photometric import photometric_loss


@pytest.fixture(scope="module")
def fake_root(tmp_path_factory):
    return write_box_root(tmp_path_factory.mktemp("seq") / "fake", n_scenes=3, n_frames=5)


def _warp_error(s, tgt: int, src: int) -> float:
    """Photometric L1 of frame ``src`` warped into ``tgt`` with the sample's GT depth/pose."""
    imgs = images_to_float(s.imgs).double()
    T = gt_relative_poses(s.poses[None].double(), torch.tensor([tgt]))[0]
    w, v = G.inverse_warp(imgs[src][None], s.depth[tgt][None].double(), T[src][None],
                          s.K[None].double())
    return float(photometric_loss(w, imgs[tgt][None], v, alpha=0.0))


def test_windows_shapes_and_window_local_poses(fake_root):
    ds = StillboxSequences(fake_root, "train", seq_length=3, gap=1)
    assert len(ds) == 2 * 3  # 2 train scenes x (5 - 2) windows
    ds2 = StillboxSequences(fake_root, "train", seq_length=3, gap=2)
    assert len(ds2) == 2 * 1
    s = ds[1]
    assert s.imgs.shape == (3, 3, 64, 64) and s.imgs.dtype == torch.uint8
    assert s.poses.shape == (3, 4, 4) and torch.allclose(s.poses[0], torch.eye(4), atol=1e-6)
    assert s.depth.numel() == 0 and int(s.tgt) == 1 and int(s.ref) == 0
    assert bool(s.has_rotation) and bool(s.has_translation)
    # poses are the window's slice of the sequence, re-expressed in its first frame
    seq = ds.seqs[0]
    want = np.linalg.inv(seq.poses[1]) @ seq.poses[3]
    np.testing.assert_allclose(s.poses[2].numpy(), want, atol=1e-5)
    assert s.key.tolist() == [0, 1, 1]
    assert len(ds[len(ds) + 1].imgs) == 3  # StepSampler indices wrap around


def test_training_draws_are_deterministic_and_valid(fake_root):
    ds = StillboxSequences(fake_root, "train", seq_length=5, train=True, seed=3)
    pairs = [(int(ds[i].tgt), int(ds[i].ref)) for i in range(40)]
    assert all(t != r and 0 <= t < 5 and 0 <= r < 5 for t, r in pairs)
    assert len(set(pairs)) > 5  # random per sample
    again = StillboxSequences(fake_root, "train", seq_length=5, train=True, seed=3)
    assert [(int(again[i].tgt), int(again[i].ref)) for i in range(40)] == pairs


def test_flips_keep_the_geometry_consistent(fake_root):
    """A flipped sample's images, K, poses and depth still agree (GT warp stays exact)."""
    ds = StillboxSequences(fake_root, "train", 3, train=True, seed=0, with_depth=True)
    flipped = plain = 0
    for i in range(16):
        s = ds[i]
        is_flipped = float(s.K[0, 2]) != 32.0
        flipped += is_flipped
        plain += not is_flipped
        assert _warp_error(s, 1, 0) < 0.008 and _warp_error(s, 1, 2) < 0.008
        if is_flipped:
            assert float(s.K[0, 2]) == pytest.approx(63 - 32.0)
    assert flipped and plain


def test_resizing_scales_k_with_pixel_centres(fake_root):
    ds = StillboxSequences(fake_root, "val", 3, image_size=(32, 48), with_depth=True)
    s = ds[0]
    assert s.imgs.shape == (3, 3, 32, 48) and s.depth.shape == (3, 1, 32, 48)
    K = scale_intrinsics(ds.seqs[0].intrinsics, 48 / 64, 32 / 64)
    np.testing.assert_allclose(s.K.numpy(), K, rtol=1e-6)
    assert _warp_error(s, 1, 0) < 0.03  # still a consistent camera after resizing


def test_footage_folder_with_and_without_orientation(fake_root, tmp_path):
    root = write_footage_folder(tmp_path / "footage", fake_root)
    ds = open_sequences(root, "train", 3)
    assert isinstance(ds, FolderSequences) and len(ds) == 6
    s, ref = ds[0], StillboxSequences(fake_root, "train", 3)[0]
    assert bool(s.has_rotation) and not bool(s.has_translation)
    assert torch.isnan(s.poses[:, :3, 3]).all()
    assert torch.allclose(s.poses[:, :3, :3], ref.poses[:, :3, :3], atol=1e-5)
    assert torch.equal(s.imgs, ref.imgs) and torch.allclose(s.K, ref.K)
    # relative GT rotations survive the unknown translation
    T = gt_relative_poses(s.poses[None], torch.tensor([1]))
    assert torch.isfinite(T[..., :3, :3]).all()
    with pytest.raises(DatasetError):
        open_sequences(root, "train", 3, with_depth=True)

    bare = write_footage_folder(tmp_path / "bare", fake_root, with_orientation=False)
    s2 = FolderSequences(bare, "val", 3)[0]
    assert not bool(s2.has_rotation) and torch.allclose(s2.poses[:, :3, :3], torch.eye(3))


def test_missing_camera_file_is_a_dataset_error(fake_root, tmp_path):
    root = write_footage_folder(tmp_path / "f", fake_root)
    (root / "scene_0000" / "cam.txt").unlink()
    with pytest.raises(DatasetError, match="cam.txt"):
        FolderSequences(root, "train", 3)


def test_from_sequences_equals_the_root_dataset(fake_root):
    from stillbox_gen.dataset.index import open_resolution_root

    a = StillboxSequences(fake_root, "train", 3, train=True, seed=2)
    b = StillboxSequences.from_sequences(open_resolution_root(fake_root).sequences("train"), 3,
                                         train=True, seed=2)
    assert len(a) == len(b)
    for i in (0, 4):
        sa, sb = a[i], b[i]
        assert torch.equal(sa.imgs, sb.imgs) and torch.equal(sa.poses, sb.poses)
        assert int(sa.tgt) == int(sb.tgt) and int(sa.ref) == int(sb.ref)
