"""``--textures DIR``: scenes are textured with the user's photos only."""

from __future__ import annotations

import numpy as np
from fixtures import generate
from PIL import Image

from stillbox_gen.dataset.index import open_resolution_root


def test_user_photos_texture_every_surface(tmp_path):
    photos = tmp_path / "photos" / "holiday"
    photos.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(3):
        pixels = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
        Image.fromarray(pixels).save(photos / f"p{i}.jpg")
    out = generate(tmp_path / "ds", "--preset", "tiny", "--scenes", "3", "--frames", "2",
                   "--textures", str(tmp_path / "photos"), "--set", "output.split_fractions=1,0,0")
    used = set()
    for seq in open_resolution_root(out / "64").sequences():
        used |= set(seq.scene["box"]["textures"]) | {p["texture"] for p in seq.scene["primitives"]}
        assert seq.load_image(0).std() > 10  # textured, not blank
    assert used and all(t.startswith("user:") for t in used), used
    assert len(used) == 3
