"""A run's TensorBoard event files, cut back to the checkpoint's step when it resumes.

A killed ``fit`` has logged events after its last checkpoint, and the resumed run logs those
steps again. TensorBoard's ``purge_step`` only asks readers to hide the older copies (and
readers that do not honour it, or read the files themselves, see every step twice), so on
``--resume`` :func:`cut_events` rewrites the event files the run wrote, keeping only what the
resumed run will not write again: the events of steps ``1..step`` (training steps start at 1)
and the files' own bookkeeping (``file_version``, session logs). The run-level records at step
0 (the config text, the hyper-parameters written at the end) go too: the resumed run writes
them afresh. Each file is replaced atomically (a temp file, then a rename), and only when it
holds something to drop.

Only files this project wrote are touched: regular files (not symlinks) directly in
``RUN/tb/`` named ``events.out.tfevents.*`` + :data:`SUFFIX` (``RunLogger`` names its files so).
Anything else there (your own event files, files of runs from before this rule) is left as
it is; ``purge_step`` still hides its later steps from TensorBoard.

Records are TFRecord frames (``uint64 length``, ``uint32`` masked CRC32C of the length, data,
``uint32`` masked CRC32C of the data). A ``kill -9`` can tear the last one: reading stops at
the first frame that is short, whose length CRC is wrong or whose data is not an ``Event``
(the data CRC is not recomputed: tensorboard's pure-Python CRC32C reads ~1.4 MB/s).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from pathlib import Path

#: the end of every event file name ``RunLogger`` writes (``SummaryWriter(filename_suffix=)``)
SUFFIX = ".stillbox"
_PREFIX = "events.out.tfevents."
_TMP = ".cut-events-"  # temp files of a rewrite (no "tfevents" in the name: TensorBoard skips)


def own_event_files(tb_dir: Path) -> list[Path]:
    """The event files the project wrote in ``tb_dir`` (see the module docstring), sorted."""
    tb_dir = Path(tb_dir)
    if not tb_dir.is_dir() or tb_dir.is_symlink():
        return []
    return sorted(p for p in tb_dir.iterdir()
                  if p.name.startswith(_PREFIX) and p.name.endswith(SUFFIX)
                  and p.is_file() and not p.is_symlink())


def read_records(path: Path) -> Iterator[tuple[bytes, object]]:
    """``(raw frame bytes, event_pb2.Event)`` for each whole record of ``path``, in order,
    up to the first torn or garbled one."""
    from tensorboard.compat.proto import event_pb2
    from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import masked_crc32c

    with open(path, "rb") as f:
        while True:
            head = f.read(12)
            if len(head) < 12:
                return
            (length,), (crc,) = struct.unpack("<Q", head[:8]), struct.unpack("<I", head[8:])
            if masked_crc32c(head[:8]) != crc:
                return
            rest = f.read(length + 4)
            if len(rest) < length + 4:
                return
            event = event_pb2.Event()
            try:
                event.ParseFromString(rest[:length])
            except Exception:  # noqa: BLE001 - protobuf's DecodeError: a garbled frame
                return
            yield head + rest, event


def _kept(event, step: int) -> bool:
    if event.HasField("summary"):
        return 1 <= event.step <= step
    return event.step <= step  # file_version (step 0), session logs


def cut_events(tb_dir: Path, step: int) -> int:
    """Rewrite this project's event files in ``tb_dir`` keeping the events of steps
    ``1..step`` and the bookkeeping (module docstring); returns the events dropped. Temp files
    of a rewrite that a kill interrupted are removed first."""
    tb_dir = Path(tb_dir)
    if not tb_dir.is_dir() or tb_dir.is_symlink():
        return 0
    for p in tb_dir.glob(f"{_TMP}*"):
        if p.is_file() and not p.is_symlink():
            p.unlink()
    dropped = 0
    for path in own_event_files(tb_dir):
        # two passes, one frame in memory at a time (image events make files large)
        total = kept = size = 0
        for raw, event in read_records(path):
            total, size = total + 1, size + len(raw)
            kept += _kept(event, step)
        if kept == total and size == path.stat().st_size:
            continue  # nothing after the checkpoint, nothing torn: the file stays as it is
        dropped += total - kept
        tmp = tb_dir / f"{_TMP}{os.getpid()}"
        try:
            with open(tmp, "wb") as f:
                f.writelines(raw for raw, event in read_records(path) if _kept(event, step))
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    return dropped
