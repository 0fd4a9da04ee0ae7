"""The disk edge: atomic files and staged shards.

Nothing partial ever sits inside a resolution root (the original loaders treat every
sub-folder as a shard). A shard is written into ``<out>/.stillbox/partial/<res>/<shard>/`` and
renamed into ``<out>/<res>/<shard>`` only when complete (``os.replace`` of a directory on the
same filesystem is atomic). Single files are written to a temporary name and renamed.
"""

from __future__ import annotations

import io
import os
import shutil
from pathlib import Path

import numpy as np

from ..core.config import OutputConfig
from . import index

STATE_DIR = ".stillbox"  # run state: config.json, partial/ staging; never a resolution root


def existing_ancestor(path: Path) -> Path:
    """``path`` itself if it exists, else its nearest existing parent."""
    path = Path(path)
    while not path.exists():
        path = path.parent
    return path


def output_dir_problem(out: Path) -> str | None:
    """Why ``out`` cannot be created or written as an output directory, or None if it can."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        return f"output path {out} exists and is not a directory"
    ancestor = existing_ancestor(out)
    if not ancestor.is_dir() or not os.access(ancestor, os.W_OK | os.X_OK):
        return f"output directory {out} is not writable"
    return None


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file + fsync + rename)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


_SUBSAMPLING = {"4:4:4": 0, "4:2:0": 2}  # Pillow's codes
_SIMPLEJPEG_SUBSAMPLING = {"4:4:4": "444", "4:2:0": "420"}


def encode_image(rgb: np.ndarray, output: OutputConfig) -> bytes:
    """``(H, W, 3) uint8`` -> JPEG/PNG bytes with ``output``'s image settings (deterministic
    for identical input and encoder). The writer and the in-memory stream both encode here.

    ``output.jpeg_encoder``: ``"simplejpeg"`` (the default since format 3: libjpeg-turbo,
    accurate integer DCT like Pillow, no Python image object per frame: ~3.7x faster at 64 px)
    or ``"pillow"`` (the bytes of format 1-2 datasets); other bytes, so it is part of the config."""
    return image_encoder(output)(rgb)


def image_encoder(output: OutputConfig):
    """``rgb (H, W, 3) uint8 -> bytes``: :func:`encode_image` with ``output``'s settings looked
    up once (a writer encodes every frame of a shard with the same ones)."""
    if output.image_format == "jpg" and output.jpeg_encoder == "simplejpeg":
        import simplejpeg

        kw = {"quality": int(output.jpeg_quality), "colorspace": "RGB",
              "colorsubsampling": _SIMPLEJPEG_SUBSAMPLING[output.jpeg_subsampling],
              "fastdct": False}
        encode = simplejpeg.encode_jpeg
        return lambda rgb: encode(np.ascontiguousarray(rgb, dtype=np.uint8), **kw)
    return lambda rgb: _encode_pillow(np.ascontiguousarray(rgb, dtype=np.uint8), output)


def _encode_pillow(rgb: np.ndarray, output: OutputConfig) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    im = Image.fromarray(rgb, "RGB")
    if output.image_format == "jpg":
        im.save(
            buf,
            format="JPEG",
            quality=int(output.jpeg_quality),
            subsampling=_SUBSAMPLING[output.jpeg_subsampling],
            optimize=False,
        )
    else:
        im.save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


_NPY_HEADERS: dict[tuple, bytes] = {}


def npy_bytes_header(shape: tuple[int, ...], dtype=np.float32) -> bytes:
    """The exact header ``np.save`` writes for a C-ordered array of ``shape`` and ``dtype``
    (cached: building it is ~0.1 ms of Python per frame, as much as writing a 64-px map)."""
    key = (tuple(int(n) for n in shape), np.dtype(dtype).str)
    head = _NPY_HEADERS.get(key)
    if head is None:
        probe = np.zeros(key[0], dtype=dtype)
        buf = io.BytesIO()
        np.save(buf, probe, allow_pickle=False)
        head = buf.getvalue()[:-probe.nbytes] if probe.nbytes else buf.getvalue()
        _NPY_HEADERS[key] = head
    return head


class ShardWriter:
    """Writes one shard of one resolution into staging, then publishes it atomically."""

    def __init__(
        self,
        out: Path,
        resolution: int,
        shard: str,
        output: OutputConfig,
        fsync: bool = False,
    ):
        self.final_dir = Path(out) / str(resolution) / shard
        self.stage_dir = Path(out) / STATE_DIR / "partial" / str(resolution) / shard
        self.output = output
        self.image_format = output.image_format
        self.depth_format = output.depth_format
        # Renames alone survive a killed process (the page cache stays); fsync of every file
        # is only needed against power loss and costs a lot on slow disks: opt-in.
        self.fsync = fsync
        self.bytes_written = 0
        if self.stage_dir.exists():  # left over by a crashed run: redo from scratch
            shutil.rmtree(self.stage_dir)
        self.stage_dir.mkdir(parents=True)
        self._stage = os.fspath(self.stage_dir)  # frames are joined as strings (per-frame cost)
        self._encode = image_encoder(output)

    def write_frame(self, scene_pos: int, frame: int, rgb: np.ndarray, depth: np.ndarray) -> None:
        """rgb ``(H, W, 3) uint8``; depth ``(H, W) float32`` metres (z-depth)."""
        self.write_frames(scene_pos, np.asarray(rgb)[None], np.asarray(depth)[None], first=frame)

    def write_frames(self, scene_pos: int, rgb: np.ndarray, depth: np.ndarray,
                     first: int = 0) -> None:
        """Frames ``first, first + 1, ...`` of a scene: rgb ``(N, H, W, 3) uint8``; depth
        ``(N, H, W) float32`` metres (z-depth). The same files as :meth:`write_frame` per
        frame, with the per-frame lookups done once."""
        stage, npy = self._stage, self.depth_format == "npy"
        encode = self._encode
        for k in range(len(rgb)):
            frame = first + k
            data = encode(rgb[k])
            _write_file(f"{stage}/{index.image_name(scene_pos, frame, self.image_format)}",
                        data)
            self.bytes_written += len(data)
            depth_path = f"{stage}/{index.depth_name(scene_pos, frame, self.depth_format)}"
            if npy:
                self.bytes_written += _write_npy(depth_path, depth[k])
            else:
                from .exr import write_exr_depth

                write_exr_depth(Path(depth_path), depth[k], self.output.exr_compression)
                self.bytes_written += os.stat(depth_path).st_size

    def write_extra(self, output: str, scene_pos: int, frame: int, array: np.ndarray) -> None:
        """One frame's extra output (:mod:`extras`: ``"flow"`` ``(H, W, 2) float32``,
        ``"normals"`` ``(H, W, 3) float32``, ``"instances"`` ``(H, W) uint16``)."""
        from . import extras

        path = f"{self._stage}/{extras.file_name(output, scene_pos, frame)}"
        if extras.SUFFIX[output] == ".npy":  # extras.encode's bytes: np.save of float32
            self.bytes_written += _write_npy(path, array)
        else:
            data = extras.encode(output, array)
            _write_file(path, data)
            self.bytes_written += len(data)

    def publish(self, metadata: dict) -> Path:
        """Write metadata.json last, fsync, and move the shard into the resolution root."""
        text = index.dumps(metadata)
        (self.stage_dir / index.METADATA_FILE).write_text(text)
        self.bytes_written += len(text)
        if self.fsync:
            _fsync_dir_files(self.stage_dir)
        self.final_dir.parent.mkdir(parents=True, exist_ok=True)
        if self.final_dir.exists():  # only possible with --overwrite semantics upstream
            shutil.rmtree(self.final_dir)
        os.replace(self.stage_dir, self.final_dir)
        return self.final_dir


def _write_npy(path: str, array: np.ndarray) -> int:
    """Write ``array`` as float32 in ``np.save``'s exact bytes, from the cached header and the
    array's own buffer (np.save builds its header per call: ~15 µs a 64 px file); returns the
    bytes written."""
    a = np.ascontiguousarray(array, dtype=np.float32)
    head = npy_bytes_header(a.shape)
    _write_file(path, head, memoryview(a).cast("B"))
    return len(head) + a.nbytes


def _write_file(path: str, *chunks) -> None:
    """Create ``path`` (mode 0o666 less the umask, as ``open(path, "wb")``) holding ``chunks``
    (bytes-like) in order, with plain ``os`` calls: half the CPU cost of a Python file object
    for a 64 px frame's two small files, the same bytes."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
    try:
        views = [memoryview(c).cast("B") for c in chunks]
        while views:
            n = os.writev(fd, views)
            while views and n >= len(views[0]):  # drop what was written (short writes are rare)
                n -= len(views[0])
                views.pop(0)
            if views and n:
                views[0] = views[0][n:]
    finally:
        os.close(fd)


def _fsync_dir_files(d: Path) -> None:
    for p in d.iterdir():
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def shard_is_complete(out: Path, resolution: int, shard: str) -> bool:
    """A published shard is complete by construction (rename happens last)."""
    return (Path(out) / str(resolution) / shard / index.METADATA_FILE).is_file()
