"""The ``stillbox-train`` entry point: ``--version``, ``--help`` and, when PyTorch is missing,
one line saying how to install it, all before anything imports torch. The commands themselves
live in :mod:`trainer.cli`."""

from __future__ import annotations

import sys

from stillbox_gen.boundary import EXIT_USAGE, flush_stdout

from .usage import PROG, front_door

TORCH_INSTALL = "pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu"


def torch_missing() -> bool:
    try:
        import torch  # noqa: F401
    except ModuleNotFoundError as e:
        if e.name != "torch":
            raise
        return True
    return False


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        code = front_door(argv)
        if code is not None:
            flush_stdout()  # `stillbox-train --help | head`: no "Broken pipe"
            return code
    except BrokenPipeError:
        flush_stdout()
        return 0
    if torch_missing():
        print(f"{PROG}: error: PyTorch is not installed; install it with `{TORCH_INSTALL}` "
              "(the CPU build; without --index-url PyPI gives the CUDA build)",
              file=sys.stderr)
        return EXIT_USAGE  # a bad environment, like bad input: exit 2
    from .cli import main as cli_main

    return cli_main(argv)
