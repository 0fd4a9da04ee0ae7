"""The top-level error boundary of both command lines (``stillbox-gen``, ``stillbox-train``).

Every failure ends as ONE line on stderr, never a traceback:

- expected failures (bad flags, configs, datasets, checkpoints: the CLI's own exception
  classes, all with one-line messages naming the bad input) -> ``<prog>: error: <message>``,
  exit code 2;
- ``OSError`` (a read-only or full disk, a permission): ``<prog>: error: <message>`` naming
  the file, exit code 1 (the input was fine, the work failed);
- anything else (a bug, or a failure nobody foresaw) -> ``<prog>: unexpected <Type>: <first
  line> (command: ...)``, exit code 1. ``STILLBOX_TRACEBACK=1`` re-raises it instead, for
  debugging.

An exception raised in a torch DataLoader worker reaches the main process re-wrapped, its
message holding the worker's whole traceback; :func:`one_line` recovers the original message
(which names the file that failed).

Both command lines parse with :class:`OneLineParser`: a bad flag is a :class:`UsageError`
(one line, exit code 2) instead of argparse's usage dump and ``SystemExit``.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import sys
from collections.abc import Callable

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
_WRAPPED = re.compile(r"^Caught \w+ in DataLoader worker process")
_LAST = re.compile(r"^[\w.]*\w: (.*)$")


class UsageError(Exception):
    """Bad command-line input: reported as one line, exit code 2."""


class OneLineParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose parse errors raise :class:`UsageError` (the message,
    then `` (see PROG --help)`` with ``help_hint``) instead of printing usage and exiting.
    Sub-parsers made through ``add_subparsers(parser_class=OneLineParser)`` do the same."""

    def __init__(self, *args, help_hint: bool = False, **kwargs):
        super().__init__(*args, **kwargs)
        self.help_hint = help_hint

    def error(self, message: str):
        raise UsageError(f"{message} (see {self.prog} --help)" if self.help_hint else message)


def one_line(exc: BaseException) -> str:
    """The exception's message as one line (the original one for DataLoader-wrapped errors)."""
    lines = [ln for ln in str(exc).strip().splitlines() if ln.strip()]
    if not lines:
        return type(exc).__name__
    if len(lines) > 1 and _WRAPPED.match(lines[0]):
        m = _LAST.match(lines[-1].strip())
        return m.group(1) if m else lines[-1].strip()
    return lines[0].strip()


def _silence_stdout() -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # no real stdout (tests capture it)
        pass


def flush_stdout() -> None:
    """Flush stdout; a reader that went away (``| head``) is no error: stdout then points at
    /dev/null, so the interpreter's last flush does not fail again ("Broken pipe")."""
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        _silence_stdout()


def guarded(prog: str, argv: list[str], body: Callable[[], int], *,
            expected: tuple[type[BaseException], ...], interrupted: str,
            failed_names: tuple[str, ...] = ()) -> int:
    """Run ``body()`` and map what escapes it to one stderr line and an exit code (see the
    module docstring). ``failed_names``: exception class names reported as plain errors with
    exit code 1 (e.g. ``RendererUnavailable``); ``interrupted``: the Ctrl-C message."""
    try:
        code = body()
        sys.stdout.flush()  # inside the guard: a closed pipe is seen here, not at exit
        return code
    except SystemExit:  # argparse's --help / usage errors: keep their code, flush quietly
        flush_stdout()
        raise
    except expected as e:
        print(f"{prog}: error: {one_line(e)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (`... --print-config | head`): what it wanted was delivered.
        # Point stdout at /dev/null so the interpreter's last flush does not fail again.
        _silence_stdout()
        return EXIT_OK
    except Exception as e:  # noqa: BLE001 - the boundary: one line, never a traceback
        if isinstance(e, OSError) or type(e).__name__ in failed_names:
            print(f"{prog}: error: {one_line(e)}", file=sys.stderr)
            return EXIT_FAILED
        if os.environ.get("STILLBOX_TRACEBACK"):
            raise
        command = shlex.join([prog, *argv])
        command = command if len(command) <= 200 else command[:197] + "..."
        print(f"{prog}: unexpected {type(e).__name__}: {one_line(e)} (command: {command}; "
              "STILLBOX_TRACEBACK=1 shows the traceback)", file=sys.stderr)
        return EXIT_FAILED
