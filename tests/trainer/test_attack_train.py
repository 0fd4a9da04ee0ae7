"""Hostile input to ``stillbox-train`` (docs/safety.md), and the
malicious-checkpoint guarantee: every crafted checkpoint is refused without running its
payload (one ``torch.load``, ``weights_only=True``).
"""

from __future__ import annotations

import csv
import io
import os
import pickle
import zipfile

import numpy as np
import pytest
import torch
from fixtures import dead_pid, make_bed, nan_depths, one_line, run

from trainer.checkpoint import CheckpointError, load_checkpoint
from trainer.cli import main as train


def fit(root, out, *extra):
    return ["fit", "--data", root, "--out", out, "--batch-size", "2", "--workers", "0",
            "--threads", "1", "--no-batch-norm", "--log-every", "1", *extra]


# ----------------------------------------------------------------------------- data faults


def test_a_corrupt_training_file_is_one_line_naming_it(tmp_path, capsys):
    """Through a DataLoader worker process: its wrapped traceback becomes the file's line."""
    bed = make_bed(tmp_path)
    for s in ("0000", "0001"):
        for f in (bed.root / s).glob("RGB_*.jpg"):
            f.write_bytes(f.read_bytes()[:200])  # truncated JPEG
    rc, _, err = run(train, fit(bed.root, tmp_path / "run", "--max-steps", "2", "--workers",
                                "1"), capsys)
    line = one_line(err, rc, 2, "RGB_0000_0", "image does not decode")
    assert "DataLoader" not in line


def test_a_data_error_after_some_steps_leaves_the_run_resumable(tmp_path, capsys):
    bed = make_bed(tmp_path)
    bad = bed.root / "0002" / "RGB_0000_03.jpg"  # a validation frame: read after step 1
    good = bad.read_bytes()
    bad.write_bytes(good[:100])
    run_dir = tmp_path / "run"
    argv = fit(bed.root, run_dir, "--max-steps", "3", "--val-every", "1")
    rc, _, err = run(train, argv, capsys)
    one_line(err, rc, 2, str(bad))
    assert load_checkpoint(run_dir / "last.pt")["step"] == 1, "a checkpoint before dying"
    bad.write_bytes(good)
    rc, _, err = run(train, [*argv, "--resume"], capsys)
    assert rc == 0, err
    assert load_checkpoint(run_dir / "last.pt")["step"] == 3


def test_invalid_ground_truth_is_masked_and_reported_once(tmp_path, capsys):
    bed = make_bed(tmp_path)
    nan_depths(bed.root, ("0000", "0001"), everywhere=False)
    rc, _, err = run(train, fit(bed.root, tmp_path / "run", "--max-steps", "3"), capsys)
    assert rc == 0, err
    warnings = [ln for ln in err.splitlines() if "NaN/inf" in ln]
    assert len(warnings) == 1 and "ground-truth depth pixels" in warnings[0], err
    assert int(warnings[0].split()[1]) > 0  # "warning: <count> ground-truth ..."
    with open(tmp_path / "run" / "metrics.csv") as f:
        losses = [float(r["value"]) for r in csv.DictReader(f) if r["tag"] == "train/loss"]
    assert losses and all(np.isfinite(losses))


def test_a_depth_map_with_no_valid_pixel_is_refused(tmp_path, capsys):
    bed = make_bed(tmp_path)
    nan_depths(bed.root, ("0000", "0001"), everywhere=True)
    rc, _, err = run(train, fit(bed.root, tmp_path / "run", "--max-steps", "2"), capsys)
    one_line(err, rc, 2, "Depth_0000_0", "no finite pixel")


# ----------------------------------------------------------------------------- runs


def test_resume_without_a_run_garbage_config_and_stale_temp_files(tmp_path, capsys):
    bed = make_bed(tmp_path)
    run_dir = tmp_path / "run"
    rc, _, err = run(train, fit(bed.root, run_dir, "--max-steps", "1", "--resume"), capsys)
    one_line(err, rc, 2, "holds no run")
    assert not run_dir.exists()
    run_dir.mkdir()
    for content in (b"[1, 2]", b"\xff\xfe", b"{", b'{"train": {"lr": true}}',
                    b'{"optim": {"lr": Infinity}}', b'{"data": []}'):
        (run_dir / "config.json").write_bytes(content)
        rc, _, err = run(train, fit(bed.root, run_dir, "--resume"), capsys)
        one_line(err, rc, 2)
    (run_dir / "config.json").unlink()
    stale = run_dir / f".last.pt.tmp{dead_pid()}"
    stale.write_bytes(b"x" * 1000)
    rc, _, err = run(train, fit(bed.root, run_dir, "--max-steps", "1"), capsys)
    assert rc == 0, err
    assert not stale.exists()


def test_resume_does_not_duplicate_metrics_rows(tmp_path, capsys):
    bed = make_bed(tmp_path)
    run_dir = tmp_path / "run"
    argv = fit(bed.root, run_dir, "--val-every", "100", "--ckpt-every", "100")
    assert run(train, [*argv, "--max-steps", "2"], capsys)[0] == 0
    with open(run_dir / "metrics.csv", "a", newline="") as f:  # logged, then killed before
        csv.writer(f).writerows([[3, "train/loss", 9.0, 0.0], [4, "train/loss", 9.0, 0.0]])
    assert run(train, [*argv, "--max-steps", "4", "--resume"], capsys)[0] == 0
    with open(run_dir / "metrics.csv") as f:
        steps = [int(r["step"]) for r in csv.DictReader(f) if r["tag"] == "train/loss"]
    assert steps == [1, 2, 3, 4]


@pytest.mark.parametrize("args,needle", [
    (["--lr", "inf"], "optim.lr"), (["--max-depth", "nan"], "data.max_depth"),
    (["--gamma", "inf"], "optim.gamma"),
    (["--data", "stream:tiny:render.z_far=Infinity"], "render.z_far"),
    (["--data", "stream:tiny:render.hfov_deg=true"], "render.hfov_deg"),
])
def test_non_finite_and_boolean_values(tmp_path, capsys, args, needle):
    bed = make_bed(tmp_path)
    rc, _, err = run(train, [*fit(bed.root, tmp_path / "run"), *args], capsys)
    one_line(err, rc, 2, needle)
    assert not (tmp_path / "run").exists()


# ----------------------------------------------------------------------------- infer, study


def test_infer_displacement_overflow_and_read_only_out(ckpt, frames, tmp_path, capsys,
                                                       monkeypatch):
    base = ["infer", "--checkpoint", ckpt, "--images", frames]
    rc, _, err = run(train, [*base, "--out", tmp_path / "o", "--displacement", "1e308"], capsys)
    one_line(err, rc, 2, "--displacement 1e+308")
    assert not (tmp_path / "o").exists()
    ro = tmp_path / "ro"
    ro.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, m, **k: False if str(p).startswith(str(ro))
                        else real(p, m, **k))  # what a read-only filesystem answers
    rc, _, err = run(train, [*base, "--out", ro / "o", "--displacement", "0.1"], capsys)
    one_line(err, rc, 2, "not writable")


def test_study_checks_its_checkpoints_before_generating(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"PK\x03\x04 not really")
    out = tmp_path / "study"
    rc, _, err = run(train, ["study", "rotation", "--checkpoint", bad, "--out", out,
                             "--renderer", "fake", "--scenes", "1", "--levels", "0"], capsys)
    one_line(err, rc, 2, "bad.pt")
    assert not out.exists()
    (tmp_path / "cfg.json").write_text("[]")
    rc, _, err = run(train, ["study", "rotation", "--config", tmp_path / "cfg.json", "--out",
                             out], capsys)
    one_line(err, rc, 2, "cannot read --config")


# ----------------------------------------------------------------------------- checkpoints


class _Payload:
    """Unpickling this runs ``touch <marker>``."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class _EvalPayload(_Payload):
    def __reduce__(self):
        return (eval, (f"open({self.marker!r}, 'w').close()",))


def _zip_with(path, pkl: bytes) -> None:
    """A torch zip checkpoint whose data.pkl is ``pkl``."""
    buf = io.BytesIO()
    torch.save({"w": torch.zeros(1)}, buf)
    with zipfile.ZipFile(buf) as src, zipfile.ZipFile(path, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            dst.writestr(item, pkl if item.filename.endswith("data.pkl") else data)


MALICIOUS = {
    "raw-pickle": lambda p, m: p.write_bytes(pickle.dumps(_Payload(m))),
    "raw-pickle-eval": lambda p, m: p.write_bytes(pickle.dumps(_EvalPayload(m))),
    "torch-save-top": lambda p, m: torch.save(_Payload(m), p),
    "torch-save-in-models": lambda p, m: torch.save({"models": {"depthnet": _Payload(m)},
                                                     "config": {}}, p),
    "torch-save-state-dict": lambda p, m: torch.save({"state_dict": {"w": _EvalPayload(m)}}, p),
    "zip-data-pkl": lambda p, m: _zip_with(p, pickle.dumps(_Payload(m), protocol=2)),
}


@pytest.mark.parametrize("kind", sorted(MALICIOUS))
def test_malicious_checkpoints_are_refused_without_running_their_payload(
        tmp_path, capsys, frames, kind):
    bed = make_bed(tmp_path)
    marker = tmp_path / "PWNED"
    evil = tmp_path / "evil.pt"
    MALICIOUS[kind](evil, marker)
    with pytest.raises(CheckpointError):
        load_checkpoint(evil)
    for argv in (["eval", "--checkpoint", evil, "--data", bed.root],
                 ["infer", "--checkpoint", evil, "--images", frames, "--displacement", "0.1",
                  "--out", tmp_path / "o"],
                 fit(bed.root, tmp_path / "run", "--init", evil)):
        rc, _, err = run(train, argv, capsys)
        one_line(err, rc, 2, "evil.pt")
    assert not marker.exists(), "the payload ran"
    assert not (tmp_path / "o").exists() and not (tmp_path / "run").exists()


def test_a_truncated_checkpoint_says_more_than_its_exception_type(ckpt, tmp_path, capsys):
    cut = tmp_path / "cut.pt"
    cut.write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 2])
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(cut)
    msg = str(e.value)
    assert "truncated" in msg and len(msg.split(": ", 2)[-1]) > len("RuntimeError")
    bogus = tmp_path / "bogus.pt"
    torch.save({"models": {"depthnet": {"w": 1}}, "config": {}}, bogus)
    with pytest.raises(CheckpointError, match="malformed"):
        load_checkpoint(bogus)
    assert "\n" not in msg
