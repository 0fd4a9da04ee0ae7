"""Process helpers of the kill and chaos tests (Linux /proc): the children of a process."""

from __future__ import annotations

from pathlib import Path


def child_pids(pid: int, *, skip: bytes | None = None, need: bytes | None = None) -> list[int]:
    """Pids of ``pid``'s direct children ([] once it is gone), without those whose command line
    contains ``skip`` and, given ``need``, only those whose command line contains it (a child
    that ends while it is read is left out when either is given)."""
    try:
        kids = [int(k) for k in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []
    if skip is None and need is None:
        return kids
    out = []
    for k in kids:
        try:
            cmd = Path(f"/proc/{k}/cmdline").read_bytes()
        except OSError:
            continue
        if (skip is None or skip not in cmd) and (need is None or need in cmd):
            out.append(k)
    return out
