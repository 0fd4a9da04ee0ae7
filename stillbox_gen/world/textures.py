"""Texture bank: bundled photos, the user's own photos and procedural textures, by string id.

Texture ids (docs/conventions.md, "Scene description"):

- ``photo:<name>``  a bundled photo, ``stillbox_gen/photos/<name>.jpg``, package data read
  through :mod:`importlib.resources` (provenance and licences: ``assets/README.md`` and
  ``photos/licences.json``);
- ``user:<relative path>``  a photo under the directory given to :meth:`TextureBank.from_dir`,
  path relative to that directory with ``/`` separators;
- ``proc:<kind>:<n>``  a procedural texture of ``kind`` in :data:`PROC_KINDS` and integer seed
  ``n``, generated on demand from the id alone.

Every texture comes out as a ``(S, S, 3) uint8`` C-contiguous, read-only RGB array, ``S`` a power
of two (GL mipmaps), row 0 = top of the image. Photos are centre-cropped to a square (never
stretched) and resized with Lanczos. Procedural textures are tileable (they wrap seamlessly under
REPEAT), full of high-frequency detail (the trainer learns depth from motion parallax, which flat
colour does not carry) and byte-deterministic: they use PCG64 draws keyed by the id and only
IEEE-exact elementwise arithmetic (+, -, *, /, sqrt, floor; no sin/exp/pow, whose last bit may
vary with the CPU's SIMD code path), so the same id gives the same bytes in every process.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from .procedural import (  # noqa: F401 - re-exported: the bank's public names
    DEFAULT_SIZE,
    PROC_KINDS,
    TextureError,
    procedural_ids,
    procedural_texture,
)

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

PHOTO_EXTENSIONS = (".jpg", ".jpeg", ".png")
DEFAULT_NUM_PROCEDURAL = 10  # two of each kind next to the 11 bundled photos
#: the bundled photos: package data, so an installed wheel has them (a Traversable, a Path here)
BUNDLED_DIR: Traversable = resources.files("stillbox_gen") / "photos"
LICENCES_FILE = "licences.json"


# ----------------------------------------------------------------------------- procedural
# (stillbox_gen/world/procedural.py; names re-exported here, where callers have always found them)

# ----------------------------------------------------------------------------- photos


def load_photo(path: str | Path | Traversable, size: int) -> np.ndarray:
    """A photo file as ``(size, size, 3) uint8``: EXIF orientation applied, centred square crop,
    Lanczos resize. Raises :class:`TextureError` naming the file if it cannot be decoded."""
    path = Path(path) if isinstance(path, str) else path  # a Path or any Traversable
    try:
        with path.open("rb") as f, Image.open(f) as im:
            im = ImageOps.exif_transpose(im).convert("RGB")
            w, h = im.size
            s = min(w, h)
            box = ((w - s) // 2, (h - s) // 2, (w - s) // 2 + s, (h - s) // 2 + s)
            im = im.resize((size, size), Image.Resampling.LANCZOS, box=box)
            return np.ascontiguousarray(np.asarray(im, dtype=np.uint8))
    except (OSError, UnidentifiedImageError, ValueError, Image.DecompressionBombError) as exc:
        raise TextureError(f"cannot read texture image {str(path)!r}: {exc}") from None


def _decode_problem(path: Path) -> str | None:
    """Why the image at ``path`` (header already read) does not decode, or None. Cheap: a
    JPEG is decoded at 1/8 scale (``draft``: every entropy-coded scan is still read, so a
    truncated file fails), a PNG has its chunks and CRCs checked (``verify``)."""
    try:
        with Image.open(path) as im:
            if im.format == "JPEG":
                im.draft("RGB", (max(1, im.size[0] // 8), max(1, im.size[1] // 8)))
                im.load()
            else:
                im.verify()
    except Exception as exc:  # noqa: BLE001 - any decoder failure is a bad photo
        return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    return None


def _scan_photos(root: Path) -> list[str]:
    """Relative posix paths of readable images under ``root`` (recursive, sorted; symlinked
    folders are not followed). An image whose header announces more than PIL's decompression-
    bomb limit (``Image.MAX_IMAGE_PIXELS``) is refused with a TextureError naming it."""
    found = []
    for p in root.rglob("*"):
        if p.suffix.lower() not in PHOTO_EXTENSIONS or not p.is_file():
            continue
        try:
            with Image.open(p) as im:  # header only: cheap, rejects non-images
                if im.size[0] < 1 or im.size[1] < 1:
                    continue
                pixels = im.size[0] * im.size[1]
        except (OSError, UnidentifiedImageError, ValueError):
            continue
        except Image.DecompressionBombError:
            pixels = None
        if pixels is None or (Image.MAX_IMAGE_PIXELS and pixels > Image.MAX_IMAGE_PIXELS):
            raise TextureError(f"texture image {str(p)!r} is too large to decode safely (over "
                               f"{Image.MAX_IMAGE_PIXELS} pixels): remove or shrink it")
        problem = _decode_problem(p)
        if problem:  # a truncated photo would pass the header and fail a shard mid-run
            raise TextureError(f"texture image {str(p)!r} does not decode ({problem}): remove "
                               "or repair it")
        found.append(p.relative_to(root).as_posix())
    return sorted(found)


def bundled_photo_files(photo_dir: Traversable = BUNDLED_DIR) -> list[Traversable]:
    """The bundled ``*.jpg`` files, sorted by name; TextureError if the package lacks them."""
    if not photo_dir.is_dir():
        raise TextureError(f"bundled texture directory {str(photo_dir)!r} is missing "
                           "(a broken install: reinstall stillbox)")
    files = sorted((p for p in photo_dir.iterdir() if p.name.endswith(".jpg") and p.is_file()),
                   key=lambda p: p.name)
    if not files:
        raise TextureError(f"bundled texture directory {str(photo_dir)!r} holds no .jpg")
    return files


def bundled_licences(photo_dir: Traversable = BUNDLED_DIR) -> list[dict]:
    """``photos/licences.json``: one ``{"file", "id", "source", "licence", ...}`` per photo."""
    try:
        return json.loads(photo_dir.joinpath(LICENCES_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise TextureError(f"cannot read the bundled texture licences: {e}") from None


# ----------------------------------------------------------------------------- bank


class TextureBank:
    """A set of texture ids plus a cached loader for them.

    ``ids`` are the ids a scene draws from (:meth:`palette`); :meth:`get` resolves any valid id
    (a scene saved with another bank can be re-rendered as long as its files exist).
    """

    def __init__(self, ids: tuple[str, ...], *, size: int = DEFAULT_SIZE,
                 user_dir: str | Path | None = None,
                 photo_dir: str | Path | Traversable = BUNDLED_DIR,
                 cache_size: int = 64, cache_dir: str | Path | None = None) -> None:
        if size < 8 or size > 4096 or size & (size - 1):
            raise TextureError(f"texture size must be a power of two in [8, 4096], got {size}")
        if not ids:
            raise TextureError("a texture bank needs at least one texture id")
        self._ids = tuple(sorted(set(ids)))
        self._size = int(size)
        self._user_dir = None if user_dir is None else Path(user_dir)
        self._photo_dir = Path(photo_dir) if isinstance(photo_dir, str) else photo_dir
        self._cache: OrderedDict[str, np.ndarray] = OrderedDict()
        self._cache_size = max(1, int(cache_size))
        self._disk = None  # on-disk cache of decoded texels (texture_cache), opt-in
        if cache_dir is not None:
            from .texture_cache import TextureCache

            self._disk = TextureCache(cache_dir)

    @classmethod
    def bundled(cls, num_procedural: int = DEFAULT_NUM_PROCEDURAL, size: int = DEFAULT_SIZE,
                cache_dir: str | Path | None = None) -> TextureBank:
        """The bundled photos (``stillbox_gen/photos``) plus ``num_procedural`` procedural
        ids. ``cache_dir``: on-disk texel cache (:mod:`texture_cache`), None for none."""
        photos = sorted(f"photo:{p.name[:-len('.jpg')]}" for p in bundled_photo_files())
        return cls(tuple(photos) + procedural_ids(num_procedural), size=size,
                   cache_dir=cache_dir)

    @classmethod
    def from_dir(cls, path: str | Path, num_procedural: int = DEFAULT_NUM_PROCEDURAL,
                 size: int = DEFAULT_SIZE, cache_dir: str | Path | None = None) -> TextureBank:
        """Every readable ``.jpg/.jpeg/.png`` under ``path`` (recursive, sorted) as
        ``user:<relative path>`` ids, plus ``num_procedural`` procedural ids (0 for photos only).
        Raises :class:`TextureError` naming ``path`` if it holds no readable image."""
        root = Path(path).expanduser()
        if not root.is_dir():
            what = "does not exist" if not (root.exists() or root.is_symlink()) else \
                "is not a directory" if root.exists() else "is a broken symlink or a symlink loop"
            raise TextureError(f"texture directory {str(root)!r} {what}")
        photos = _scan_photos(root)
        if not photos:
            raise TextureError(f"no readable .jpg/.jpeg/.png image found under {str(root)!r}")
        ids = tuple(f"user:{p}" for p in photos) + procedural_ids(num_procedural)
        return cls(ids, size=size, user_dir=root, cache_dir=cache_dir)

    @property
    def ids(self) -> tuple[str, ...]:
        """All ids of the bank, sorted (stable across runs and machines)."""
        return self._ids

    @property
    def cache_dir(self) -> Path | None:
        """The on-disk texel cache folder (:mod:`texture_cache`), None without one."""
        return None if self._disk is None else self._disk.folder

    @property
    def size(self) -> int:
        """Side length in texels of every texture :meth:`get` returns."""
        return self._size

    def __len__(self) -> int:
        return len(self._ids)

    def __contains__(self, texture_id: object) -> bool:
        return texture_id in self._ids

    def get(self, texture_id: str) -> np.ndarray:
        """``(size, size, 3) uint8`` RGB, C-contiguous, read-only, cached (LRU)."""
        img = self._cache.get(texture_id)
        if img is not None:
            self._cache.move_to_end(texture_id)
            return img
        img = self._cached_make(texture_id)
        img.setflags(write=False)
        self._cache[texture_id] = img
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return img

    def _make(self, texture_id: str) -> np.ndarray:
        scheme, _, rest = str(texture_id).partition(":")
        if scheme == "proc":
            kind, _, n = rest.partition(":")
            try:
                seed = int(n)
            except ValueError:
                raise TextureError(f"bad procedural texture id {texture_id!r}; "
                                   "expected proc:<kind>:<integer>") from None
            if seed < 0:
                raise TextureError(f"bad procedural texture id {texture_id!r}: negative seed")
            return procedural_texture(kind, seed, self._size)
        return load_photo(self._photo_path(texture_id), self._size)

    def _photo_path(self, texture_id: str):
        """The image file of a ``photo:`` / ``user:`` id; TextureError for any other id."""
        scheme, _, rest = str(texture_id).partition(":")
        if scheme == "photo":
            path = self._photo_dir.joinpath(f"{rest}.jpg")
            if not rest or "/" in rest or not path.is_file():
                raise TextureError(f"no bundled photo for id {texture_id!r} in "
                                   f"{str(self._photo_dir)!r}")
            return path
        if scheme == "user":
            if self._user_dir is None:
                raise TextureError(f"texture id {texture_id!r} needs a user texture directory "
                                   "(TextureBank.from_dir)")
            path = (self._user_dir / rest).resolve()
            if not rest or not path.is_relative_to(self._user_dir.resolve()) or not path.is_file():
                raise TextureError(f"no file for texture id {texture_id!r} under "
                                   f"{str(self._user_dir)!r}")
            return path
        raise TextureError(f"unknown texture id {texture_id!r}; expected photo:, user: or proc:")

    def _cached_make(self, texture_id: str) -> np.ndarray:
        """:meth:`_make` through the on-disk cache (:mod:`texture_cache`), when there is one."""
        if self._disk is None:
            return self._make(texture_id)
        from .texture_cache import cache_key

        source = None
        if not str(texture_id).startswith("proc:"):
            path = self._photo_path(texture_id)
            try:
                source = path.read_bytes()
            except OSError as exc:
                raise TextureError(f"cannot read texture image {str(path)!r}: {exc}") from None
        key = cache_key(texture_id, self._size, source)
        img = self._disk.get(key, self._size, source)
        if img is None:
            img = self._make(texture_id)
            self._disk.put(key, img, source)
        return img

    def palette(self, rng: np.random.Generator, k: int, procedural: bool = True
                ) -> tuple[str, ...]:
        """``k`` ids for one scene: distinct if the bank has at least ``k`` ids, otherwise every
        id once (shuffled) then random repeats. Draws only from ``rng``. ``procedural=False``:
        from the photos only (all ids when the bank has no photo)."""
        if k < 1:
            raise TextureError(f"palette size must be >= 1, got {k}")
        ids = self._ids
        if not procedural:
            ids = tuple(i for i in ids if not i.startswith("proc:")) or ids
        n = len(ids)
        if k <= n:
            picks = rng.choice(n, size=k, replace=False)
        else:
            picks = np.concatenate([rng.permutation(n), rng.integers(0, n, size=k - n)])
        return tuple(ids[int(i)] for i in picks)
