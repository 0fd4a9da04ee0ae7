"""TensorBoard events after a ``kill -9`` and ``fit --resume``: the event files themselves
hold every step once (not only what a reader that honours ``purge_step`` shows), and only
the files the run wrote are rewritten."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fixtures import make_bed, run

from trainer.checkpoint import load_checkpoint
from trainer.cli import main as train

pytest.importorskip("tensorboard")
from tensorboard.backend.event_processing.event_accumulator import (  # noqa: E402
    EventAccumulator,
)
from torch.utils.tensorboard import SummaryWriter  # noqa: E402

from trainer.tb_events import cut_events, own_event_files, read_records  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


def _fit(root, out, *extra) -> list:
    return ["fit", "--data", root, "--out", out, "--batch-size", "2", "--workers", "0",
            "--threads", "1", "--no-batch-norm", "--log-every", "1", "--val-every", "5",
            "--ckpt-every", "10", *extra]


def _steps(tb: Path) -> dict[str, list[int]]:
    """Every tag's steps as stored, in file order (``purge_orphaned_data=False``: what the
    files hold, not what TensorBoard shows)."""
    acc = EventAccumulator(str(tb), size_guidance={"scalars": 0, "images": 0, "tensors": 0},
                           purge_orphaned_data=False)
    acc.Reload()
    tags = acc.Tags()
    out = {t: [e.step for e in acc.Scalars(t)] for t in tags["scalars"]}
    out.update({t: [e.step for e in acc.Images(t)] for t in tags["images"]})
    out.update({t: [e.step for e in acc.Tensors(t)] for t in tags["tensors"]})
    return out


def _csv_steps(run_dir: Path) -> list[int]:
    with open(run_dir / "metrics.csv", newline="") as f:
        return [int(r["step"]) for r in csv.DictReader(f) if r["tag"] == "train/loss"]


def test_a_killed_fit_resumed_stores_every_step_once(tmp_path, capsys):
    bed = make_bed(tmp_path)
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "trainer",
                             *map(str, _fit(bed.root, run_dir, "--max-steps", "400"))],
                            env={**os.environ, "PYTHONPATH": str(REPO)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:  # kill -9 once steps 11..16 are logged after last.pt of step 10
        deadline = time.monotonic() + 180
        while not ((run_dir / "metrics.csv").is_file() and max(_csv_steps(run_dir),
                                                                default=0) >= 16):
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            assert time.monotonic() < deadline, "fit logged no 16 steps in 180 s"
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    saved = load_checkpoint(run_dir / "last.pt")["step"]
    before = _steps(run_dir / "tb")
    assert max(before["train/loss"]) > saved, "the killed run's events after last.pt reached "\
        "the file (the premise of this test)"
    assert run(train, [*_fit(bed.root, run_dir, "--max-steps", str(saved + 8)), "--resume"],
               capsys)[0] == 0
    after = _steps(run_dir / "tb")
    assert after["train/loss"] == list(range(1, saved + 9)) == _csv_steps(run_dir)
    for tag, steps in after.items():  # scalars, validation images, the config text, hparams
        assert all(a < b for a, b in zip(steps, steps[1:], strict=False)), (tag, steps)


def _write(tb: Path, steps, suffix: str = "") -> None:
    w = SummaryWriter(str(tb), filename_suffix=suffix)
    for s in steps:
        w.add_scalar("train/loss", float(s), s)
    w.add_text("config", "{}")  # step 0: a run-level record, written again by the resumed run
    w.close()


def test_only_our_event_files_are_cut_and_a_torn_record_goes(tmp_path):
    tb = tmp_path / "tb"
    _write(tb, range(1, 7), ".stillbox")
    ours = own_event_files(tb)
    assert len(ours) == 1
    with open(ours[0], "ab") as f:  # a frame torn by a kill: the length says 100 bytes
        f.write((100).to_bytes(8, "little") + b"\0\0\0\0" + b"x" * 10)
    time.sleep(1.1)  # SummaryWriter names files by the second
    _write(tb, range(1, 7))  # someone else's file in the folder (no suffix)
    foreign = next(p for p in tb.iterdir() if p not in ours)
    foreign_bytes = foreign.read_bytes()
    (tb / "events.out.tfevents.0.link.stillbox").symlink_to(foreign)  # never followed
    stale = tb / ".cut-events-999999"
    stale.write_bytes(b"left by a killed rewrite")

    assert cut_events(tb, 3) == 4  # steps 4, 5, 6 and the config text at step 0
    steps = [e.step for _, e in read_records(ours[0]) if e.HasField("summary")]
    assert steps == [1, 2, 3]
    assert foreign.read_bytes() == foreign_bytes and not stale.exists()
    assert cut_events(tb, 3) == 0  # nothing left to drop: the file is not rewritten
