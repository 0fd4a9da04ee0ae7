"""Feedback on long work: tqdm bars on a terminal, plain progress lines in logs.

- :class:`ProgressLines`: when stdout is not a terminal (``nohup``, a cluster scheduler, ``>
  log``), a line such as ``generate: 1200/8000 frames (15%), shards 3/16, 402 frames/s, ETA
  0:00:17`` at the start, at most every ``interval`` seconds, and at the end. ``generate`` and
  ``fit`` use it (``--progress-every SECONDS``); on a terminal they show a tqdm bar instead.
- :func:`bar`: a tqdm bar on stderr that shows only when stderr is a terminal (``eval``,
  ``infer``, ``verify``, ``export``), so logs get no carriage-return noise.
- :class:`Progress`: the generation bar and lines: frames counted as they are written (per
  scene in-process, per shard from worker processes); shards already complete before a resumed
  run count as done from the start.
"""

from __future__ import annotations

import sys
import time

DEFAULT_INTERVAL = 30.0  # seconds between plain progress lines


def format_duration(seconds: float) -> str:
    """``h:mm:ss`` (``?`` when unknown)."""
    if not seconds >= 0 or seconds == float("inf"):
        return "?"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class ProgressLines:
    """Plain ``label: done/total unit (pct), rate, ETA`` lines for logs.

    ``enabled`` None = only when ``stream`` (default stdout) is not a terminal. The rate counts
    the work of this run only (``initial`` = work already done, e.g. a resumed run), so the ETA
    holds for a resumed run too. ``interval`` 0 = a line on every update."""

    def __init__(self, label: str, total: int, unit: str, *, initial: int = 0,
                 interval: float = DEFAULT_INTERVAL, enabled: bool | None = None,
                 stream=None, clock=time.monotonic):
        self.label, self.total, self.unit = label, int(total), unit
        self.done = self.initial = int(initial)
        self.interval = float(interval)
        self.stream = stream if stream is not None else sys.stdout
        self.enabled = (not _isatty(self.stream)) if enabled is None else bool(enabled)
        self._clock = clock
        self._t0 = self._last = clock()
        self.lines = 0
        if self.enabled:
            self._emit("")

    def update(self, n: int = 0, extra: str = "", *, done: int | None = None) -> None:
        """Add ``n`` (or set ``done``); print a line if ``interval`` has passed."""
        self.done = int(done) if done is not None else self.done + int(n)
        if self.enabled and self._clock() - self._last >= self.interval:
            self._emit(extra)

    def close(self, extra: str = "") -> None:
        """The last line (always, when enabled)."""
        if self.enabled:
            self._emit(extra, final=True)
            self.enabled = False

    def line(self, extra: str = "", final: bool = False) -> str:
        elapsed = self._clock() - self._t0
        work = self.done - self.initial
        rate = work / elapsed if elapsed > 0 else 0.0
        pct = f" ({100.0 * self.done / self.total:.0f}%)" if self.total > 0 else ""
        parts = [f"{self.label}: {self.done}/{self.total} {self.unit}{pct}"]
        if extra:
            parts.append(extra)
        if work > 0:
            parts.append(f"{_rate(rate)} {self.unit}/s")
        if final:
            parts.append(f"took {format_duration(elapsed)}")
        elif work > 0:
            parts.append(f"ETA {format_duration((self.total - self.done) / rate)}")
        return ", ".join(parts)

    def _emit(self, extra: str, final: bool = False) -> None:
        print(self.line(extra, final), file=self.stream, flush=True)
        self._last = self._clock()
        self.lines += 1


def _rate(r: float) -> str:
    return f"{r:.1f}" if r < 100 else f"{r:.0f}"


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def bar(iterable=None, *, total: int | None = None, desc: str = "", unit: str = "it",
        quiet: bool = False):
    """A tqdm bar on stderr, shown only when stderr is a terminal (and not ``quiet``)."""
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit=unit, file=sys.stderr,
                disable=True if quiet else not _isatty(sys.stderr), dynamic_ncols=True,
                smoothing=0.1)


class _NoBar:
    """What :class:`Progress` calls on its tqdm bar, doing nothing (no terminal, or quiet)."""

    def update(self, n: int) -> None: ...
    def set_postfix_str(self, s: str, refresh: bool = True) -> None: ...
    def close(self) -> None: ...


class Progress:
    """The generation bar (stderr, on a terminal) and plain lines (stdout, when it is not one)."""

    def __init__(self, total_frames: int, total_shards: int, done_shards: int, quiet: bool,
                 interval: float = DEFAULT_INTERVAL):
        self.total_shards = total_shards
        self.done_shards = done_shards
        self.enabled = not quiet and _isatty(sys.stderr)
        self._bar = _NoBar()
        if self.enabled:  # importing tqdm costs ~0.1 s of start-up: only for a bar shown
            from tqdm import tqdm

            self._bar = tqdm(total=total_frames, unit="frame", desc="generate", smoothing=0.1,
                             dynamic_ncols=True, file=sys.stderr)
        self._lines = ProgressLines("generate", total_frames, "frames", interval=interval,
                                    enabled=False if quiet else None)
        self._postfix()

    def frames(self, n: int) -> None:
        self._bar.update(n)
        self._lines.update(n, self._shards())

    def shard(self, frames_not_yet_counted: int = 0, failed: bool = False) -> None:
        """A shard finished (``failed``: given up); add the frames not counted per scene."""
        if frames_not_yet_counted:
            self._bar.update(frames_not_yet_counted)
        if not failed:
            self.done_shards += 1
        self._postfix()
        self._lines.update(frames_not_yet_counted, self._shards())

    def _shards(self) -> str:
        return f"shards {self.done_shards}/{self.total_shards}"

    def _postfix(self) -> None:
        self._bar.set_postfix_str(self._shards(), refresh=False)

    def close(self) -> None:
        self._bar.close()
        self._lines.close(self._shards())
