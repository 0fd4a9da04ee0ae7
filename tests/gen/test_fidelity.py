"""Still Box fidelity: the presets' scenes measure like the original Still Box (the bands of
stillbox_gen.tools.stats), apparent size does not give depth away, `stillbox-gen stats` works on
ours and on the original layout, and format_version is read and checked."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from fixtures import generate

from stillbox_gen.cli import main
from stillbox_gen.dataset.index import Dataset, DatasetError, open_resolution_root
from stillbox_gen.tools.stats import STILLBOX_BANDS, check_bands, dataset_stats


@pytest.fixture(scope="module")
def worlds(tmp_path_factory):
    """36 scenes of each preset at 64 px, 4 frames each (real renderer)."""
    base = tmp_path_factory.mktemp("worlds")
    return {p: generate(base / p, "--preset", p, "--scenes", "36", "--frames", "4", "--seed", "7")
            for p in ("stillbox", "stillbox-rot", "tiny")}


@pytest.mark.parametrize("preset", ["stillbox", "stillbox-rot", "tiny"])
def test_presets_land_inside_the_original_still_box_bands(worlds, preset):
    stats = dataset_stats(open_resolution_root(worlds[preset] / "64"), max_scenes=0)
    assert stats["scenes"] == 36 and stats["frames"] == 36 * 4
    missed = {k: v["value"] for k, v in stats["bands"].items() if not v["ok"]}
    assert not missed, missed
    assert len(stats["bands"]) == len(STILLBOX_BANDS) == 4
    # objects before far walls: some views reach past the cap, none are empty
    assert stats["depth"]["max"] > 100.0 and stats["empty_pixel_share"] == 0.0


def test_apparent_size_and_depth_nearly_uncorrelated(worlds):
    o = dataset_stats(open_resolution_root(worlds["stillbox"] / "64"), max_scenes=0)["objects"]
    assert o["in_view_at_frame_0"] > 200
    assert abs(o["log_size_log_depth_correlation"]) < 0.2
    z = np.array([p[0] for p in o["pairs"]])
    assert z.min() < 8.0 and np.percentile(z, 90) > 20.0  # spread over depth


def test_bands_are_checks_that_can_fail():
    near = {"per_image_median": {"median": 2.3}, "depth": {"share_below_2m": 0.43,
            "share_above_50m": 0.0}, "frames_beyond_cap": 0.0}
    assert not any(v["ok"] for v in check_bands(near).values())  # the old, format-1 world


def test_stats_cli_writes_json_and_png_and_reads_the_original_layout(worlds, tmp_path, capsys):
    out = tmp_path / "st"
    assert main(["stats", str(worlds["tiny"]), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "Still Box bands:" in text and "[MISS]" not in text
    stats = json.loads((out / "stats.json").read_text())
    assert stats["disparity_px"]["64"]["median"] * 8 == pytest.approx(
        stats["disparity_px"]["512"]["median"])
    assert (out / "stats.png").read_bytes()[:4] == b"\x89PNG"
    # the original Still Box: no dataset.json, no scene descriptions -> no object figures
    orig = tmp_path / "orig"
    shutil.copytree(worlds["tiny"] / "64", orig)
    for meta_path in orig.glob("*/metadata.json"):
        meta = json.loads(meta_path.read_text())
        keep = {"imgs", "depth", "speed", "time_step", "length", "orientation"}
        meta["scenes"] = [{k: v for k, v in s.items() if k in keep} for s in meta["scenes"]]
        meta_path.write_text(json.dumps(meta))
    o = dataset_stats(open_resolution_root(orig), max_scenes=0)
    assert o["objects"] is None
    assert o["per_image_median"]["median"] == pytest.approx(stats["per_image_median"]["median"])


def test_stats_bad_input_exits_2(tmp_path, capsys):
    for argv in (["stats", str(tmp_path / "missing")], ["stats", str(tmp_path), "--max-scenes",
                                                         "-1"]):
        assert main(argv) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_format_version_is_read_old_accepted_future_refused(worlds, tmp_path, capsys):
    ds = Dataset(worlds["tiny"])
    assert ds.format_version == 4
    assert open_resolution_root(worlds["tiny"] / "64").format_version == 4
    copy = tmp_path / "ds"
    shutil.copytree(worlds["tiny"], copy)
    info = json.loads((copy / "dataset.json").read_text())
    info["format_version"] = 1  # datasets written before the calibration still read
    (copy / "dataset.json").write_text(json.dumps(info))
    assert len(open_resolution_root(copy / "64").sequences()) == 36
    for old in (2, 3):  # the Pillow-encoded default, and format 3 (matte, no materials)
        info["format_version"] = old
        (copy / "dataset.json").write_text(json.dumps(info))
        assert len(open_resolution_root(copy / "64").sequences()) == 36
    # 5 (format 4 plus extra outputs) reads; 6 is the first version from the future
    info["format_version"] = 5
    (copy / "dataset.json").write_text(json.dumps(info))
    assert len(open_resolution_root(copy / "64").sequences()) == 36
    info["format_version"] = 6
    (copy / "dataset.json").write_text(json.dumps(info))
    for opener in (lambda: Dataset(copy), lambda: open_resolution_root(copy / "64")):
        with pytest.raises(DatasetError, match="format_version 6 is newer .* upgrade stillbox"):
            opener()
    assert main(["verify", str(copy)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "format_version 6" in err[0]
