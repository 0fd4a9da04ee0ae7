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
    assert res.returncode == 2  # a bad environment is exit 2, like bad input
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install torch==2.13.0" in lines[0], res.stderr
    assert "--index-url https://download.pytorch.org/whl/cpu" in lines[0]
    assert "Traceback" not in res.stderr
    # --help and --version need no torch
    res = run_py("import sys; sys.modules['torch'] = None\n"
                 "from trainer.entry import main\n"
                 "sys.exit(main(['--help']) + main(['--version']))")
    assert res.returncode == 0 and "export-weights" in res.stdout, res.stderr


@pytest.mark.parametrize("prog,args", [
    ("stillbox_gen", ["generate", "--preset", "tiny", "--out", "x", "--print-config"]),
    ("stillbox_gen", ["--help"]),
    ("trainer", ["--help"]),
])
def test_a_closed_pipe_is_no_error(prog, args):
    """``... --print-config | head``: the reader is gone before we write; exit 0, nothing on
    stderr (no "Broken pipe", no traceback)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", prog, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, cwd=ROOT)
    proc.stdout.close()  # before the interpreter has even started: every write is EPIPE
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0 and err == b"", err


def test_stats_writes_no_carriage_returns_into_a_log(tmp_path):
    from fixtures import generate

    ds = generate(tmp_path / "ds", "--preset", "tiny", "--scenes", "4", "--frames", "2",
                  "--set", "output.split_fractions=1,0,0", renderer="fake")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run([sys.executable, "-m", "stillbox_gen", "stats", str(ds)],
                         capture_output=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    assert b"\r" not in res.stdout + res.stderr and b"median" in res.stdout


def test_infer_help_says_what_frames_it_needs(capsys):
    from trainer.cli import main as cli_main

    with pytest.raises(SystemExit):
        cli_main(["infer", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "must be stabilised" in out and "field of view" in out and "90 deg" in out
