"""Pairs, target normalisation (fixed / varying speed, gap 0, swap, flips), sampler, layout."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from trainer.data.pairs import (
    EvalPairs,
    StepSampler,
    TrainPairs,
    chw_to_hwc,
    hwc_to_chw,
    load_sequences,
    normalized_target,
)


@pytest.fixture(scope="module")
def seqs(fake_root):
    s = load_sequences(str(fake_root), "train")
    assert [round(q.displacement(0, 1), 6) for q in s[:2]] == [0.1, 0.05]
    return s


def test_normalized_target_hand_cases():
    depth = np.array([[10.0, 40.0]], dtype=np.float32)
    # fixed speed 0.1 m/frame, gap 2: the 2017 rescale depth * shift / gap = depth * 3 / 2
    close = np.testing.assert_allclose
    close(normalized_target(depth, 0.2, 0.3, 100.0), [[15.0, 60.0]], rtol=1e-6)
    # gap 1 at 0.1 m/frame: 10 * 3 = 30, 40 * 3 = 120 -> clipped to 100
    close(normalized_target(depth, 0.1, 0.3, 100.0), [[30.0, 100.0]], rtol=1e-6)
    # gap 0 (no displacement): infinitely far, max_depth everywhere
    np.testing.assert_array_equal(normalized_target(depth, 0.0, 0.3, 100.0), [[100.0, 100.0]])


def test_pairs_fixed_and_varying_speed(seqs):
    ds = EvalPairs(seqs, frame_shift=3)
    fixed, slow = seqs[0], seqs[1]
    s = ds._make(fixed, 0, 2)  # 0.1 m/frame, gap 2 -> x 1.5
    expected = np.clip(fixed.load_depth(2) * 1.5, 0, 100)
    np.testing.assert_allclose(s.target.numpy(), expected, rtol=1e-5)
    assert float(s.displacement) == pytest.approx(0.2)
    s = ds._make(slow, 1, 4)  # 0.05 m/frame, gap 3 -> 0.15 m -> x 2
    expected = np.clip(slow.load_depth(4) * 2.0, 0, 100)
    np.testing.assert_allclose(s.target.numpy(), expected, rtol=1e-5)
    np.testing.assert_array_equal(s.depth.numpy(), slow.load_depth(4))
    s = ds._make(slow, 2, 2)
    assert float(s.target.min()) == float(s.target.max()) == 100.0


def test_order_swap_uses_depth_of_second_frame(seqs):
    ds = EvalPairs(seqs, frame_shift=3)
    q = seqs[0]
    s = ds._make(q, 3, 0)  # swapped order: the second input is frame 0
    np.testing.assert_array_equal(s.tgt.numpy(), hwc_to_chw(q.load_image(0)).numpy())
    np.testing.assert_array_equal(s.depth.numpy(), q.load_depth(0))
    np.testing.assert_allclose(s.T_ref_tgt.numpy(), q.relative_pose(3, 0), atol=1e-6)
    # frame 0 is 0.3 m *behind* frame 3: the translation points backwards (z < 0)
    assert float(s.T_ref_tgt[2, 3]) < 0 and float(s.displacement) == pytest.approx(0.3)


def _reproject(depth, K, T, u, v):
    p = depth[v, u] * np.linalg.inv(K) @ np.array([u, v, 1.0])
    q = K @ (T[:3, :3] @ p + T[:3, 3])
    return q[:2] / q[2]


@pytest.mark.parametrize("hflip,vflip", [(True, False), (False, True), (True, True)])
def test_flips_keep_geometry_consistent(fake_rot_root, hflip, vflip):
    q = load_sequences(str(fake_rot_root), "train")[0]
    assert q.angular_speed > 0
    ds = EvalPairs([q], frame_shift=3)
    a, b = ds._make(q, 0, 3), ds._make(q, 0, 3, hflip, vflip)
    dims = [d for d, on in ((-1, hflip), (-2, vflip)) if on]
    np.testing.assert_array_equal(b.ref.numpy(), a.ref.flip(dims).numpy())
    np.testing.assert_array_equal(b.depth.numpy(), a.depth.flip(dims).numpy())
    np.testing.assert_array_equal(b.target.numpy(), a.target.flip(dims).numpy())
    ta, tb = a.T_ref_tgt.double().numpy(), b.T_ref_tgt.double().numpy()
    sign = np.array([-1.0 if hflip else 1.0, -1.0 if vflip else 1.0, 1.0])
    np.testing.assert_allclose(tb[:3, 3], ta[:3, 3] * sign, atol=1e-6)  # displacement sign
    # A pixel's correspondence in the first frame must be the mirror of the unflipped one.
    W = H = 64
    u, v = 10, 50
    ua, va = _reproject(a.depth.double().numpy(), a.K.double().numpy(), ta, u, v)
    ub_px = W - 1 - u if hflip else u
    vb_px = H - 1 - v if vflip else v
    ub, vb = _reproject(b.depth.double().numpy(), b.K.double().numpy(), tb, ub_px, vb_px)
    assert ub == pytest.approx(W - 1 - ua if hflip else ua, abs=1e-3)
    assert vb == pytest.approx(H - 1 - va if vflip else va, abs=1e-3)


def test_train_pairs_draws(seqs):
    ds = TrainPairs(seqs, frame_shift=3, seed=0)
    assert len(ds) == sum(q.length for q in seqs)
    samples = [ds[k] for k in range(0, 600, 3)]
    gaps = {int(s.gap) for s in samples}
    assert gaps <= set(range(7)) and {0, 3, 5} <= gaps
    tz = [float(s.T_ref_tgt[2, 3]) for s in samples if int(s.gap) > 0]
    assert min(tz) < 0 < max(tz)  # both orders occur
    tx = [float(s.T_ref_tgt[0, 3]) * float(s.T_ref_tgt[2, 3]) for s in samples if int(s.gap) > 0]
    assert min(tx) < 0 < max(tx)  # flipped and unflipped x occur
    a, b = ds[17], ds[17]  # deterministic per index
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert not torch.equal(ds[17].ref, ds[17 + len(ds)].ref) or int(ds[17].gap) != int(
        ds[17 + len(ds)].gap)  # next epoch redraws (same scene, new gap/frames)


def test_train_pairs_exact_gaps(seqs):
    """min_gap >= 1: every pair has a gap in min..max exactly (none shortened at a scene's end,
    no gap 0), every allowed gap and both orders occur; the 2017 draw (min_gap 0) is unchanged
    by passing its defaults explicitly."""
    ds = TrainPairs(seqs, frame_shift=3, seed=0, min_gap=2, max_gap=5)
    samples = [ds[k] for k in range(400)]
    assert {int(s.gap) for s in samples} == {2, 3, 4, 5}
    for s in samples:  # the target is the second frame's depth at the pair's real displacement
        assert float(s.displacement) > 0 and torch.isfinite(s.target).all()
    tz = [float(s.T_ref_tgt[2, 3]) for s in samples]
    assert min(tz) < 0 < max(tz)
    old, same = TrainPairs(seqs, frame_shift=3, seed=0), TrainPairs(seqs, 3, seed=0, max_gap=6)
    for k in (0, 5, 77):
        assert all(torch.equal(x, y) for x, y in zip(old[k], same[k], strict=True))
    with pytest.raises(ValueError, match="training gaps 4..2"):
        TrainPairs(seqs, frame_shift=3, min_gap=4, max_gap=2)


def test_gap_range_is_checked_against_the_frame_shift():
    """max_gap 0 means 2 x frame_shift, so min_gap above that is a config error (one line at
    fit, exit 2), as is min_gap above an explicit max_gap or a negative gap."""
    from trainer.config import ConfigError, DataConfig
    from trainer.methods import run_config
    from trainer.methods.supervised import SupervisedOptions

    def cfg(shift, **gaps):
        return run_config("supervised", data=DataConfig(frame_shift=shift),
                          options=SupervisedOptions(**gaps))

    assert cfg(3, min_gap=6).validate() and cfg(4, min_gap=8).validate()
    with pytest.raises(ConfigError, match="min_gap=7 is above the largest training gap 6"):
        cfg(3, min_gap=7).validate()
    with pytest.raises(ConfigError, match="min_gap=5 is above the largest training gap 2"):
        cfg(3, min_gap=5, max_gap=2).validate()
    with pytest.raises(ConfigError, match="need >= 0"):
        cfg(3, max_gap=-1).validate()


def test_step_sampler_partition_and_resume():
    one = list(itertools.islice(iter(StepSampler(10, seed=1)), 40))
    r0 = list(itertools.islice(iter(StepSampler(10, seed=1, rank=0, world=2)), 20))
    r1 = list(itertools.islice(iter(StepSampler(10, seed=1, rank=1, world=2)), 20))
    assert one[0::2] == r0 and one[1::2] == r1
    assert sorted(x % 10 for x in one[:10]) == list(range(10))  # an epoch is a permutation
    assert [x // 10 for x in one[10:20]] == [1] * 10
    resumed = list(itertools.islice(iter(StepSampler(10, seed=1, start=13)), 27))
    assert resumed == one[13:]


def test_layout_round_trip():
    img = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    t = hwc_to_chw(img)
    assert tuple(t.shape) == (3, 5, 7) and t.dtype == torch.uint8
    np.testing.assert_array_equal(chw_to_hwc(t), img)
    batch = np.stack([img, img])
    assert tuple(hwc_to_chw(batch).shape) == (2, 3, 5, 7)
