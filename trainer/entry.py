"""The ``stillbox-train`` entry point: ``--version``, ``--help`` and, when PyTorch is missing,
one line saying how to install it, all before anything imports torch. The commands themselves
live in :mod:`trainer.cli`."""

from __future__ import annotations

import sys

from .usage import PROG, front_door

TORCH_INSTALL = "pip install torch==2.13.0"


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
    code = front_door(argv)
    if code is not None:
        return code
    if torch_missing():
        print(f"{PROG}: error: PyTorch is not installed; install it with `{TORCH_INSTALL}` "
              "(the CPU build; pin it, an unpinned torch pulls a multi-GB CUDA build)",
              file=sys.stderr)
        return 1
    from .cli import main as cli_main

    return cli_main(argv)
