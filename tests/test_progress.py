"""Feedback on long work: plain progress lines when stdout is a file, bars on a terminal only,
and what ``fit`` leaves for a person to look at (TensorBoard config + hparams, curves.png)."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
from pathlib import Path

from stillbox_gen.core.progress import Progress, ProgressLines, bar, format_duration

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_lines_rate_eta_and_interval():
    clock, out = FakeClock(), io.StringIO()
    p = ProgressLines("generate", 1000, "frames", initial=200, interval=30, stream=out,
                      clock=clock)
    assert p.enabled  # a StringIO is not a terminal
    clock.t = 10
    p.update(100, "shards 3/10")  # 10 s < 30 s: no line
    clock.t = 40
    p.update(200, "shards 5/10")  # 300 frames of this run in 40 s: 7.5/s, 500 left: 67 s
    clock.t = 80
    p.close("shards 10/10")
    lines = out.getvalue().splitlines()
    assert lines == [
        "generate: 200/1000 frames (20%)",
        "generate: 500/1000 frames (50%), shards 5/10, 7.5 frames/s, ETA 0:01:07",
        "generate: 500/1000 frames (50%), shards 10/10, 3.8 frames/s, took 0:01:20",
    ]
    assert format_duration(3725) == "1:02:05" and format_duration(float("nan")) == "?"
    term = Terminal()
    assert not ProgressLines("fit", 5, "steps", stream=term).enabled  # a terminal gets a bar
    assert term.getvalue() == ""


def test_bars_show_on_a_terminal_only(monkeypatch):
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert list(bar(range(3), desc="verify")) == [0, 1, 2]
    assert sys.stderr.getvalue() == ""  # a log file gets no carriage-return noise
    monkeypatch.setattr(sys, "stderr", Terminal())
    list(bar(range(3), desc="verify", unit="shard"))
    assert "verify" in sys.stderr.getvalue() and "3/3" in sys.stderr.getvalue()
    gen = Progress(20, 2, 0, quiet=False)  # the generation bar: a terminal only, too
    gen.frames(20)
    gen.shard()
    gen.close()
    assert "generate" in sys.stderr.getvalue() and "20/20" in sys.stderr.getvalue()
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    quiet = Progress(20, 2, 0, quiet=False)
    quiet.frames(20)
    quiet.close()
    assert "\r" not in sys.stderr.getvalue()


def test_generate_redirected_prints_progress_lines(tmp_path):
    out = tmp_path / "ds"
    log = tmp_path / "log.txt"
    with open(log, "w") as f:
        res = subprocess.run([sys.executable, "-m", "stillbox_gen", "generate", "--preset",
                              "tiny", "--out", str(out), "--renderer", "fake", "--workers", "1",
                              "--progress-every", "0"], stdout=f, stderr=subprocess.PIPE,
                             text=True, env=ENV, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "\r" not in res.stderr  # no bar: stderr is not a terminal either
    lines = log.read_text().splitlines()
    prog = [x for x in lines if x.startswith("generate: ")]
    total = int(prog[0].split("/")[1].split()[0])
    assert prog[0] == f"generate: 0/{total} frames (0%)"
    mid = re.compile(rf"generate: \d+/{total} frames \(\d+%\), shards \d+/\d+, [\d.]+ "
                     r"frames/s, ETA \d+:\d\d:\d\d$")
    assert len(prog) > 3 and all(mid.match(x) for x in prog[1:-1]), prog
    assert re.match(rf"generate: {total}/{total} frames \(100%\), shards (\d+)/\1, .* took ",
                    prog[-1])
    assert lines[-1].startswith(f"{total} frames in ")  # the summary comes last
    # --quiet: no progress lines
    with open(log, "w") as f:
        subprocess.run([sys.executable, "-m", "stillbox_gen", "generate", "--preset", "tiny",
                        "--out", str(tmp_path / "q"), "--renderer", "fake", "--quiet",
                        "--scenes", "3", "--set", "output.split_fractions=1,0,0"],
                       stdout=f, env=ENV, timeout=300, check=True)
    assert not [x for x in log.read_text().splitlines() if x.startswith("generate: ")]


def test_fit_redirected_prints_progress_tensorboard_and_curves(fake_root, tmp_path):
    run = tmp_path / "run"
    log = tmp_path / "log.txt"
    with open(log, "w") as f:
        res = subprocess.run(
            [sys.executable, "-m", "trainer", "fit", "--data", str(fake_root), "--out", str(run),
             "--max-steps", "4", "--batch-size", "2", "--workers", "0", "--val-max-pairs", "2",
             "--val-every", "2", "--log-every", "1", "--threads", "1", "--progress-every", "0"],
            stdout=f, stderr=subprocess.PIPE, text=True, env=ENV, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    lines = log.read_text().splitlines()
    assert lines[0] == (f"fit: supervised run in {run} (steps 0..4); TensorBoard: "
                        f"tensorboard --logdir {run / 'tb'}")
    prog = [x for x in lines if re.match(r"fit: \d+/4 steps", x)]
    assert prog[0] == "fit: 0/4 steps (0%)"
    assert re.match(r"fit: 2/4 steps \(50%\), loss [\d.e+-]+, \d+ samples/s, [\d.]+ steps/s, "
                    r"ETA \d+:\d\d:\d\d$", prog[2]), prog
    assert prog[-1].startswith("fit: 4/4 steps (100%)") and " took " in prog[-1]
    png = (run / "curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    from PIL import Image

    with Image.open(run / "curves.png") as im:
        assert im.size[0] >= 660 and im.size[1] >= 280  # a panel per curve group
    # TensorBoard: the run config as text, the hyper-parameters with the final metrics
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(run / "tb"))
    ea.Reload()
    tags = ea.Tags()
    assert "config/text_summary" in tags["tensors"]
    assert "_hparams_/experiment" in tags["tensors"] or any(
        "hparams" in p for p in ea.PluginTagToContent("hparams"))
    assert "hparam/abs_rel" in tags["scalars"]
    config_text = ea.Tensors("config/text_summary")[0].tensor_proto.string_val[0].decode()
    assert '"max_steps": 4' in config_text


def test_eval_infer_verify_export_show_bars_on_a_terminal(fake_root, tmp_path,
                                                         monkeypatch):
    import numpy as np
    import torch
    from fixtures import generate
    from PIL import Image

    from stillbox_gen.cli import main as gen
    from trainer.cli import main as train
    from trainer.models import DepthNet

    ds = generate(tmp_path / "ds", "--preset", "tiny", "--scenes", "4", "--frames", "3",
                  "--set", "output.split_fractions=1,0,0", renderer="fake")
    ckpt = tmp_path / "bare.pt"
    torch.save(DepthNet().state_dict(), ckpt)
    frames = tmp_path / "frames"
    frames.mkdir()
    rng = np.random.default_rng(0)
    for k in range(5):
        Image.fromarray(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)).save(frames / f"{k}.png")
    runs = [
        ("verify", lambda: gen(["verify", str(ds)])),
        ("export train", lambda: gen(["export", str(ds), "--to", str(tmp_path / "sfm")])),
        ("eval val", lambda: train(["eval", "--checkpoint", str(ckpt), "--data", str(fake_root),
                                    "--split", "val", "--max-pairs", "4"])),
        ("infer", lambda: train(["infer", "--checkpoint", str(ckpt), "--images", str(frames),
                                 "--displacement", "0.1", "--out", str(tmp_path / "depth")])),
    ]
    for desc, run in runs:
        term = Terminal()
        monkeypatch.setattr(sys, "stderr", term)
        assert run() == 0, desc
        bars = [x for x in term.getvalue().replace("\r", "\n").splitlines() if desc in x]
        assert bars and "100%" in bars[-1], (desc, term.getvalue()[-500:])
