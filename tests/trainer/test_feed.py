"""``fit --workers auto`` (trainer.feed): the decision rule on given costs (known answers),
and a stream run that records the chosen integer, which --resume and --config keep."""

from __future__ import annotations

import json
import os

import pytest
import torch

from trainer.cli import main
from trainer.feed import DISK_WORKERS, FeedCosts, choose_workers, explain, usable_cores
from trainer.methods import config_from_dict, run_config


@pytest.mark.parametrize("costs,workers", [
    # a GPU step (0.2 ms/sample) on 64 cores: the trainer's rate 5000/s rules;
    # 1.25 * 3.5 ms * 5000/s = 21.9 -> 22
    (FeedCosts(3.5e-3, 2e-4, 1.0, 64), 22),
    # same on 16 cores: 16 / (3.5 + 0.2 ms) = 4324/s at most; 1.25 * 3.5e-3 * 4324 = 18.9 -> 19,
    # clamped to 15 (the training process keeps a core)
    (FeedCosts(3.5e-3, 2e-4, 1.0, 16), 15),
    # a one-thread CPU step (8.5 ms/sample) on 16 cores: 1.25 * 3.5 / 8.5 = 0.51 -> 1
    (FeedCosts(3.5e-3, 8.5e-3, 1.0, 16), 1),
    # exactly 5: 1.25 * 16 / 4 (rate 250/s < 8 / 20 ms = 400/s) is not rounded up to 6
    (FeedCosts(16e-3, 4e-3, 1.0, 8), 5),
    # CPU training on 4 threads fills 4 cores: 4 / (16 + 4 * 5 ms) = 111/s < 200/s;
    # 1.25 * 16e-3 * 111.1 = 2.2 -> 3 (the render share of the CPU work)
    (FeedCosts(16e-3, 5e-3, 4.0, 4), 3),
    # 2 cores, 2 busy training threads: 2 / (16 + 2 * 10 ms) = 55.6/s -> 1.11 -> 2, clamped to 1
    (FeedCosts(16e-3, 10e-3, 2.0, 2), 1),
    (FeedCosts(50e-3, 1e-3, 1.0, 1), 1),  # one core: one worker
])
def test_choose_workers_known_answers(costs, workers):
    assert choose_workers(costs) == workers


def test_choose_workers_refuses_non_positive_costs():
    with pytest.raises(ValueError):
        choose_workers(FeedCosts(0.0, 1e-3, 1.0, 4))
    with pytest.raises(ValueError):
        choose_workers(FeedCosts(1e-3, 1e-3, 1.0, 0))


def test_explain_names_the_measured_figures():
    line = explain(FeedCosts(3.5e-3, 8.5e-3, 1.0, 16), 1, torch.device("cpu"), took_s=2.0)
    assert "auto = 1" in line and "3.50 ms" in line and "8.50 ms" in line
    assert "0.41 render cores" in line and "16 usable cores" in line and "\n" not in line


def test_usable_cores_is_the_affinity():
    assert usable_cores() == len(os.sched_getaffinity(0))


def test_workers_auto_in_a_run_config():
    """Unset / null / "auto" is auto; an integer is kept."""
    assert run_config().data.workers is None
    d = run_config().to_dict()
    for value, expected in ((None, None), ("auto", None), (3, 3)):
        d["data"]["workers"] = value
        assert config_from_dict(d).data.workers == expected


STREAM = ("stream:tiny:resolution=64,val_scenes=2,chunk_scenes=2,renderer=fake,"
          "trajectory.num_frames=4")
FAST = ["--batch-size", "2", "--frame-shift", "1", "--val-every", "2", "--image-every", "0",
        "--log-every", "1", "--device", "cpu", "--threads", "1"]


def test_stream_run_records_its_worker_count(tmp_path, capsys):
    """A new stream run measures once and saves an integer; --resume and --config reuse it
    (no second measurement); --resume --workers auto is refused in one line."""
    run = tmp_path / "run"
    assert main(["fit", "--out", str(run), "--data", STREAM, "--max-steps", "2", *FAST]) == 0
    said = [ln for ln in capsys.readouterr().out.splitlines() if "--workers auto" in ln]
    assert len(said) == 1 and "ms CPU to render" in said[0], said
    workers = json.loads((run / "config.json").read_text())["data"]["workers"]
    assert isinstance(workers, int) and workers >= 1
    assert main(["fit", "--out", str(run), "--resume", "--max-steps", "3"]) == 0
    assert "--workers auto" not in capsys.readouterr().out
    assert json.loads((run / "config.json").read_text())["data"]["workers"] == workers
    assert main(["fit", "--out", str(run), "--resume", "--max-steps", "4",
                 "--workers", "auto"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--workers auto" in err[0], err
    again = tmp_path / "again"
    assert main(["fit", "--config", str(run / "config.json"), "--out", str(again),
                 "--max-steps", "1"]) == 0
    assert "--workers auto" not in capsys.readouterr().out
    assert json.loads((again / "config.json").read_text())["data"]["workers"] == workers


def test_a_folder_run_resolves_auto_to_the_disk_default(fake_root, tmp_path):
    run = tmp_path / "run"
    assert main(["fit", "--out", str(run), "--data", str(fake_root), "--max-steps", "1",
                 "--val-max-pairs", "2", *FAST]) == 0
    assert json.loads((run / "config.json").read_text())["data"]["workers"] == DISK_WORKERS
