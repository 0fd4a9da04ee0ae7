"""Regenerate the bundled photo bank ``stillbox_gen/photos/*.jpg``, its ``licences.json`` and
``assets/README.md``.

The photos live inside the package (loaded through ``importlib.resources``, so a wheel carries
them); this script and ``assets/README.md`` stay here as their provenance and licence record.

Every photo comes from scikit-image's bundled sample data (``skimage.data``; installed with the
``dev`` extra). Only images whose ``skimage.data`` docstring states public domain or CC0 are
used; the licence text quoted below is copied from those docstrings (scikit-image 0.26).
Images are square-cropped (never stretched), resized with Lanczos to 512 (crop >= 512 px) or
256 px, converted to RGB (grayscale replicated on three channels) and saved as JPEG q90.

Run from the repository root:  ``.venv/bin/python assets/make_bank.py``
(``--metadata-only``: rewrite ``licences.json`` and ``assets/README.md`` from the photos already
there, without touching the images).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import skimage
import skimage.data as data
from PIL import Image

HERE = Path(__file__).resolve().parent
OUT = HERE.parent / "stillbox_gen" / "photos"

# name -> (skimage.data function, crop (row0, col0, side) or None = centred square, source,
#          licence as stated by skimage.data's docstring)
BANK = {
    "astronaut": ("astronaut", None, "NASA Great Images, https://flic.kr/p/r9qvLn",
                  "Public domain ('No known copyright restrictions, released into the public "
                  "domain.')"),
    "chelsea": ("chelsea", None, "Stefan van der Walt (photographer)", "CC0"),
    "coffee": ("coffee", None, "Rachel Michetti (photographer), Pikolo Espresso Bar", "CC0"),
    "hubble_a": ("hubble_deep_field", (0, 0, 512),
                 "HubbleSite, NASA, hubblesite.org/newscenter/archive/releases/2012/37/image/a/",
                 "Public domain (NASA: 'may be freely used in the public domain')"),
    "hubble_b": ("hubble_deep_field", (360, 488, 512),
                 "HubbleSite, NASA, hubblesite.org/newscenter/archive/releases/2012/37/image/a/",
                 "Public domain (NASA: 'may be freely used in the public domain')"),
    "retina": ("retina", (255, 255, 900),
               "Wikimedia Commons, File:Fundus_photograph_of_normal_left_eye.jpg "
               "(Mikael Haggstrom)", "CC0 1.0 Universal Public Domain Dedication"),
    "rocket": ("rocket", None, "SpaceX Photos, flickr.com/photos/spacexphotos/16511594820",
               "Public domain (released by SpaceX)"),
    "brick": ("brick", None, "CC0Textures, Bricks25 (perspective-corrected by skimage)", "CC0"),
    "grass": ("grass", None, "DeviantArt, linolafett, Grass-01-434853879", "CC0"),
    "gravel": ("gravel", None, "CC0Textures, Gravel04", "CC0"),
    "camera": ("camera", None, "Lav Varshney (photographer)", "CC0"),
}

# Looked at and left out: immunohistochemistry, coins ('No known copyright restrictions' is not
# a licence grant), moon, page, colorwheel, logo, checkerboard, stereo_motorcycle (no licence
# stated), cell, clock, microaneurysms, text (licence fine, but nearly flat or too small: flat
# regions carry no motion parallax), horse (binary silhouette).


def _square(img: np.ndarray, crop: tuple[int, int, int] | None) -> np.ndarray:
    if crop is None:
        side = min(img.shape[:2])
        r0 = (img.shape[0] - side) // 2
        c0 = (img.shape[1] - side) // 2
    else:
        r0, c0, side = crop
    out = img[r0 : r0 + side, c0 : c0 + side]
    assert out.shape[0] == out.shape[1] == side, (img.shape, crop)
    return out


def build() -> list[tuple[str, str, int, str, str]]:
    OUT.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, (func, crop, source, licence) in BANK.items():
        img = getattr(data, func)()
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=-1)
        img = _square(np.ascontiguousarray(img[..., :3]), crop)
        size = 512 if img.shape[0] >= 512 else 256
        pil = Image.fromarray(img, "RGB").resize((size, size), Image.Resampling.LANCZOS)
        pil.save(OUT / f"{name}.jpg", quality=90, optimize=True)
        rows.append((name, func, size, source, licence))
    return rows


def write_readme(rows: list[tuple[str, str, int, str, str]]) -> None:
    lines = [
        "# assets",
        "",
        "`stillbox_gen/photos/` is the bundled photo bank of",
        "`stillbox_gen.world.textures.TextureBank.bundled()` (texture ids `photo:<file stem>`). It lives",
        "inside the package, so an installed wheel carries it (read through `importlib.resources`);",
        "this folder keeps its provenance: this file and `make_bank.py`, which generated it from",
        f"scikit-image {skimage.__version__}'s bundled sample data (`skimage.data`); run it again",
        "to audit or regenerate. Each image was square-cropped (never stretched), resized",
        "(Lanczos), converted to RGB (grayscale sources are replicated to three channels) and",
        "saved as JPEG quality 90. Licences are those stated in the `skimage.data` docstrings;",
        "only public-domain / CC0 images were taken. Images with no stated licence (e.g.",
        "`moon`, `coins`, `immunohistochemistry`) were left out.",
        "",
        "| file | skimage.data | size | original source | licence |",
        "|---|---|---|---|---|",
    ]
    for name, func, size, source, licence in rows:
        lines.append(f"| photos/{name}.jpg | `{func}()` | {size}x{size} | {source} | {licence} |")
    lines += [
        "",
        "The scikit-image code itself is BSD-3-Clause; these images are not part of that",
        "licence and carry the licences above. Procedural textures (`proc:<kind>:<n>`) are",
        "generated at run time and are not stored here. The same table, machine-readable, is",
        "`stillbox_gen/photos/licences.json`; every generated dataset's `README.md` quotes it.",
        "",
    ]
    (HERE / "README.md").write_text("\n".join(lines))


def write_licences(rows: list[tuple[str, str, int, str, str]]) -> None:
    """``stillbox_gen/photos/licences.json``: one record per photo, read by the dataset card."""
    records = [{"file": f"{name}.jpg", "id": f"photo:{name}", "skimage_data": f"{func}()",
                "size": size, "source": source, "licence": licence}
               for name, func, size, source, licence in rows]
    (OUT / "licences.json").write_text(json.dumps(records, indent=2) + "\n")


def existing_rows() -> list[tuple[str, str, int, str, str]]:
    """The rows of the photos already in ``OUT`` (sizes read from the files)."""
    rows = []
    for name, (func, _crop, source, licence) in BANK.items():
        with Image.open(OUT / f"{name}.jpg") as im:
            rows.append((name, func, im.size[0], source, licence))
    return rows


if __name__ == "__main__":
    rows = existing_rows() if "--metadata-only" in sys.argv[1:] else build()
    write_readme(rows)
    write_licences(rows)
    total = sum(p.stat().st_size for p in OUT.glob("*.jpg"))
    print(f"wrote {len(rows)} photos to {OUT} ({total / 1e6:.2f} MB)")
