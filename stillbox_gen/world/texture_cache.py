"""On-disk cache of decoded textures, keyed by their content, for :class:`textures.TextureBank`.

Making the bundled bank's 21 textures costs ~0.17 s of CPU per process (Lanczos resizes of the
photos, multi-octave procedural noise); every worker of every run paid it again before its
first frames (docs/rendering.md, "Start-up, texel cache, JPEG encoder"). A cached texture
loads in ~0.1 ms.

Key (sha256, hex): the texture id, its size, the source that determines its texels — the photo
file's bytes for ``photo:`` / ``user:`` ids, nothing more for ``proc:`` ids — plus the code that
makes them: the bytes of ``textures.py`` and ``procedural.py`` and the Pillow version (its
Lanczos filter). Any change to one of those is a new key, so a stale entry is never read; old
entries are simply unused.

File: ``<dir>/<key>.rgb`` = the ``(S, S, 3) uint8`` texels followed by their CRC-32 (4 bytes,
little-endian). A file of the wrong length or CRC (truncated, corrupt) is ignored and rewritten.
Writes are atomic (temp name + rename), so workers sharing the folder never see half a file.
Where (:func:`cache_folder`): one folder per user, shared by every run, stream and worker, so
only the very first process on a machine pays for making textures: ``$STILLBOX_CACHE/textures``
if that variable names a folder, else ``$XDG_CACHE_HOME/stillbox/textures`` (default
``~/.cache/stillbox/textures``). Sharing is safe because entries are keyed by everything that
makes their bytes. ``STILLBOX_CACHE=off``, or a user cache that cannot be created or written,
keeps the cache in the dataset's own state folder ``<dataset>/.stillbox/textures/`` (see
:mod:`ownership`), or none for a stream. Nothing here ever deletes an entry: the folder only
grows when textures or the code change (~4 MB for the bundled bank at its default size).

The renderer keeps its texture mipmaps here too (:func:`mipmap_key`): the driver's own chain
from ``glGenerateMipmap``, read back once and re-uploaded level by level by later processes,
so the texels sampled are the same bytes. On llvmpipe the first ``glGenerateMipmap`` of a
process JIT-compiles a blit shader, ~0.15-0.2 s of CPU; the key includes the GL vendor,
renderer and version strings (another driver, another chain).
"""

from __future__ import annotations

import hashlib
import os
import zlib
from pathlib import Path

import numpy as np

SUBDIR = "textures"  # under the user cache folder, or <dataset>/.stillbox/
ENV = "STILLBOX_CACHE"

_code_digest: str | None = None


def _code() -> str:
    """Digest of the code that makes texels: textures.py's and procedural.py's bytes and
    Pillow's version."""
    global _code_digest
    if _code_digest is None:
        import PIL

        # they sit next to this file (read, not imported: textures.py imports this module)
        h = hashlib.sha256()
        for name in ("textures.py", "procedural.py"):
            h.update(Path(__file__).with_name(name).read_bytes())
        h.update(PIL.__version__.encode())
        _code_digest = h.hexdigest()
    return _code_digest


def cache_key(texture_id: str, size: int, source: bytes | None) -> str:
    """sha256 hex of (id, size, source bytes or None, code digest)."""
    h = hashlib.sha256()
    for part in (texture_id.encode(), str(int(size)).encode(), _code().encode()):
        h.update(len(part).to_bytes(8, "little"))
        h.update(part)
    h.update(b"\x00" if source is None else b"\x01" + hashlib.sha256(source).digest())
    return h.hexdigest()


def user_cache_folder(environ=None) -> Path | None:
    """The per-user cache folder (not created): ``$STILLBOX_CACHE/textures``, else
    ``$XDG_CACHE_HOME/stillbox/textures`` or ``~/.cache/stillbox/textures``; None when
    ``STILLBOX_CACHE=off`` or no home folder is known."""
    env = os.environ if environ is None else environ
    chosen = env.get(ENV, "").strip()
    if chosen.lower() == "off":
        return None
    if chosen:
        return Path(chosen).expanduser() / SUBDIR
    base = env.get("XDG_CACHE_HOME", "").strip()
    if not base:
        home = env.get("HOME", "").strip()
        if not home:
            return None
        base = os.path.join(home, ".cache")
    return Path(base).expanduser() / "stillbox" / SUBDIR


def _usable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return folder.is_dir() and os.access(folder, os.W_OK | os.X_OK)


def cache_folder(state_dir: str | Path | None, environ=None) -> Path | None:
    """Where a process keeps texels and mipmaps: the user cache folder when it can be created
    and written, else ``<state_dir>/textures`` (a dataset's ``.stillbox`` folder), else None
    (no cache: every texture is made in memory)."""
    user = user_cache_folder(environ)
    if user is not None and _usable(user):
        return user
    return None if state_dir is None else Path(state_dir) / SUBDIR


class TextureCache:
    """``get(key, size)`` -> texels or None; ``put(key, img)``. Never raises for a bad file."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def _path(self, key: str) -> Path:
        return self.folder / f"{key}.rgb"

    def get(self, key: str, size: int) -> np.ndarray | None:
        raw = self.get_bytes(key, size * size * 3)
        return None if raw is None else np.frombuffer(raw, np.uint8).reshape(size, size, 3)

    def put(self, key: str, img: np.ndarray) -> None:
        self.put_bytes(key, np.ascontiguousarray(img, np.uint8).tobytes())

    def get_bytes(self, key: str, n: int) -> bytes | None:
        """The ``n`` bytes stored under ``key``, or None (missing, wrong length, bad CRC)."""
        try:
            data = self._path(key).read_bytes()
        except OSError:
            return None
        if len(data) != n + 4 or zlib.crc32(data[:n]) != int.from_bytes(data[n:], "little"):
            return None  # truncated or corrupt: the caller rebuilds and rewrites it
        return data[:n]

    def put_bytes(self, key: str, raw: bytes) -> None:
        """Best effort: a read-only or full disk only costs the rebuild next time."""
        path = self._path(key)
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as f:
                f.write(raw + zlib.crc32(raw).to_bytes(4, "little"))
            os.replace(tmp, path)
        except OSError:
            try:
                tmp.unlink()
            except OSError:
                pass


def mipmap_key(img: np.ndarray, renderer: str) -> str:
    """Key of the mipmap chain the GL driver ``renderer`` (vendor | renderer | version string)
    generated for texels ``img`` (as uploaded, rows already flipped)."""
    h = hashlib.sha256(b"mipmaps\x00" + renderer.encode() + b"\x00")
    h.update(repr(img.shape).encode())
    h.update(np.ascontiguousarray(img).tobytes())
    return h.hexdigest()
