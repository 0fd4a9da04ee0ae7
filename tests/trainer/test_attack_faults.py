"""Faults and hostile input to ``stillbox-train`` that used to end in a traceback, a hang or
debris: absurd workers / threads, devices that do not exist, a full disk while a checkpoint
is written, a kill right after ``metrics.csv`` was created, odd footage and frames, study
arguments that escape the study, read-only outputs, TensorBoard events after a resume.

Each test fails on the code before this change and states what must hold now: exit code 2
(bad input) or 1 (an environment fault), one stderr line naming the input, nothing left.
"""

from __future__ import annotations

import csv
import errno
import os

import numpy as np
import pytest
import torch
from fixtures import make_bed, one_line, run, write_footage_folder
from PIL import Image

from trainer.cli import main as train


def fit(root, out, *extra):
    return ["fit", "--data", root, "--out", out, "--batch-size", "2", "--workers", "0",
            "--threads", "1", "--no-batch-norm", "--log-every", "1", *extra]


def _leftovers(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name) if folder.is_dir() \
        else []


# ----------------------------------------------------------------------------- resources


@pytest.mark.parametrize("args,needle", [
    (["--workers", "100000"], "data.workers=100000"),
    (["--threads", "1000000000"], "train.threads=1000000000"),
    (["--threads", "-3"], "train.threads=-3"),
])
def test_workers_and_threads_beyond_the_machine_are_one_line(tmp_path, capsys, args, needle):
    bed = make_bed(tmp_path)
    rc, _, err = run(train, [*fit(bed.root, tmp_path / "run"), *args], capsys)
    one_line(err, rc, 2, needle, "core")
    assert not (tmp_path / "run").exists()


def test_threads_in_a_config_file_are_checked_too(tmp_path, capsys):
    bed = make_bed(tmp_path)
    cfg = tmp_path / "c.json"
    cfg.write_text('{"method": "supervised", "train": {"threads": 1000000000}}')
    argv = ["fit", "--config", cfg, "--data", bed.root, "--out", tmp_path / "run"]
    rc, _, err = run(train, argv, capsys)
    one_line(err, rc, 2, "train.threads=1000000000")
    assert not (tmp_path / "run").exists()


# ----------------------------------------------------------------------------- devices


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks a machine without cuda:99")
@pytest.mark.parametrize("device", ["cuda:99", "banana", "cuda"] if not torch.cuda.is_available()
                         else ["cuda:99", "banana"])
def test_devices_that_do_not_exist(tmp_path, capsys, ckpt, device):
    bed = make_bed(tmp_path)
    rc, _, err = run(train, [*fit(bed.root, tmp_path / "run"), "--device", device], capsys)
    line = one_line(err, rc, 2, repr(device))
    assert "unexpected" not in line
    assert not (tmp_path / "run").exists()
    rc, _, err = run(train, ["eval", "--checkpoint", ckpt, "--data", bed.root, "--device",
                             device], capsys)
    one_line(err, rc, 2, repr(device))


# ----------------------------------------------------------------------------- disk full


def test_a_full_disk_while_checkpointing_is_one_line_and_leaves_no_temp(tmp_path, capsys,
                                                                        monkeypatch):
    from matplotlib.figure import Figure

    import trainer.checkpoint as ck

    real_save = torch.save

    def full_save(obj, f, *a, **k):  # writes a little, then what torch says on ENOSPC
        with open(f, "wb") as fh:
            fh.write(b"PK\x03\x04" + b"\x00" * 100)
        raise RuntimeError("[enforce fail at inline_container.cc:603] . unexpected pos 64 vs 0")

    def full_fig(self, fname, *a, **k):
        with open(fname, "wb") as fh:
            fh.write(b"\x89PNG")
        raise OSError(errno.ENOSPC, "No space left on device")

    bed = make_bed(tmp_path)
    run_dir = tmp_path / "run"
    monkeypatch.setattr(ck.torch, "save", full_save)
    monkeypatch.setattr(Figure, "savefig", full_fig)
    rc, _, err = run(train, fit(bed.root, run_dir, "--max-steps", "2", "--val-every", "1"),
                     capsys)
    err = "\n".join(ln for ln in err.splitlines() if not ln.startswith("curves.png"))
    one_line(err, rc, 1, "cannot write checkpoint", "best.pt", "disk")
    assert _leftovers(run_dir) == [], "no .best.pt.tmp<pid> / .curves.png.tmp.png left"
    monkeypatch.setattr(ck.torch, "save", real_save)


# ----------------------------------------------------------------------------- metrics.csv


def test_a_kill_right_after_metrics_csv_was_created_loses_no_header(tmp_path, capsys):
    bed = make_bed(tmp_path)
    run_dir = tmp_path / "run"
    argv = fit(bed.root, run_dir, "--val-every", "100", "--ckpt-every", "100")
    assert run(train, [*argv, "--max-steps", "1"], capsys)[0] == 0
    (run_dir / "metrics.csv").write_text("")  # what a kill -9 after open("a") left
    rc, _, err = run(train, [*argv, "--max-steps", "3", "--resume"], capsys)
    assert rc == 0 and "curves.png not written" not in err, err
    with open(run_dir / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows if r["tag"] == "train/loss"] == [2, 3]
    assert (run_dir / "curves.png").is_file()


def test_the_logger_creates_metrics_csv_whole(tmp_path):
    from trainer.logging_utils import RunLogger

    log = RunLogger(tmp_path, tensorboard=False)
    log.close()
    assert (tmp_path / "metrics.csv").read_text().startswith("step,tag,value,wall_time")
    (tmp_path / "metrics.csv").write_text("1,train/loss,0.5,0.0\n")  # header lost, rows kept
    log = RunLogger(tmp_path, tensorboard=False)
    log.scalars(2, {"train/loss": 0.25})
    log.close()
    with open(tmp_path / "metrics.csv") as f:
        assert [r["step"] for r in csv.DictReader(f)] == ["1", "2"]


def test_tensorboard_events_after_the_checkpoint_are_purged_on_resume(tmp_path, capsys):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from torch.utils.tensorboard import SummaryWriter

    bed = make_bed(tmp_path)
    run_dir = tmp_path / "run"
    argv = fit(bed.root, run_dir, "--val-every", "100", "--ckpt-every", "100")
    assert run(train, [*argv, "--max-steps", "2"], capsys)[0] == 0
    w = SummaryWriter(str(run_dir / "tb"))  # a killed run logged steps 3, 4 after last.pt
    for s in (3, 4):
        w.add_scalar("train/loss", 99.0, s)
    w.close()
    assert run(train, [*argv, "--max-steps", "4", "--resume"], capsys)[0] == 0
    acc = EventAccumulator(str(run_dir / "tb"))
    acc.Reload()
    events = acc.Scalars("train/loss")
    assert [e.step for e in events] == [1, 2, 3, 4]
    assert all(e.value != 99.0 for e in events), "the dead run's steps 3, 4 are gone"


# ----------------------------------------------------------------------------- footage, infer


def test_footage_frames_of_different_sizes_name_the_frame(tmp_path, capsys):
    footage = write_footage_folder(tmp_path / "f", make_bed(tmp_path).root)
    scene = sorted(p for p in footage.iterdir() if p.is_dir())[0]
    odd = scene / "000002.png"
    Image.new("RGB", (7680, 4320)).save(odd)  # an 8k frame in a 64 px scene
    argv = ["fit", "--method", "unsupervised", "--data", footage, "--out", tmp_path / "run",
            "--batch-size", "2", "--workers", "0", "--threads", "1", "--max-steps", "1"]
    rc, _, err = run(train, argv, capsys)
    one_line(err, rc, 2, "000002.png", "7680x4320")
    assert not (tmp_path / "run").exists()


def test_infer_refuses_a_400_megapixel_frame(ckpt, frames, tmp_path, capsys):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for p in sorted(frames.iterdir()):
        (imgs / p.name).write_bytes(p.read_bytes())
    Image.new("1", (20000, 20000)).save(imgs / "9.png")  # 400 Mpx in a few kB
    rc, _, err = run(train, ["infer", "--checkpoint", ckpt, "--images", imgs,
                             "--displacement", "0.1", "--out", tmp_path / "o"], capsys)
    one_line(err, rc, 2, "9.png", "too large")
    assert not (tmp_path / "o").exists()


def test_a_failed_infer_leaves_no_outputs(ckpt, frames, tmp_path, capsys, monkeypatch):
    import trainer.infer as inf

    calls = []
    real = inf._save_png

    def die_on_second(path, rgb):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, rgb)

    monkeypatch.setattr(inf, "_save_png", die_on_second)
    out = tmp_path / "o"
    rc, _, err = run(train, ["infer", "--checkpoint", ckpt, "--images", frames,
                             "--displacement", "0.1", "--out", out, "--batch-size", "1"],
                     capsys)
    one_line(err, rc, 1, "No space left")
    assert len(calls) == 2 and not out.exists(), "the first frame's depth map is gone too"


# ----------------------------------------------------------------------------- studies


STUDIES = {
    "compare": ["study", "compare", "--renderer", "fake", "--rows", "depthnet",
                "--train-scenes", "3", "--test-scenes", "3", "--steps", "1"],
    "transfer": ["study", "transfer", "--renderer", "fake", "--source-scenes", "3",
                 "--target-scenes", "3", "--pretrain-steps", "1", "--steps", "1"],
}


@pytest.mark.parametrize("study", sorted(STUDIES))
@pytest.mark.parametrize("fit_args,needle", [
    ("--out ELSEWHERE", "--out is set by the study"),
    ("--out=ELSEWHERE --lr 1e-3", "--out is set by the study"),
    ("--nosuch 1", "--nosuch"),
    ("--lr banana", "--lr"),
])
def test_study_fit_args_are_checked_before_anything_is_generated(tmp_path, capsys, study,
                                                                 fit_args, needle):
    out = tmp_path / "study"
    rc, _, err = run(train, [*STUDIES[study], "--out", out, f"--fit-args={fit_args}"], capsys)
    one_line(err, rc, 2, "--fit-args", needle)
    assert not out.exists() and not (tmp_path / "ELSEWHERE").exists()


@pytest.mark.parametrize("what", ["fit", "compare", "transfer"])
def test_a_read_only_out_is_one_line_before_any_work(tmp_path, capsys, monkeypatch, what):
    bed = make_bed(tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, m, **k: False if str(p).startswith(str(ro))
                        else real(p, m, **k))  # what a read-only filesystem answers
    argv = fit(bed.root, ro / "run") if what == "fit" else [*STUDIES[what], "--out", ro / "s"]
    rc, _, err = run(train, argv, capsys)
    one_line(err, rc, 2, "--out", "not writable")
    assert list(ro.iterdir()) == []


@pytest.mark.parametrize("kind", ["truncated", "huge"])
def test_transfer_refuses_a_bad_target_texture_before_generating(tmp_path, capsys, kind):
    tex = tmp_path / "tex"
    tex.mkdir()
    rng = np.random.default_rng(0)
    Image.fromarray(rng.integers(0, 256, (64, 64, 3), np.uint8)).save(tex / "ok.jpg")
    if kind == "truncated":
        Image.fromarray(rng.integers(0, 256, (64, 64, 3), np.uint8)).save(tex / "bad.jpg")
        raw = (tex / "bad.jpg").read_bytes()
        (tex / "bad.jpg").write_bytes(raw[: len(raw) * 2 // 3])  # the header intact
    else:
        Image.new("1", (20000, 20000)).save(tex / "bad.png")
    out = tmp_path / "study"
    rc, _, err = run(train, [*STUDIES["transfer"], "--out", out, "--target-textures", tex],
                     capsys)
    one_line(err, rc, 2, "--target-textures", "bad.")
    assert not out.exists()
