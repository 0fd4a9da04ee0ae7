"""Texture bank: bundled photos, user directories, procedural textures, palettes."""

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from stillbox_gen.world.textures import (
    PROC_KINDS,
    TextureBank,
    TextureError,
    bundled_licences,
    bundled_photo_files,
    procedural_ids,
    procedural_texture,
)

ROOT = Path(__file__).resolve().parents[2]


def digest(a: np.ndarray) -> str:
    return hashlib.sha256(a.tobytes()).hexdigest()


def test_bundled_bank_ids_and_images():
    bank = TextureBank.bundled()
    photos = [i for i in bank.ids if i.startswith("photo:")]
    assert len(photos) >= 10
    assert [i for i in bank.ids if i.startswith("proc:")] == sorted(procedural_ids(10))
    assert list(bank.ids) == sorted(bank.ids)
    for tid in bank.ids:
        img = bank.get(tid)
        assert img.shape == (256, 256, 3) and img.dtype == np.uint8
        assert img.flags.c_contiguous and not img.flags.writeable
        assert img.std() > 10, f"{tid} is nearly flat"
    assert bank.get(photos[0]) is bank.get(photos[0])  # cached
    # Provenance: every bundled file is listed with its licence; the bank stays small.
    readme = (ROOT / "assets" / "README.md").read_text()
    files = bundled_photo_files()
    assert len(files) == len(photos)
    licences = {r["file"]: r for r in bundled_licences()}
    assert sorted(licences) == [f.name for f in files]
    for f in files:
        line = next(x for x in readme.splitlines() if f"photos/{f.name}" in x)
        assert "CC0" in line or "ublic domain" in line
        assert licences[f.name]["licence"] in line and licences[f.name]["source"] in line
        assert licences[f.name]["id"] in photos
    assert sum(len(f.read_bytes()) for f in files) < 5e6


def test_bundled_photos_are_package_data_not_a_checkout_path():
    """The bank is read from the installed package (importlib.resources), and the source tree
    holds one copy of each photo (the top-level assets/ keeps only provenance)."""
    import stillbox_gen

    pkg = Path(stillbox_gen.__file__).resolve().parent
    assert all(Path(str(f)).resolve().parent == pkg / "photos" for f in bundled_photo_files())
    assert not list((ROOT / "assets").rglob("*.jpg"))


@pytest.mark.parametrize("kind", PROC_KINDS)
def test_procedural_textured_tileable(kind):
    imgs = [procedural_texture(kind, n, 256) for n in range(3)]
    for img in imgs:
        assert img.shape == (256, 256, 3) and img.dtype == np.uint8
        f = img.astype(np.float64)
        grad = np.abs(np.diff(f, axis=0)).mean() + np.abs(np.diff(f, axis=1)).mean()
        assert grad > 3.0 and f.std() > 15, f"{kind}: too little texture (grad {grad:.1f})"
        # Tileable: the step across the wrap-around is no larger than the largest step between
        # two neighbouring columns (rows) inside the texture.
        for g in (f, f.transpose(1, 0, 2)):
            inside = np.abs(np.diff(g, axis=1)).mean(axis=(0, 2)).max()
            assert np.abs(g[:, 0] - g[:, -1]).mean() <= 1.05 * inside
        # Colour, not grey.
        assert np.abs(f - f.mean(axis=2, keepdims=True)).mean() > 3
    assert len({digest(i) for i in imgs}) == 3  # seeds give different textures
    # speed (< 50 ms per 256^2 texture) is a benchmark: bench/bench_scene_prep.py


def test_procedural_deterministic_across_banks_and_processes():
    ids = ["proc:noise:3", "proc:checker:7", "proc:stripes:1", "proc:cells:2", "proc:marble:5"]
    here = [digest(TextureBank.bundled().get(i)) for i in ids]
    assert here == [digest(TextureBank.bundled().get(i)) for i in ids]
    code = (
        "import hashlib; from stillbox_gen.world.textures import TextureBank\n"
        "b = TextureBank.bundled()\n"
        f"for i in {ids!r}: print(hashlib.sha256(b.get(i).tobytes()).hexdigest())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True).stdout.split()
    assert out == here
    # Same pattern at another size (the draws do not depend on the size).
    small = procedural_texture("cells", 2, 64).astype(float)
    big = procedural_texture("cells", 2, 256).astype(float).reshape(64, 4, 64, 4, 3).mean((1, 3))
    assert np.abs(small - big).mean() < 25


def test_sizes_and_bad_ids():
    assert TextureBank.bundled(num_procedural=0, size=64).get("photo:brick").shape == (64, 64, 3)
    assert all(i.startswith("photo:") for i in TextureBank.bundled(num_procedural=0).ids)
    with pytest.raises(TextureError):
        TextureBank.bundled(size=300)
    bank = TextureBank.bundled()
    for bad in ["proc:plasma:1", "proc:noise:x", "proc:noise:-1", "photo:nope", "user:a.png",
                "other:thing", "photo:../textures/brick"]:
        with pytest.raises(TextureError):
            bank.get(bad)
    # Any valid procedural id resolves, in the bank's ids or not.
    assert bank.get("proc:marble:123").shape == (256, 256, 3)


def _write(path: Path, img: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(path)


def test_user_dir(tmp_path):
    rng = np.random.default_rng(0)
    wide = np.zeros((100, 300, 3), np.uint8)
    wide[:, :100] = (255, 0, 0)
    wide[:, 100:200] = (0, 255, 0)
    wide[:, 200:] = (0, 0, 255)
    _write(tmp_path / "b" / "wide.png", wide)
    _write(tmp_path / "a.JPG", rng.integers(0, 255, (50, 40, 3), dtype=np.uint8))
    _write(tmp_path / "b" / "c" / "gray.jpeg", rng.integers(0, 255, (64, 64), dtype=np.uint8))
    (tmp_path / "broken.jpg").write_bytes(b"not an image")
    (tmp_path / "notes.txt").write_text("ignored")
    bank = TextureBank.from_dir(tmp_path, num_procedural=0, size=32)
    assert bank.ids == ("user:a.JPG", "user:b/c/gray.jpeg", "user:b/wide.png")
    img = bank.get("user:b/wide.png")
    assert img.shape == (32, 32, 3)
    assert np.all(img[..., 1] > 200) and np.all(img[..., 0] < 30)  # centre crop, no stretch
    assert bank.get("user:b/c/gray.jpeg").shape == (32, 32, 3)  # grey -> RGB
    with pytest.raises(TextureError):
        bank.get("user:../outside.png")
    with_proc = TextureBank.from_dir(tmp_path)
    assert len(with_proc) == 3 + 10
    # Re-rendering scenes made with the bundled bank still works from a user bank.
    assert with_proc.get("photo:brick").shape == (256, 256, 3)


def test_user_dir_errors(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "x.txt").write_text("no images")
    (tmp_path / "bad.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(TextureError, match=str(tmp_path)):
        TextureBank.from_dir(tmp_path)
    with pytest.raises(TextureError, match="does not exist"):
        TextureBank.from_dir(tmp_path / "missing")


def test_palette():
    bank = TextureBank.bundled()
    a = bank.palette(np.random.default_rng(5), 6)
    assert a == bank.palette(np.random.default_rng(5), 6)
    assert len(set(a)) == 6 and set(a) <= set(bank.ids)
    big = bank.palette(np.random.default_rng(5), len(bank) + 7)
    assert len(big) == len(bank) + 7 and set(big) == set(bank.ids)
    seen = {t for s in range(50) for t in bank.palette(np.random.default_rng(s), 6)}
    assert seen == set(bank.ids)  # every id gets used
    with pytest.raises(TextureError):
        bank.palette(np.random.default_rng(0), 0)
