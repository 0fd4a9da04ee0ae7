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
import zlib
from collections import OrderedDict
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

PROC_KINDS = ("noise", "checker", "stripes", "cells", "marble")
PHOTO_EXTENSIONS = (".jpg", ".jpeg", ".png")
DEFAULT_SIZE = 256
DEFAULT_NUM_PROCEDURAL = 10  # two of each kind next to the 11 bundled photos
#: the bundled photos: package data, so an installed wheel has them (a Traversable, a Path here)
BUNDLED_DIR: Traversable = resources.files(__package__) / "photos"
LICENCES_FILE = "licences.json"


class TextureError(ValueError):
    """A texture id or texture directory cannot be resolved. The message names it."""


# ----------------------------------------------------------------------------- procedural


def procedural_ids(count: int) -> tuple[str, ...]:
    """The first ``count`` procedural ids: kinds in turn, seeds 0, 1, ... (``proc:noise:0``,
    ``proc:checker:0``, ..., ``proc:marble:0``, ``proc:noise:1``, ...)."""
    return tuple(f"proc:{PROC_KINDS[i % len(PROC_KINDS)]}:{i // len(PROC_KINDS)}"
                 for i in range(count))


def procedural_texture(kind: str, n: int, size: int = DEFAULT_SIZE) -> np.ndarray:
    """Texture ``proc:<kind>:<n>`` as ``(size, size, 3) uint8``. Tileable; depends only on
    ``(kind, n, size)``; the random draws do not depend on ``size``, so sizes show the same
    pattern at different resolutions."""
    if kind not in _GENERATORS:
        raise TextureError(f"unknown procedural texture kind {kind!r}; choose from {PROC_KINDS}")
    rng = np.random.default_rng([zlib.crc32(kind.encode()), int(n)])
    x = (np.arange(size, dtype=np.float64) + 0.5) / size  # texel centres in [0, 1)
    img = _GENERATORS[kind](rng, x)
    out = np.clip(img * 255.0 + 0.5, 0.0, 255.0).astype(np.uint8)
    return np.ascontiguousarray(out)


def _smooth(f: np.ndarray) -> np.ndarray:
    return f * f * (3.0 - 2.0 * f)


def _lattice_interp(lat: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Periodic smoothstep interpolation of a ``(g, g)`` lattice at texel coords ``x`` (S,)."""
    g = lat.shape[0]
    t = x * g
    i0 = np.floor(t).astype(np.int64)
    f = _smooth(t - i0)
    i0 %= g
    i1 = (i0 + 1) % g
    a = lat[:, i0] * (1.0 - f) + lat[:, i1] * f  # (g, S): interpolated along columns
    return a[i0, :] * (1.0 - f)[:, None] + a[i1, :] * f[:, None]  # (S, S)


def _fbm(rng: np.random.Generator, x: np.ndarray, base: int, octaves: int,
         gain: float) -> np.ndarray:
    """Multi-octave periodic value noise, normalised to [0, 1]. Lattice ``base * 2**o``."""
    out = np.zeros((x.size, x.size))
    amp = 1.0
    for o in range(octaves):
        g = base * 2**o
        out += amp * _lattice_interp(rng.random((g, g)), x)
        amp *= gain
    return _normalise(out)


def _normalise(f: np.ndarray) -> np.ndarray:
    lo, hi = f.min(), f.max()
    return (f - lo) / (hi - lo) if hi > lo else np.zeros_like(f)


def _palette(rng: np.random.Generator, k: int) -> np.ndarray:
    """``(k, 3)`` colours in [0, 1] alternating dark and bright, so ramps have contrast."""
    col = rng.random((k, 3))
    bright = np.where(np.arange(k) % 2 == 0, rng.uniform(0.15, 0.45, k), rng.uniform(0.8, 1.0, k))
    return col / np.maximum(col.max(axis=1, keepdims=True), 1e-6) * bright[:, None]


def _ramp(t: np.ndarray, colours: np.ndarray) -> np.ndarray:
    """Piecewise-linear colour ramp: t (S, S) in [0, 1] -> (S, S, 3)."""
    k = colours.shape[0]
    s = np.clip(t, 0.0, 1.0) * (k - 1)
    i0 = np.minimum(np.floor(s).astype(np.int64), k - 2)
    f = (s - i0)[..., None]
    return colours[i0] * (1.0 - f) + colours[i0 + 1] * f


def _tri(q: np.ndarray) -> np.ndarray:
    """Triangle wave of period 1 in [0, 1] (a sin-free, bit-exact periodic profile)."""
    return np.abs(2.0 * (q - np.floor(q)) - 1.0)


def _detail(rng: np.random.Generator, x: np.ndarray, depth: float) -> np.ndarray:
    """Fine luminance grain in [1 - depth, 1], (S, S, 1): keeps large flat areas textured."""
    return (1.0 - depth + depth * _fbm(rng, x, 16, 4, 0.7))[..., None]


def _gen_noise(rng: np.random.Generator, x: np.ndarray) -> np.ndarray:
    base = int(rng.integers(2, 7))
    field = _fbm(rng, x, base, 7, float(rng.uniform(0.6, 0.75)))
    img = _ramp(field, _palette(rng, 5))
    # Independent per-channel noise: colour variation that is not a function of luminance.
    tint = np.stack([_fbm(rng, x, 8, 4, 0.6) for _ in range(3)], axis=-1)
    return (0.75 * img + 0.25 * tint) * _detail(rng, x, 0.6)


def _gen_checker(rng: np.random.Generator, x: np.ndarray) -> np.ndarray:
    k = int(rng.integers(6, 25))
    colours = _palette(rng, k * k).reshape(k, k, 3)
    rng.shuffle(colours.reshape(-1, 3))  # no dark/bright diagonal order
    ci = np.floor(x * k).astype(np.int64) % k
    img = colours[ci[:, None], ci[None, :]]
    parity = ((ci[:, None] + ci[None, :]) % 2)[..., None]
    return img * (0.7 + 0.3 * parity) * _detail(rng, x, 0.5)


def _gen_stripes(rng: np.random.Generator, x: np.ndarray) -> np.ndarray:
    a, b = 0, 0
    while a == 0 and b == 0:
        a, b = (int(v) for v in rng.integers(-3, 4, 2))
    m = int(rng.integers(3, 9))  # stripes per repeat along the wave vector
    warp = _fbm(rng, x, 3, 4, 0.5)
    q = m * (a * x[:, None] + b * x[None, :]) + float(rng.uniform(0.5, 2.0)) * warp
    img = _ramp(_smooth(_tri(q)), _palette(rng, 4))
    return img * _detail(rng, x, 0.55)


def _gen_cells(rng: np.random.Generator, x: np.ndarray) -> np.ndarray:
    g = int(rng.integers(6, 17))
    jitter = rng.random((g, g, 2))
    colours = _palette(rng, g * g)
    rng.shuffle(colours)
    t = x * g
    ci = np.floor(t).astype(np.int64)
    d1 = np.full((x.size, x.size), np.inf)
    d2 = np.full_like(d1, np.inf)
    idx = np.zeros(d1.shape, dtype=np.int64)
    for di in (-1, 0, 1):  # 3x3 neighbour cells of the jittered grid (rows)
        for dj in (-1, 0, 1):
            ni = (ci + di)[:, None]
            nj = (ci + dj)[None, :]
            wi, wj = ni % g, nj % g  # wrapped lookups: the texture tiles
            dy = ni + jitter[wi, wj, 0] - t[:, None]
            dx = nj + jitter[wi, wj, 1] - t[None, :]
            d = dx * dx + dy * dy
            closer = d < d1
            d2 = np.where(closer, d1, np.minimum(d2, d))
            idx = np.where(closer, wi * g + wj, idx)
            d1 = np.where(closer, d, d1)
    edge = np.clip((np.sqrt(d2) - np.sqrt(d1)) / 0.12, 0.0, 1.0)[..., None]
    img = colours[idx] * (0.35 + 0.65 * edge)
    return img * _detail(rng, x, 0.5)


def _gen_marble(rng: np.random.Generator, x: np.ndarray) -> np.ndarray:
    a, b = (int(v) for v in rng.integers(1, 4, 2))
    turb = _fbm(rng, x, 4, 6, 0.6)
    q = 0.5 * (a * x[:, None] + b * x[None, :]) * int(rng.integers(2, 5)) * 2 + 2.5 * turb
    v = 1.0 - _tri(q)
    v = v * v * v  # thin bright veins (integer power: exact)
    img = _ramp(0.35 * turb + 0.65 * v, _palette(rng, 3))
    return img * _detail(rng, x, 0.35)


_GENERATORS = {
    "noise": _gen_noise,
    "checker": _gen_checker,
    "stripes": _gen_stripes,
    "cells": _gen_cells,
    "marble": _gen_marble,
}
assert tuple(_GENERATORS) == PROC_KINDS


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
        img = self._disk.get(key, self._size)
        if img is None:
            img = self._make(texture_id)
            self._disk.put(key, img)
        return img

    def palette(self, rng: np.random.Generator, k: int) -> tuple[str, ...]:
        """``k`` ids for one scene: distinct if the bank has at least ``k`` ids, otherwise every
        id once (shuffled) then random repeats. Draws only from ``rng``."""
        if k < 1:
            raise TextureError(f"palette size must be >= 1, got {k}")
        n = len(self._ids)
        if k <= n:
            picks = rng.choice(n, size=k, replace=False)
        else:
            picks = np.concatenate([rng.permutation(n), rng.integers(0, n, size=k - n)])
        return tuple(self._ids[int(i)] for i in picks)
