"""The look figures (stillbox_gen.tools.look): known answers, the 128 px box average, the
original's figures inside their own bands, and `stats` reporting the look beside them."""

from __future__ import annotations

import numpy as np
import pytest

from stillbox_gen.dataset.index import open_resolution_root
from stillbox_gen.tools.look import LOOK_BANDS, ORIGINAL_LOOK, frame_look, luma_at
from stillbox_gen.tools.stats import LOOK_STILLBOX_BANDS, check_bands, dataset_stats, report_lines


def grey(v: int, size: int = 128) -> np.ndarray:
    return np.full((size, size, 3), v, np.uint8)


def test_uniform_ramp_and_shares_known_answers():
    f = frame_look(grey(100))
    assert f["mean_luma"] == pytest.approx(100) and f["luma_std"] == pytest.approx(0, abs=1e-9)
    assert f["mean_abs_gradient"] == 0 and f["share_below_40"] == 0 == f["share_above_215"]
    ramp = np.repeat((np.arange(128) * 2).astype(np.uint8)[None, :, None], 128, 0)
    ramp = np.repeat(ramp, 3, 2)  # luma 0, 2, 4, ... 254 along x
    f = frame_look(ramp)
    assert f["mean_abs_gradient"] == pytest.approx(2.0)  # forward differences, |(dx, dy)|
    assert f["share_above_215"] == pytest.approx(20 / 128)  # 216 .. 254
    assert f["share_below_40"] == pytest.approx(20 / 128)  # 0 .. 38
    rgb = np.zeros((128, 128, 3), np.uint8)
    rgb[..., 0] = 255  # pure red: Rec. 601 weight 0.299
    assert frame_look(rgb)["mean_luma"] == pytest.approx(0.299 * 255)


def test_256_px_frames_are_box_averaged_to_128_and_others_kept():
    rgb = np.zeros((256, 256, 3), np.uint8)
    rgb[::2, ::2] = 200  # one pixel in four: averages to 50 everywhere at 128 px
    y = luma_at(rgb)
    assert y.shape == (128, 128) and np.allclose(y, 50.0)
    assert frame_look(rgb)["mean_abs_gradient"] == pytest.approx(0.0)
    assert luma_at(grey(7, 64)).shape == (64, 64) and luma_at(grey(7, 200)).shape == (200, 200)


def test_bands_hold_on_the_original_and_fail_on_format_3():
    for name, fig in ORIGINAL_LOOK.items():
        got = check_bands({"look": fig}, LOOK_STILLBOX_BANDS)
        assert all(v["ok"] for v in got.values()), (name, got)
    matte = {"look": {"mean_luma": 55.9, "luma_std": 27.5, "mean_abs_gradient": 10.9,
                      "share_above_215": 0.0}}
    assert not any(v["ok"] for v in check_bands(matte, LOOK_STILLBOX_BANDS).values())
    assert len(LOOK_BANDS) == len(LOOK_STILLBOX_BANDS) == 4


def test_stats_report_the_look_and_check_bands_only_at_128_px(fake_root):
    stats = dataset_stats(open_resolution_root(fake_root), max_scenes=0)
    look = stats["look"]
    assert look["frames"] == stats["frames"] and look["measured_at_px"] == 64
    assert 0 < look["mean_luma"] < 255 and stats["look_bands"] is None
    assert stats["look_original"] == ORIGINAL_LOOK
    text = "\n".join(report_lines(stats))
    assert "look at 64 px" in text and "not checked at 64 px" in text
    assert "original dataset.gif (47 frames): 94.3" in text
