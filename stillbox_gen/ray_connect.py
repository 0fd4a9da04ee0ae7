"""Joining a Ray cluster without hanging: a bounded TCP probe of the address, then Ray's own
connection under a quiet stderr and a watchdog (:func:`joining`)."""

from __future__ import annotations

import contextlib
import os
import sys
import threading


def probe_ray_address(address: str, timeout: float) -> str | None:
    """None if something accepts TCP connections at ``address`` within ``timeout`` s, else
    the one-line reason (the caller raises it as its ``ExecutorError``). (Ray retries an
    unreachable address for minutes, blocked in C++ where SIGTERM does not get through,
    warning every few seconds.) ``auto`` is resolved as Ray does; what cannot be resolved is
    left to Ray, which then fails fast."""
    import socket

    target = address
    if address == "auto":
        try:
            from ray._private.services import canonicalize_bootstrap_address

            target = canonicalize_bootstrap_address("auto") or ""
        except Exception:  # noqa: BLE001 - a private API: let ray.init report it
            return None
    host, sep, port = target.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        if target.startswith("ray://") and target[6:] and ":" not in target[6:]:
            host, port = target[6:], "10001"  # Ray Client's default port
        else:
            return None  # not host:port: Ray parses and reports it
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as e:
        why = "timed out" if isinstance(e, TimeoutError) else (e.strerror or str(e))
        return (f"cannot join the Ray cluster at {address}: nothing answers at {host}:{port} "
                f"({why} within {timeout:g} s; --ray-timeout sets the limit)")
    return None


@contextlib.contextmanager
def joining(address: str, timeout: float):
    """Around ``ray.init(address=...)``: file descriptor 2 goes to /dev/null (Ray's C++ side
    writes a warning there on every failed retry) and a watchdog ends the process with one
    line and exit code 2 if joining takes more than ``timeout`` seconds plus a 5 s grace.
    (Ray can block in C++ for minutes when the address answers but is not Ray, where neither
    an exception nor SIGTERM reaches Python; a hard exit is the only bound. Nothing is lost:
    the run has published nothing yet, and its lock dies with the process.)"""
    sys.stderr.flush()
    saved = os.dup(2)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 2)

    def give_up() -> None:
        os.write(saved, (f"stillbox-gen: error: cannot join the Ray cluster at {address}: no "
                         f"answer from Ray within {timeout:g} s (--ray-timeout sets the "
                         "limit)\n").encode())
        os._exit(2)

    watchdog = threading.Timer(timeout + 5.0, give_up)
    watchdog.daemon = True
    watchdog.start()
    try:
        yield
    finally:
        watchdog.cancel()
        os.dup2(saved, 2)
        os.close(saved)
