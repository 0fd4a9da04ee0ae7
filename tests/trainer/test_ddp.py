"""A 2-process gloo DDP run through torchrun completes; only rank 0 writes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from trainer.checkpoint import load_checkpoint


def test_two_process_gloo_run(fake_root, tmp_path):
    run = tmp_path / "ddp"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]),
               OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           "-m", "trainer", "fit", "--data", str(fake_root), "--out", str(run),
           "--max-steps", "2", "--batch-size", "2", "--workers", "0", "--val-max-pairs", "2",
           "--device", "cpu"]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240)
    assert res.returncode == 0, res.stderr[-3000:]
    state = load_checkpoint(run / "last.pt")
    assert state["step"] == 2
    assert sorted(p.name for p in run.iterdir()) == ["best.pt", "config.json", "curves.png",
                                                     "last.pt", "metrics.csv", "tb"]
    # One writer: one header and one row per logged scalar and step.
    rows = (run / "metrics.csv").read_text().splitlines()
    assert rows.count("step,tag,value,wall_time") == 1
    loss_rows = [r for r in rows if ",train/loss," in r]
    assert len(loss_rows) == 1  # logged at the last step only (log_every = 20)
    assert float(rows[[r.split(",")[1] for r in rows].index("train/samples_per_s")]
                 .split(",")[2]) > 0
