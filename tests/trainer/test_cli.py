"""Bad input to ``stillbox-train``: exit code 2, one line naming the problem, nothing written."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from trainer.cli import main

FIT = [
    ([], "--data RES_ROOT is required"),
    (["--data", "/nonexistent/root"], "/nonexistent/root"),
    (["--data", "{root}", "--max-steps", "-1"], "train.max_steps=-1"),
    (["--data", "{root}", "--optimizer", "rmsprop"], "rmsprop"),
    (["--data", "{root}", "--lr", "abc"], "--lr"),
    (["--data", "{root}", "--method", "nope"], "nope"),
    (["--data", "{root}", "--init", "/missing.pt"], "/missing.pt"),
    (["--data", "{root}", "--loss-weights", "1", "1", "1", "1", "-1"], "loss_weights"),
    (["--data", "{root}", "--frame-shift", "0"], "frame_shift=0"),
    (["--data", "{root}", "--bogus-flag"], "--bogus-flag"),
    (["--data", "{root}", "--workers", "-3"], "'-3' is not auto"),
    (["--data", "{root}", "--workers", "lots"], "'lots' is not auto"),
]


def _check(capsys, rc, expected, out: Path):
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert expected in err[0], err
    assert not out.exists(), "nothing may be written on bad input"


@pytest.mark.parametrize("args,expected", FIT, ids=[" ".join(a) for a, _ in FIT])
def test_fit_bad_input(fake_root, tmp_path, capsys, args, expected):
    out = tmp_path / "run"
    args = [a.replace("{root}", str(fake_root)) for a in args]
    _check(capsys, main(["fit", "--out", str(out), *args]), expected, out)


def test_eval_bad_input(fake_root, ckpt, tmp_path, capsys):
    out = tmp_path / "e.json"
    base = ["eval", "--data", str(fake_root), "--json", str(out)]
    _check(capsys, main([*base, "--checkpoint", str(tmp_path / "no.pt")]), "not found", out)
    _check(capsys, main([*base, "--checkpoint", str(ckpt), "--frame-shift", "0"]),
           "--frame-shift 0", out)
    _check(capsys, main(["eval", "--data", "/nope", "--checkpoint", str(ckpt), "--json",
                         str(out)]), "/nope", out)
    nested = tmp_path / "missing" / "e.json"
    _check(capsys, main([*base[:3], "--checkpoint", str(ckpt), "--json", str(nested)]),
           "does not exist", nested)


def test_infer_bad_input(ckpt, frames, tmp_path, capsys):
    out = tmp_path / "o"
    base = ["infer", "--checkpoint", str(ckpt), "--out", str(out)]
    cases = [
        (["--images", str(frames), "--displacement", "-1"], "--displacement -1"),
        (["--images", str(frames), "--displacement", "nan"], "--displacement nan"),
        (["--images", str(tmp_path / "none"), "--displacement", "0.1"], "not a directory"),
        (["--images", str(frames), "--displacement", "0.1", "--frame-shift", "9"],
         "need at least 10"),
        (["--images", str(frames)], "--displacement"),
    ]
    for args, expected in cases:
        _check(capsys, main([*base, *args]), expected, out)
    _check(capsys, main(["infer", "--checkpoint", str(tmp_path / "x.pt"), "--out", str(out),
                         "--images", str(frames), "--displacement", "0.1"]), "not found", out)
    out.mkdir()
    (out / "keep.txt").write_text("x")
    rc = main([*base, "--images", str(frames), "--displacement", "0.1"])
    assert rc == 2 and "not an empty directory" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_unknown_command(capsys):
    assert main(["train"]) == 2
    assert "unknown command" in capsys.readouterr().err


def test_unknown_study_names_every_study(capsys):
    assert main(["study", "foo"]) == 2
    err = capsys.readouterr().err
    assert "'foo'" in err and all(s in err for s in ("rotation", "compare", "transfer"))
    assert len(err.strip().splitlines()) == 1


def test_module_entry_point_help():
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    res = subprocess.run([sys.executable, "-m", "trainer", "fit", "--help"], capture_output=True,
                         text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    for flag in ("--data", "--resume", "--init", "--bf16", "--channels-last", "--stabilize",
                 "--loss-weights", "--optimizer"):
        assert flag in res.stdout
