"""The ``stillbox-train`` command list, shared by the torch-free front door
(:mod:`trainer.entry`) and the commands themselves (:mod:`trainer.cli`). No torch here."""

from __future__ import annotations

PROG = "stillbox-train"
COMMAND_HELP = {
    "fit": "train DepthNet (supervised, 2017) or the unsupervised method (2018)",
    "eval": "depth metrics of a checkpoint under pose scale and GT scale",
    "infer": "metric depth maps for a folder of frames",
    "study": "controlled studies: rotation, compare, transfer (docs/studies.md)",
    "export-weights": "copy a checkpoint without its optimiser state (for sharing)",
}


def usage() -> str:
    """What ``stillbox-train --help`` prints."""
    width = max(map(len, COMMAND_HELP))
    lines = [f"usage: {PROG} COMMAND [options]   ({PROG} COMMAND --help for its options)", "",
             "Train and evaluate depth-from-motion networks on stillbox datasets.", "",
             "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, text in COMMAND_HELP.items()]
    lines += ["", "options:", "  -h, --help     show this message",
              "  --version      print the version"]
    return "\n".join(lines)


def front_door(argv: list[str]) -> int | None:
    """``--version`` / ``--help`` / no command: print and return the exit code; None for a
    command."""
    from . import __version__

    if argv[:1] == ["--version"]:
        print(f"{PROG} {__version__}")
        return 0
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else 2
    return None
