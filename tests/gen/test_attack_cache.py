"""A hostile texture cache (the cache is a cache, not a source of truth).

Whoever can plant names in the cache folder tries: a named pipe (the old reader blocked for
ever), a symlink to ``/dev/zero`` (the old reader read until memory ran out), and another
entry's file under a key, a valid old-style CRC included (the old reader served it: the
dataset changed silently). Each entry must be ignored, rebuilt in place and the output must be
the bytes of an undisturbed run; nothing outside the cache folder may be touched.
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from stillbox_gen.world.texture_cache import HEADER, TextureCache, cache_key
from stillbox_gen.world.textures import TextureBank

REPO = Path(__file__).resolve().parents[2]
IDS = ("proc:cells:0", "proc:cells:1", "proc:noise:2")


def _bank(cache: Path) -> TextureBank:
    return TextureBank(IDS, size=32, cache_dir=cache)


def _get_all(bank: TextureBank, timeout: float = 30.0) -> dict[str, np.ndarray]:
    """Every texture of ``bank``, in a thread: a reader that blocks fails the test, not CI."""
    got: dict = {}
    t = threading.Thread(target=lambda: got.update({i: bank.get(i) for i in IDS}), daemon=True)
    t.start()
    t.join(timeout)
    assert not t.is_alive(), "reading the texture cache blocked"
    return got


@pytest.fixture
def filled(tmp_path) -> tuple[Path, dict[str, np.ndarray], dict[str, Path]]:
    cache = tmp_path / "cache"
    want = _get_all(_bank(cache))
    entries = {i: cache / f"{cache_key(i, 32, None)}.tex" for i in IDS}
    assert all(p.is_file() for p in entries.values())
    return cache, want, entries


def _fifo(p: Path, tmp: Path) -> None:
    p.unlink()
    os.mkfifo(p)


def _dev_zero(p: Path, tmp: Path) -> None:
    p.unlink()
    p.symlink_to("/dev/zero")


def _link_outside(p: Path, tmp: Path) -> None:
    outside = tmp / "outside.tex"
    outside.write_bytes(p.read_bytes())  # even the right bytes: never followed out
    p.unlink()
    p.symlink_to(outside)


def _swapped(p: Path, tmp: Path) -> None:
    other = next(q for q in p.parent.glob("*.tex") if q != p)
    p.write_bytes(other.read_bytes())  # a consistent entry, for another key


def _old_crc(p: Path, tmp: Path) -> None:
    import zlib

    texels = np.full(32 * 32 * 3, 7, np.uint8).tobytes()  # other texels, a valid CRC-32
    p.write_bytes(texels + zlib.crc32(texels).to_bytes(4, "little"))


def _retexel(p: Path, tmp: Path) -> None:
    raw = bytearray(p.read_bytes())
    raw[HEADER + 10] ^= 0xFF  # the payload no longer matches its recorded digest
    p.write_bytes(bytes(raw))


def _huge(p: Path, tmp: Path) -> None:
    with open(p, "ab") as f:
        f.truncate(10**12)  # a sparse terabyte: never read


TAMPERS = [_fifo, _dev_zero, _link_outside, _swapped, _old_crc, _retexel, _huge]


@pytest.mark.parametrize("tamper", TAMPERS, ids=[t.__name__[1:] for t in TAMPERS])
def test_a_tampered_entry_is_ignored_and_rebuilt(filled, tmp_path, tamper):
    cache, want, entries = filled
    victim = entries[IDS[0]]
    tamper(victim, tmp_path)
    outside = {p: p.read_bytes() for p in tmp_path.glob("outside*")}
    got = _get_all(_bank(cache))
    for i in IDS:
        np.testing.assert_array_equal(got[i], want[i])
    st = victim.lstat()
    assert stat.S_ISREG(st.st_mode) and st.st_size == HEADER + 32 * 32 * 3, "rebuilt in place"
    assert {p: p.read_bytes() for p in tmp_path.glob("outside*")} == outside


def test_the_source_digest_is_checked_and_the_folder_is_private(tmp_path):
    cache = TextureCache(tmp_path / "new" / "textures")
    key = cache_key("user:a.png", 8, b"one")
    img = np.arange(8 * 8 * 3, dtype=np.uint8).reshape(8, 8, 3)
    cache.put(key, img, b"one")
    assert stat.S_IMODE((tmp_path / "new" / "textures").stat().st_mode) == 0o700
    np.testing.assert_array_equal(cache.get(key, 8, b"one"), img)
    assert cache.get(key, 8, b"two") is None, "an entry derived from other source bytes"
    assert cache.get(key, 4, b"one") is None, "the wrong size is never read"


@pytest.mark.slow
def test_a_generate_over_a_hostile_cache_writes_the_undisturbed_bytes(tmp_path):
    """End to end, real renderer: texel and mipmap entries all tampered at once."""
    cmd = [sys.executable, "-m", "stillbox_gen", "generate", "--preset", "tiny", "--scenes",
           "1", "--frames", "2", "--set", "output.split_fractions=1,0,0", "--quiet"]
    cache = tmp_path / "cache"
    env = {**os.environ, "PYTHONPATH": str(REPO), "STILLBOX_CACHE": str(cache)}
    subprocess.run([*cmd, "--out", str(tmp_path / "a")], env=env, check=True, timeout=300)
    entries = sorted((cache / "textures").glob("*.tex"))
    assert len(entries) >= 3
    originals = [p.read_bytes() for p in entries]
    for k, p in enumerate(entries):
        if k % 3 == 0:
            _fifo(p, tmp_path)
        elif k % 3 == 1:
            _dev_zero(p, tmp_path)
        else:  # another entry's consistent file
            p.write_bytes(originals[k - 1])
    res = subprocess.run([*cmd, "--out", str(tmp_path / "b")], env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    frames = sorted((tmp_path / "a").rglob("*.jpg"))
    assert frames
    for a in frames:
        assert a.read_bytes() == (tmp_path / "b" / a.relative_to(tmp_path / "a")).read_bytes()
    assert all(stat.S_ISREG(p.lstat().st_mode) for p in entries)
