"""The dataset card ``<out>/README.md``: written by generate, in the dataset root (never in a
resolution root), saying what the files and fields are, how it was made, counts per split and
the texture licences; outside the byte-identical resolution roots, rewritten on resume."""

from __future__ import annotations

import json
import re

from fixtures import generate
from test_resume import dataset_digest

from stillbox_gen.cli import main
from stillbox_gen.world.textures import bundled_licences

ARGS = ["--preset", "tiny", "--scenes", "6", "--scenes-per-shard", "2", "--frames", "3",
        "--set", "output.split_fractions=0.34,0.33,0.33"]


def test_card_says_what_the_dataset_is(tmp_path, monkeypatch):
    out = generate(tmp_path / "ds", *ARGS, renderer="fake")
    card = (out / "README.md").read_text()
    info = json.loads((out / "dataset.json").read_text())
    assert not list((out / "64").glob("README*"))  # resolution roots hold only lists + shards
    assert main(["verify", str(out)]) == 0
    # how it was made: the command as typed, the version, the full config (parsable, exact)
    assert "stillbox-gen generate --out " in card and "--scenes-per-shard 2" in card
    assert f"format_version {info['format_version']}" in card
    config = json.loads(card.split("```json\n", 1)[1].split("\n```", 1)[0])
    assert config == info["config"]
    # counts per split, from the split lists the loaders read
    row = next(x for x in card.splitlines() if x.startswith("| 64x64 |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    per_split = []
    for s in ("train", "val", "test"):
        shards = (out / "64" / f"{s}.txt").read_text().split()
        per_split.append(sum(len(json.loads((out / "64" / n / "metadata.json").read_text())
                                 ["scenes"]) for n in shards))
    assert cells == ["64x64", "6", "18", *map(str, per_split)] and sum(per_split) == 6
    # fields, units, conventions
    for field in ("imgs", "depth", "speed", "time_step", "orientation", "angular_velocity",
                  "poses", "intrinsics", "depth_kind", "scene"):
        assert re.search(rf"^\| `{field}` \|", card, re.M), field
    for phrase in ("OpenCV axes, x right, y down, z forward", "T_world_cam", "planar z-depth",
                   "float32 metres", "`numpy.load`", "m/s", "rad/s"):
        assert phrase in card, phrase
    # its reading example runs from the dataset folder
    code = card.split("```python\n", 1)[1].split("\n```", 1)[0]
    monkeypatch.chdir(out)
    scope: dict = {}
    exec(code, scope)
    assert scope["rgb"].shape == (64, 64, 3) and scope["depth"].dtype.name == "float32"
    assert scope["T_0_1"].shape == (4, 4)
    # the licence of every bundled photo
    for rec in bundled_licences():
        assert f"| `{rec['id']}` | {rec['source']} | {rec['licence']} |" in card


def test_card_follows_the_options(tmp_path):
    photos = tmp_path / "photos"
    photos.mkdir()
    from PIL import Image

    Image.new("RGB", (32, 32), (200, 10, 10)).save(photos / "red.jpg")
    out = generate(tmp_path / "mine", *ARGS, "--textures", str(photos), "--depth-format", "exr",
                   "--exr-compression", "pxr24", renderer="fake")
    card = (out / "README.md").read_text()
    assert str(photos) in card and "licences are those of that collection" in card
    assert "photo:astronaut" not in card
    assert ".exr" in card and "PXR24 compression: lossy" in card and "1.5e-5" in card


def test_card_is_outside_the_deterministic_roots_and_survives_resume(tmp_path):
    a = generate(tmp_path / "a", *ARGS, renderer="fake")
    b = generate(tmp_path / "b", *ARGS, "--workers", "2", renderer="fake")
    assert dataset_digest(a) == dataset_digest(b)  # the card changes nothing under the roots
    assert (a / "README.md").read_text() != (b / "README.md").read_text()  # the command differs
    (a / "README.md").unlink()
    generate(tmp_path / "a", *ARGS, renderer="fake")  # a rerun of a complete run: card again
    assert (a / "README.md").is_file()
