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

File: ``<dir>/<key>.tex`` = a 104-byte header (magic ``STBXTEX2``, the key's 32 bytes, the
sha256 of the source bytes the entry was derived from — the photo file, or the level-0 texels
of a mipmap chain; zeros for a procedural texture — and the sha256 of the payload) followed by
the payload (the ``(S, S, 3) uint8`` texels, or a mipmap chain). The cache is a cache, not a
source of truth: an entry is used only if it is a regular file (opened without following a
symlink and without blocking, so a FIFO, a device or a link to ``/dev/zero`` is never read),
its size is exactly the header plus the expected payload (reads are bounded by it), and its
key, source digest and payload digest all match; anything else is ignored and rebuilt (the
rename replaces the bad name itself, never a symlink's target). Writes are atomic (temp name
+ rename), so workers sharing the folder never see half a file. A folder the cache creates is
``0700``. What this does not defend against (docs/safety.md): a user who can write the cache
folder can still write a consistent entry with other texels.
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
import stat
from pathlib import Path

import numpy as np

SUBDIR = "textures"  # under the user cache folder, or <dataset>/.stillbox/
ENV = "STILLBOX_CACHE"
SUFFIX = ".tex"  # format 2 (the CRC-only ``.rgb`` entries of format 1 are never read)
MAGIC = b"STBXTEX2"
HEADER = len(MAGIC) + 3 * 32  # magic, key, source digest, payload digest
NO_SOURCE = bytes(32)  # the source digest of a procedural texture (made from its id alone)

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


def _make_private(folder: Path) -> None:
    """Create ``folder`` (and missing parents) so that the folder itself is ``0700``: only
    its owner may plant entries (an existing folder keeps its mode: the user chose it)."""
    if not folder.is_dir():
        folder.parent.mkdir(parents=True, exist_ok=True)
        try:
            folder.mkdir(mode=0o700)
        except FileExistsError:
            pass  # another worker made it first


def _usable(folder: Path) -> bool:
    try:
        _make_private(folder)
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


def source_digest(source: bytes | None) -> bytes:
    """The 32-byte digest an entry records of the bytes it was derived from (None: none)."""
    return NO_SOURCE if source is None else hashlib.sha256(source).digest()


class TextureCache:
    """``get(key, size, source)`` -> texels or None; ``put(key, img, source)``. Never raises
    for a bad file, never blocks on one, never reads more than the expected size."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def _path(self, key: str) -> Path:
        return self.folder / f"{key}{SUFFIX}"

    def get(self, key: str, size: int, source: bytes | None = None) -> np.ndarray | None:
        raw = self.get_bytes(key, size * size * 3, source_digest(source))
        return None if raw is None else np.frombuffer(raw, np.uint8).reshape(size, size, 3)

    def put(self, key: str, img: np.ndarray, source: bytes | None = None) -> None:
        self.put_bytes(key, np.ascontiguousarray(img, np.uint8).tobytes(),
                       source_digest(source))

    def get_bytes(self, key: str, n: int, source: bytes = NO_SOURCE) -> bytes | None:
        """The ``n`` payload bytes stored under ``key`` whose entry says it was derived from
        the source digest ``source`` (32 bytes), or None: missing, not a regular file (FIFO,
        device, symlink), wrong size, or any digest mismatch."""
        want = HEADER + n
        flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
        try:
            fd = os.open(self._path(key), flags | getattr(os, "O_CLOEXEC", 0))
        except (OSError, ValueError):
            return None  # missing, or a symlink (ELOOP under O_NOFOLLOW)
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode) or st.st_size != want:
                return None  # a FIFO or device never gets a read; a wrong size is stale
            chunks, got = [], 0
            while got < want:  # bounded: never more than the expected size
                chunk = os.read(fd, want - got)
                if not chunk:
                    return None  # shrank under us
                chunks.append(chunk)
                got += len(chunk)
        except OSError:
            return None
        finally:
            os.close(fd)
        data = b"".join(chunks)
        payload = data[HEADER:]
        if (data[:8] != MAGIC or data[8:40] != bytes.fromhex(key) or data[40:72] != source
                or data[72:104] != hashlib.sha256(payload).digest()):
            return None  # another entry's file, tampered or corrupt: the caller rebuilds it
        return payload

    def put_bytes(self, key: str, raw: bytes, source: bytes = NO_SOURCE) -> None:
        """Best effort: a read-only or full disk only costs the rebuild next time. Replaces
        whatever name is there (a bad entry, a FIFO, a symlink itself — never its target)."""
        path = self._path(key)
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        header = MAGIC + bytes.fromhex(key) + source + hashlib.sha256(raw).digest()
        try:
            _make_private(self.folder)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC
                         | getattr(os, "O_NOFOLLOW", 0), 0o600)
            with os.fdopen(fd, "wb") as f:
                f.write(header)
                f.write(raw)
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
