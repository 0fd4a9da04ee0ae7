"""What a shard task reports about its own process, and the executors' failure-injection test
hook (:mod:`executors`' module docstring lists the variables). Stdlib only: imported by
worker processes before anything else."""

from __future__ import annotations

import errno
import os
from pathlib import Path


def memory() -> dict[str, int]:
    """The pid, resident and peak resident memory of this process (kB, from /proc; 0 elsewhere)."""
    rss = peak = 0
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1])
                elif line.startswith("VmHWM:"):
                    peak = int(line.split()[1])
    except OSError:
        pass
    return {"pid": os.getpid(), "rss_kb": rss, "peak_rss_kb": peak}


def maybe_inject_failure(shard: int, out: Path, in_process: bool) -> None:
    """Test hook: ``STILLBOX_FAIL_SHARDS="3,5"`` makes those shards fail;
    ``STILLBOX_FAIL_MODE`` (comma-separated) = ``raise`` (default: every attempt raises),
    ``crash`` (the worker process exits as if OOM-killed; pool/Ray only), ``enospc`` (an
    ``OSError`` "No space left on device"), plus ``once`` (only the first attempt fails)."""
    spec = os.environ.get("STILLBOX_FAIL_SHARDS", "")
    if not spec or str(shard) not in [s.strip() for s in spec.split(",")]:
        return
    mode = {m.strip() for m in os.environ.get("STILLBOX_FAIL_MODE", "raise").split(",")}
    if "once" in mode:
        marker = out / ".stillbox" / f"injected-{shard}"
        if marker.exists():
            return
        marker.write_text("1")
    if "crash" in mode and not in_process:
        os._exit(137)  # what an OOM kill looks like to the pool
    if "enospc" in mode:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(out))
    raise RuntimeError(f"injected failure in shard {shard}")
