"""trainer.metrics against hand-computed values on tiny arrays, both scale modes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from trainer.metrics import (
    MetricAccumulator,
    depth_metrics,
    scale_from_displacement,
    scale_gt_median,
    scaled_metrics,
    valid_depth_mask,
)

GT = np.array([[1.0, 2.0], [4.0, 0.0]])  # the 0 is an invalid pixel
PRED = np.array([[2.0, 2.0], [2.0, 7.0]])


def test_hand_computed_metrics():
    valid = GT > 0
    m = depth_metrics(PRED, GT, valid)
    # valid pixels: (p, g) = (2, 1), (2, 2), (2, 4)
    assert m["abs_rel"] == pytest.approx((1 / 1 + 0 + 2 / 4) / 3)
    assert m["sq_rel"] == pytest.approx((1 / 1 + 0 + 4 / 4) / 3)
    assert m["rmse"] == pytest.approx(math.sqrt((1 + 0 + 4) / 3))
    assert m["rmse_log"] == pytest.approx(math.sqrt((math.log(2) ** 2 + 0 + math.log(2) ** 2) / 3))
    assert m["a1"] == pytest.approx(1 / 3)  # ratios 2, 1, 2
    assert m["a2"] == pytest.approx(1 / 3)  # 2 > 1.5625
    assert m["a3"] == pytest.approx(1 / 3)  # 1.25^3 = 1.953 < 2
    assert m["mae"] == pytest.approx(1.0)
    assert m["images"] == 1 and m["skipped_images"] == 0


def test_perfect_prediction_and_per_image_mean():
    gt = np.stack([GT, GT * 2])
    pred = gt.copy()
    pred[1] *= 1.1  # second image 10 % too far everywhere
    m = depth_metrics(pred, gt, gt > 0)
    assert m["abs_rel"] == pytest.approx((0 + 0.1) / 2)
    assert m["a1"] == pytest.approx(1.0)
    assert m["images"] == 2


def test_image_without_valid_pixels_is_skipped():
    gt = np.stack([GT, np.zeros_like(GT)])
    m = depth_metrics(np.ones_like(gt), gt, gt > 0)
    assert m["images"] == 1 and m["skipped_images"] == 1
    assert math.isfinite(m["abs_rel"])


def test_gt_median_scale():
    valid = torch.tensor(GT > 0)
    scaled = scale_gt_median(PRED * 3.0, GT, valid)
    # median(gt valid) = 2, median(pred valid) = 6 -> scaled pred = PRED
    np.testing.assert_allclose(scaled[0].numpy(), PRED)
    m = depth_metrics(scaled, GT, valid)
    assert m["abs_rel"] == pytest.approx((1 / 1 + 0 + 2 / 4) / 3)
    zero = scale_gt_median(np.zeros_like(PRED), GT, valid)  # no finite ratio: left unscaled
    assert torch.equal(zero, torch.zeros(1, 2, 2, dtype=zero.dtype))


def test_pose_scale_and_valid_mask():
    out = torch.full((2, 2, 2), 30.0)  # nominal-displacement depth
    d = torch.tensor([0.3, 0.15])  # real displacement per pair
    metric = scale_from_displacement(out, d, nominal=0.3)
    assert metric[0, 0, 0] == pytest.approx(30.0) and metric[1, 0, 0] == pytest.approx(15.0)
    gt = torch.tensor([[[10.0, 100.0], [101.0, 0.0]], [[10.0, 50.0], [51.0, -1.0]]])
    m = valid_depth_mask(gt, d, nominal=0.3, max_depth=100.0)
    # pair 1 moved half of D0: representable depths are halved (<= 50 m)
    expected = [[[True, True], [False, False]], [[True, True], [False, False]]]
    assert m.tolist() == expected
    assert valid_depth_mask(gt, None, max_depth=100.0)[0].tolist() == expected[0]


def test_accumulator_groups():
    acc = MetricAccumulator()
    gt = torch.tensor(np.stack([GT, GT, GT]))
    pred = gt * torch.tensor([1.0, 2.0, 1.0]).view(3, 1, 1)
    from trainer.metrics import per_image_metrics

    acc.add(per_image_metrics(pred, gt, gt > 0), groups=[0, 1, 0])
    assert acc.groups() == [0, 1]
    assert acc.result(0)["abs_rel"] == pytest.approx(0.0)
    assert acc.result(1)["abs_rel"] == pytest.approx(1.0)
    assert acc.result()["abs_rel"] == pytest.approx(1 / 3)


def test_scaled_metrics_known_answers():
    """THE protocol on known answers: DepthNet's output for D0 = 0.3 m of a pair 0.15 m apart
    is twice the depth; a wrong scale is fixed by gt_scale only; a per-sample nominal (a
    monocular net scaled by its pose network's |t|) scales each image; the mask keeps what the
    network can represent (gt * D0 / d <= max_depth)."""
    gt = torch.tensor(np.stack([GT, GT * 3]))
    disp = torch.tensor([0.15, 0.15], dtype=torch.float64)
    m = scaled_metrics(gt * 2, gt, disp, nominal=0.3, max_depth=100.0)
    for s in ("pose_scale", "gt_scale"):
        assert torch.allclose(m[s]["abs_rel"], torch.zeros(2, dtype=torch.float64))
        assert m[s]["valid_pixels"].tolist() == [3, 3]
    m = scaled_metrics(gt * 3, gt, disp, nominal=0.3)  # 1.5x too deep
    assert torch.allclose(m["pose_scale"]["abs_rel"], torch.full((2,), 0.5, dtype=torch.float64))
    assert torch.allclose(m["gt_scale"]["abs_rel"], torch.zeros(2, dtype=torch.float64))
    t_pred = torch.tensor([0.5, 2.0], dtype=torch.float64)
    out = gt * (t_pred / disp)[:, None, None]
    m = scaled_metrics(out, gt, disp, nominal=t_pred, max_depth=1e9, scales=("pose_scale",))
    assert set(m) == {"pose_scale"}
    assert torch.allclose(m["pose_scale"]["abs_rel"], torch.zeros(2, dtype=torch.float64))
    m = scaled_metrics(gt * 2, gt, disp, nominal=0.3, max_depth=6.0)  # limit 3 m at d = 0.15
    assert m["pose_scale"]["valid_pixels"].tolist() == [2, 1]  # {1, 2} m; {3} m of {3, 6, 12}
    with pytest.raises(ValueError, match="unknown scale"):
        scaled_metrics(gt, gt, disp, scales=("median",))

