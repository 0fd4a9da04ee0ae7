"""A training batch iterator that survives the death of a DataLoader worker process.

A worker killed by the OOM killer, a ``kill -9`` or a renderer crash makes torch's iterator
raise ``RuntimeError: DataLoader worker (pid ...) is killed by signal`` / ``exited
unexpectedly``; the batches it had prefetched are lost. The training loader resumes exactly
after any number of batches (``make_train_loader(..., start_step)``: a stream resumes its
scene order, a map-style loader its sampler), so :class:`RestartingLoader` builds a fresh one
at the number of batches already handed out and the run sees the same batches, in the same
order, as an undisturbed run (bit-identical weights). Each restart is said on stderr and
counted; :data:`MAX_RESTARTS` deaths in a row without a batch in between fail the run with one
line (:class:`WorkerDied`, exit code 1: the machine failed, not the input).

The validation loader and the ``--workers auto`` probe (:mod:`trainer.feed`) are finite
loaders read from the start on every pass: :class:`RestartingPasses` makes each pass a
:class:`RestartingLoader` whose fresh loader re-reads (and drops) the batches the pass has
already handed out, which are the same batches (these loaders are deterministic: not
shuffled), so a death costs the re-read, not a change in the validation results.

An exception raised *inside* a worker (a corrupt file) is not a death: torch re-raises it as
the original error type, and it propagates unchanged.
"""

from __future__ import annotations

import re
import signal
import sys
import threading
from collections.abc import Callable, Iterator

MAX_RESTARTS = 3
_DEATH = re.compile(r"DataLoader worker \(pids?\(?s?\)? ?[\d, ]+\)")


class WorkerDied(RuntimeError):
    """DataLoader workers died ``MAX_RESTARTS`` times in a row (one-line message)."""


def is_worker_death(exc: BaseException) -> bool:
    """True for torch's "a DataLoader worker process died" errors, and for a connection
    error in the hand-over of a batch from a worker (a tensor's file descriptor is fetched
    from the worker: one killed mid-transfer resets that connection before torch sees it
    dead). An error a worker raised itself comes re-raised as "Caught ... in DataLoader
    worker process N": not a death."""
    text = str(exc)
    if isinstance(exc, ConnectionError):
        return "in DataLoader worker process" not in text and _in_multiprocessing(exc)
    return isinstance(exc, RuntimeError) and bool(_DEATH.search(text)) and (
        "killed by signal" in text or "exited unexpectedly" in text)


def _in_multiprocessing(exc: BaseException) -> bool:
    """Whether ``exc`` was raised inside the standard library's ``multiprocessing``."""
    tb = exc.__traceback__
    while tb is not None:
        if "multiprocessing" in tb.tb_frame.f_code.co_filename:
            return True
        tb = tb.tb_next
    return False


class RestartingLoader:
    """``next()`` -> the next training batch. ``make(start)`` builds the loader iterator that
    starts after ``start`` batches; ``start`` is the batches consumed before this one."""

    def __init__(self, make: Callable[[int], Iterator], start: int = 0,
                 say: Callable[[str], None] | None = None, max_restarts: int = MAX_RESTARTS,
                 what: str = "data loader"):
        self._make, self._served, self._what = make, int(start), what
        self._it = self._start()
        self._say = say or (lambda line: print(line, file=sys.stderr, flush=True))
        self.restarts = 0  # in total, said on stderr
        self._in_a_row = 0
        self._max = int(max_restarts)

    def __iter__(self) -> RestartingLoader:
        return self

    def __next__(self):
        while True:
            try:
                batch = next(self._it)
            except (RuntimeError, ConnectionError) as e:
                if not is_worker_death(e):
                    raise
                self._in_a_row += 1
                self.restarts += 1
                first = str(e).strip().splitlines()[0] if isinstance(e, RuntimeError) else (
                    f"a DataLoader worker died handing over a batch ({type(e).__name__}: {e})")
                if self._in_a_row > self._max:
                    raise WorkerDied(f"DataLoader workers died {self._in_a_row} times in a row "
                                     f"at batch {self._served + 1} ({first}); out of memory? "
                                     "try fewer --workers") from None
                self._say(f"fit: {first}; restarting the {self._what} at batch "
                          f"{self._served + 1} (restart {self.restarts}, the same batches "
                          "follow)")
                self._close()
                self._it = self._start()
                continue
            self._served += 1
            self._in_a_row = 0
            return batch

    def _start(self) -> Iterator:
        it = self._make(self._served)
        # torch's SIGCHLD handler raises the death from wherever the main thread is (inside
        # backward(), say), out of reach; without it the iterator notices the dead worker in
        # next() (its liveness check, every 5 s of waiting), where it can be restarted
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        return it

    def _close(self) -> None:
        shutdown = getattr(self._it, "_shutdown_workers", None)
        if shutdown is not None:
            try:
                shutdown()
            except Exception:  # noqa: BLE001 - the old workers are being discarded anyway
                pass


class _Skipping:
    """``iter(loader)`` without its first ``skip`` batches (read, then dropped)."""

    def __init__(self, loader, skip: int):
        self._it, self._skip = iter(loader), int(skip)

    def __iter__(self) -> _Skipping:
        return self

    def __next__(self):
        while self._skip:
            next(self._it)
            self._skip -= 1
        return next(self._it)

    def _shutdown_workers(self) -> None:
        shutdown = getattr(self._it, "_shutdown_workers", None)
        if shutdown is not None:
            shutdown()


class RestartingPasses:
    """An iterable over a finite, deterministic ``loader`` (validation, the workers probe):
    each ``iter()`` is one pass that survives dead workers (module docstring). ``restarts``
    counts the restarts of every pass, each said on stderr (or to ``say``)."""

    def __init__(self, loader, what: str, say: Callable[[str], None] | None = None,
                 max_restarts: int = MAX_RESTARTS):
        self.loader, self.what, self._max = loader, what, max_restarts
        self._say = say or (lambda line: print(line, file=sys.stderr, flush=True))
        self.restarts = 0

    def _said(self, line: str) -> None:
        self.restarts += 1
        self._say(line)

    def __iter__(self) -> RestartingLoader:
        return RestartingLoader(lambda start: _Skipping(self.loader, start), say=self._said,
                                max_restarts=self._max, what=self.what)
