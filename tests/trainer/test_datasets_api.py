"""trainer.datasets: the public module other training code imports; its documented five-line
example runs as written (and the README shows the same lines)."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import torch

import trainer.datasets as D

ROOT = Path(__file__).resolve().parents[2]


def example_lines(text: str) -> list[str]:
    """The indented code block after 'in five lines::' in the module docstring."""
    block = text.split("in five lines::\n\n", 1)[1].split("\n\n", 1)[0]
    return [line[4:] for line in block.splitlines()]


def test_documented_example_runs(tiny_dataset, tmp_path, monkeypatch):
    lines = example_lines(D.__doc__)
    assert len(lines) == 5
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "tiny").symlink_to(tiny_dataset)
    monkeypatch.chdir(tmp_path)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec("\n".join(lines), {})
    assert out.getvalue().strip() == ("torch.Size([8, 3, 64, 64]) torch.Size([8, 3, 64, 64]) "
                                      "torch.Size([8, 64, 64]) torch.Size([8, 3, 3])")
    readme = (ROOT / "README.md").read_text()
    assert "\n".join(lines) in readme  # the README shows the same example


def test_public_names_and_streams():
    for name in D.__all__:
        assert getattr(D, name) is not None, name
    pairs = D.stream_pairs("tiny", num_scenes=2, chunk_scenes=2, renderer="fake")
    sample = next(iter(pairs))
    assert isinstance(sample, D.PairSample) and sample.ref.shape == (3, 64, 64)
    assert sample.ref.dtype == torch.uint8 and sample.target.dtype == torch.float32
    windows = D.stream_windows("tiny", num_scenes=2, chunk_scenes=2, seq_length=3,
                               renderer="fake")
    w = next(iter(windows))
    assert isinstance(w, D.SequenceSample) and w.imgs.shape == (3, 3, 64, 64)
    assert w.poses.shape == (3, 4, 4)
