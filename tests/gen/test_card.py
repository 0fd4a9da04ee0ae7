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
    # the folder is named without its absolute path (cards hold no absolute path)
    assert str(photos) not in card and "`<path>/photos`" in card
    assert "licences are those of that collection" in card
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


# ----------------------------------------------------------------------------- Hub-ready


def _absolute_paths(text: str, tmp_path) -> list[str]:
    """Absolute paths of this machine in ``text`` (the test's folder, home, the checkout)."""
    from pathlib import Path

    roots = {str(tmp_path), str(Path.home()), str(Path(__file__).resolve().parents[2])}
    return [r for r in roots if r in text] + re.findall(r"(?<![\w.<])/(?:tmp|home|root|work)/",
                                                       text)


def test_the_card_is_a_hub_dataset_card(tmp_path):
    from huggingface_hub import DatasetCard

    out = generate(tmp_path / "ds", *ARGS, renderer="fake")
    card = DatasetCard.load(out / "README.md")  # the Hub's own parser of the YAML header
    data = card.data.to_dict()
    assert data["license"] == "cc0-1.0" and data["task_categories"] == ["depth-estimation"]
    assert data["size_categories"] == ["n<1K"] and "synthetic" in data["tags"]
    assert {r["id"]: r["license"] for r in data["texture_licenses"]} == \
        {r["id"]: r["licence"] for r in bundled_licences()}
    # one config per resolution, data_files per split = the split lists' shards
    (config,) = data["configs"]
    assert config["config_name"] == "64" and config["default"] is True
    for entry in config["data_files"]:
        shards = (out / "64" / f"{entry['split']}.txt").read_text().split()
        assert entry["path"] == [f"64/{n}/RGB_*.jpg" for n in shards]
    assert sorted(e["split"] for e in config["data_files"]) == ["test", "train", "val"]
    text = card.text
    for head in ("## Structure", "## Fields", "## Reading it", "## How it was made",
                 "## Limitations", "## Licence", "## Citation"):
        assert f"\n{head}\n" in text, head
    assert "End-to-end depth from motion with stabilized monocular videos" in text
    assert "Learning structure-from-motion from motion" in text
    assert "Static scenes" in text and "Renderer: fake" in text and "numpy " in text
    # no absolute path: the command's --out is a placeholder; only real packages to install
    assert "--out <out>" in text and _absolute_paths((out / "README.md").read_text(),
                                                     tmp_path) == []
    assert "pip install stillbox\n" not in text and "pip install stillbox " not in text
    assert "stillbox-0.1.0-py3-none-any.whl" in text


def test_the_hub_reads_the_card_configs(tmp_path, monkeypatch):
    import datasets

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    out = generate(tmp_path / "ds", *ARGS, renderer="fake")
    d = datasets.load_dataset(str(out), "64", cache_dir=str(tmp_path / "hf"))
    info = json.loads((out / "dataset.json").read_text())
    frames = info["config"]["trajectory"]["num_frames"]
    assert {s: d[s].num_rows for s in d} == \
        {s: n * frames for s, n in info["counts"]["64"]["split_scenes"].items() if n}
    assert d["train"].column_names == ["image"]


def test_exports_carry_a_hub_card(tmp_path, monkeypatch):
    from huggingface_hub import DatasetCard

    out = generate(tmp_path / "ds", *ARGS, renderer="fake")
    source = DatasetCard.load(out / "README.md").text
    assert main(["export", str(out), "--to", str(tmp_path / "wds"), "--format",
                 "webdataset"]) == 0
    assert main(["export", str(out), "--to", str(tmp_path / "sfm")]) == 0
    for dst in ("wds", "sfm"):
        raw = (tmp_path / dst / "README.md").read_text()
        card = DatasetCard.load(tmp_path / dst / "README.md")
        assert card.data.license == "cc0-1.0" and card.data.task_categories == \
            ["depth-estimation"]
        assert _absolute_paths(raw, tmp_path) == []
        # provenance, limitations, licence and citation are the dataset's own
        made = source.split("## How it was made\n", 1)[1].split("\n## ", 1)[0].strip()
        assert made in card.text and "--out <out>" in made
        for head in ("## Limitations", "## Licence", "## Citation"):
            assert source.split(head, 1)[1].split("\n## ", 1)[0] in card.text, (dst, head)
    wds_cfg = DatasetCard.load(tmp_path / "wds" / "README.md").data.configs[0]
    assert wds_cfg["data_files"] == [{"split": s, "path": f"{s}-*.tar"}
                                     for s in ("train", "val", "test")]
    sfm_cfg = DatasetCard.load(tmp_path / "sfm" / "README.md").data.configs[0]
    train = (tmp_path / "sfm" / "train.txt").read_text().split()
    assert sfm_cfg["data_files"][0] == {"split": "train", "path": [f"{n}/*.jpg" for n in train]}
    # the WebDataset card's snippet runs in the export folder; the Hub reads its configs
    code = (tmp_path / "wds" / "README.md").read_text().split("```python\n", 1)[1]
    monkeypatch.chdir(tmp_path / "wds")
    scope: dict = {}
    exec(code.split("\n```", 1)[0], scope)
    rgb, depth, pose, K, meta = next(iter(scope["ds"]))
    assert rgb.shape == (64, 64, 3) and depth.dtype.name == "float32" and K.shape == (3, 3)
    import datasets

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    d = datasets.load_dataset(str(tmp_path / "wds"), cache_dir=str(tmp_path / "hf"))
    assert sum(d[s].num_rows for s in d) == 18
    # an export replaces an earlier one, its card included (it is ours)
    assert main(["export", str(out), "--to", str(tmp_path / "sfm"), "--overwrite"]) == 0


def test_the_real_renderer_is_recorded(tiny_dataset):
    info = json.loads((tiny_dataset / "dataset.json").read_text())
    r = info["environment"]["renderer"]
    assert r["backend"] in ("egl", "osmesa") and r["renderer"] and r["version"]
    card = (tiny_dataset / "README.md").read_text()
    assert f"{r['renderer']}, OpenGL {r['version']}" in card
