"""`stillbox-gen preview`: a readable contact sheet and one GIF per chosen scene."""

from __future__ import annotations

import math

import numpy as np
from PIL import Image

from stillbox_gen.cli import main
from stillbox_gen.dataset.index import open_resolution_root
from stillbox_gen.tools.preview import PAD, colorize_depth, motion_caption, pick_sequences


def test_contact_sheet_and_gifs(tiny_dataset, tmp_path, capsys):
    out = tmp_path / "prev"
    rc = main(["preview", str(tiny_dataset), "--out", str(out), "--scenes", "3", "--frames", "4"])
    printed = capsys.readouterr().out.split()
    assert rc == 0
    sheet = out / "contact_sheet.png"
    gifs = sorted(out.glob("*.gif"))
    assert printed[0] == str(sheet) and sorted(printed[1:]) == [str(g) for g in gifs]
    assert len(gifs) == 3
    with Image.open(sheet) as im:
        assert im.format == "PNG" and im.mode == "RGB"
        w, h = im.size
        a = np.asarray(im)
    assert w == max(PAD + 4 * (128 + PAD), 560)  # 64 px frames shown at 128 px
    assert h == 48 + 3 * (40 + 16 + 2 * (128 + PAD))
    # the first RGB cell is the first frame of the first chosen scene, upscaled 2x (nearest)
    seq = pick_sequences(open_resolution_root(tiny_dataset / "64"), 3)[0][0]
    cell = a[48 + 40 + 16 : 48 + 40 + 16 + 128, PAD : PAD + 128]
    np.testing.assert_array_equal(cell[::2, ::2], seq.load_image(0))
    with Image.open(gifs[0]) as g:
        assert g.n_frames == seq.length and g.size == (2 * 128 + PAD, 128)
        assert g.info["duration"] == round(seq.time_step * 1000)


def test_default_output_folder_and_bad_input(tiny_dataset, tmp_path, capsys):
    import shutil

    ds = shutil.copytree(tiny_dataset, tmp_path / "ds")
    assert main(["preview", str(ds), "--no-gif", "--scenes", "1"]) == 0
    assert sorted(p.name for p in (ds / "preview").iterdir()) == ["contact_sheet.png"]
    capsys.readouterr()
    for args in (
        ["preview", str(tmp_path / "nope")],
        ["preview", str(ds), "--scenes", "0"],
        ["preview", str(ds), "--resolution", "128", "--out", str(tmp_path / "o")],
    ):
        assert main(args) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_captions_and_depth_colours(tiny_root):
    seq = open_resolution_root(tiny_root).sequences()[0]
    cap = motion_caption(seq)
    speed = float(np.linalg.norm(seq.velocity))
    assert f"speed {speed:.2f} m/s" in cap and f"({speed * seq.time_step:.3f} m/frame)" in cap
    w = float(np.linalg.norm(seq.angular_velocity))
    assert w > 0 and f"rotation {math.degrees(w):.1f} deg/s ({w:.3f} rad/s)" in cap
    z = np.array([[1.0, 2.0, 50.0, 0.0]], dtype=np.float32)
    rgb = colorize_depth(z, 1.0, 50.0).astype(int).sum(axis=-1)[0]
    assert rgb[0] > rgb[1] > rgb[2] and rgb[3] == 0  # near = bright; nothing hit = black
