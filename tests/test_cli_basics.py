"""What both command lines owe a user before any work: --version, a top-level --help that lists
the commands, and (stillbox-train) one line naming the torch install when PyTorch is missing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import stillbox_gen
import trainer
from stillbox_gen.cli import main as gen_main
from trainer.entry import main as train_main
from trainer.usage import COMMAND_HELP

ROOT = Path(__file__).resolve().parents[1]


def run_py(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          timeout=120, cwd=ROOT)


def test_one_version_everywhere(capsys):
    from importlib import metadata

    assert trainer.__version__ == stillbox_gen.__version__ == metadata.version("stillbox")
    with pytest.raises(SystemExit) as e:
        gen_main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"stillbox-gen {stillbox_gen.__version__}"
    assert train_main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"stillbox-train {stillbox_gen.__version__}"


def test_train_help_lists_every_command(capsys):
    from trainer.cli import COMMANDS

    assert set(COMMAND_HELP) == set(COMMANDS)
    assert train_main(["--help"]) == 0
    out = capsys.readouterr().out
    for name, text in COMMAND_HELP.items():
        assert f"  {name}" in out and text in out
    assert train_main([]) == 2  # no command: the same list, exit 2
    assert "commands:" in capsys.readouterr().out


def test_train_without_torch_says_how_to_install_it():
    # sys.modules["torch"] = None makes `import torch` fail as it does where torch is absent
    res = run_py("import sys; sys.modules['torch'] = None\n"
                 "from trainer.entry import main\n"
                 "sys.exit(main(['fit', '--data', 'x', '--out', 'y']))")
    assert res.returncode == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install torch==2.13.0" in lines[0], res.stderr
    assert "Traceback" not in res.stderr
    # --help and --version need no torch
    res = run_py("import sys; sys.modules['torch'] = None\n"
                 "from trainer.entry import main\n"
                 "sys.exit(main(['--help']) + main(['--version']))")
    assert res.returncode == 0 and "export-weights" in res.stdout, res.stderr
