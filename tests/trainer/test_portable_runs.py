"""Portable runs: ``RUN/config.json`` names its data root and ``--init`` checkpoint absolute
and relative to the run, so ``fit --config RUN/config.json`` and ``fit --resume`` work from
any current folder and after ``mv`` of the run and its data together; ``infer.json`` records
its paths both ways."""

from __future__ import annotations

import json
import os
import shutil

import pytest
from fixtures import write_plane_root

from trainer.checkpoint import load_checkpoint
from trainer.cli import main
from trainer.run_paths import resolve_saved

FAST = ["--batch-size", "2", "--workers", "0", "--val-max-pairs", "2", "--log-every", "1",
        "--threads", "1", "--val-every", "1"]


@pytest.fixture
def project(tmp_path, monkeypatch):
    """``tmp/proj/{d/64, runs/r}``: a run trained from inside ``proj`` with relative paths."""
    proj = tmp_path / "proj"
    write_plane_root(proj / "d" / "64", frames=4)
    monkeypatch.chdir(proj)
    assert main(["fit", "--data", "d/64", "--out", "runs/r", "--max-steps", "1", *FAST]) == 0
    return proj


def test_config_json_holds_the_data_root_both_ways(project):
    saved = json.loads((project / "runs" / "r" / "config.json").read_text())
    assert saved["data"]["root"] == str(project / "d" / "64")
    assert saved["relative_paths"] == {"data.root": os.path.join("..", "..", "d", "64")}


def test_config_and_resume_work_from_another_folder(project, tmp_path, monkeypatch):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    run = os.path.relpath(project / "runs" / "r", elsewhere)  # ../proj/runs/r
    assert main(["fit", "--config", f"{run}/config.json", "--out", "again", *FAST]) == 0
    again = json.loads((elsewhere / "again" / "config.json").read_text())
    assert again["data"]["root"] == str(project / "d" / "64")
    assert again["relative_paths"]["data.root"] == os.path.join("..", "..", "proj", "d", "64")
    assert main(["fit", "--out", run, "--resume", "--max-steps", "2", *FAST]) == 0
    assert load_checkpoint(project / "runs" / "r" / "last.pt")["step"] == 2


def test_config_and_resume_work_after_moving_run_and_data_together(project, tmp_path,
                                                                    monkeypatch, capsys):
    moved = tmp_path / "moved"
    shutil.move(project, moved)  # the absolute paths in config.json now point nowhere
    assert not (project / "d").exists()
    monkeypatch.chdir(tmp_path)
    assert main(["fit", "--config", "moved/runs/r/config.json", "--out", "b", *FAST]) == 0
    assert json.loads((tmp_path / "b" / "config.json").read_text())["data"]["root"] == \
        str(moved / "d" / "64")
    assert main(["fit", "--out", "moved/runs/r", "--resume", "--max-steps", "2", *FAST]) == 0
    saved = json.loads((moved / "runs" / "r" / "config.json").read_text())
    assert saved["data"]["root"] == str(moved / "d" / "64")  # rewritten where it is now
    assert load_checkpoint(moved / "runs" / "r" / "last.pt")["step"] == 2
    # the data moved away from the run: one line naming where it was, exit 2
    shutil.move(moved / "d", tmp_path / "gone")
    capsys.readouterr()
    assert main(["fit", "--config", "moved/runs/r/config.json", "--out", "c", *FAST]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(moved / "d" / "64") in err


def test_init_checkpoint_is_found_after_a_move(project, tmp_path, monkeypatch):
    assert main(["fit", "--data", "d/64", "--out", "runs/ft", "--init", "runs/r/best.pt",
                 "--max-steps", "1", *FAST]) == 0
    saved = json.loads((project / "runs" / "ft" / "config.json").read_text())
    assert saved["init"] == str(project / "runs" / "r" / "best.pt")
    assert saved["relative_paths"]["init"] == os.path.join("..", "r", "best.pt")
    moved = tmp_path / "moved"
    shutil.move(project, moved)
    resolved = resolve_saved(saved, moved / "runs" / "ft")
    assert resolved["init"] == str(moved / "runs" / "r" / "best.pt")
    assert resolved["data"]["root"] == str(moved / "d" / "64")
    assert "relative_paths" not in resolved


def test_a_hand_written_config_keeps_meaning_the_current_folder(tmp_path, monkeypatch):
    """A config without relative_paths (written by hand, or by an older stillbox): its
    relative root is relative to the current folder, as before."""
    data = {"data": {"root": "d/64"}, "init": None}
    assert resolve_saved(data, tmp_path / "nowhere") == data


def test_infer_json_records_its_paths_both_ways(project, frames, monkeypatch):
    out = project / "inf"
    ck = os.path.relpath(project / "runs" / "r" / "best.pt")
    assert main(["infer", "--checkpoint", ck, "--images", str(frames), "--displacement",
                 "0.1", "--out", "inf", "--device", "cpu"]) == 0
    info = json.loads((out / "infer.json").read_text())
    assert info["checkpoint"] == str(project / "runs" / "r" / "best.pt")
    assert info["relative_paths"]["checkpoint"] == os.path.join("..", "runs", "r", "best.pt")
    assert info["images"] == str(frames)
    assert os.path.normpath(os.path.join(out, info["relative_paths"]["images"])) == str(frames)
