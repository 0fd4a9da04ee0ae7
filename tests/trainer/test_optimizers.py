"""The speed-run's own optimisers (trainer.optimizers): Lion against its published update rule,
ConvMuon against torch.optim.Muon on 2-D weights and torch.optim.AdamW on 1-D ones, and a
resumable ``fit`` with each."""

from __future__ import annotations

import pytest
import torch
import torch.nn as nn

from trainer.checkpoint import load_checkpoint
from trainer.cli import main
from trainer.config import OptimConfig
from trainer.optimizers import ConvMuon, Lion, build_optimizer, orthogonalize

FAST = ["--batch-size", "2", "--workers", "0", "--val-max-pairs", "4", "--log-every", "1",
        "--threads", "1", "--val-every", "100"]


def _grads(seed: int, *shapes):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(*s, generator=g) for s in shapes]


def test_lion_matches_its_update_rule():
    p0, g1, g2 = _grads(0, (4, 3), (4, 3), (4, 3))
    p = nn.Parameter(p0.clone())
    opt = Lion([p], lr=0.01, betas=(0.9, 0.99), weight_decay=0.1)
    # by hand: u = sign(b1 m + (1 - b1) g); p <- p (1 - lr wd) - lr u; m <- b2 m + (1 - b2) g
    want, m = p0.clone(), torch.zeros(4, 3)
    for g in (g1, g2):
        p.grad = g.clone()
        opt.step()
        u = torch.sign(0.9 * m + 0.1 * g)
        want = want * (1 - 0.01 * 0.1) - 0.01 * u
        m = 0.99 * m + 0.01 * g
    torch.testing.assert_close(p.detach(), want)
    # each element moved by lr per step (unit-sized signs), whatever the gradient's size
    assert torch.all((p.detach() - p0 * (1 - 1e-3) ** 2).abs() <= 0.02 + 1e-6)


def test_orthogonalize_pushes_singular_values_towards_one():
    (r,) = _grads(1, (16, 40))
    u, _, vh = torch.linalg.svd(r, full_matrices=False)
    g = u @ torch.diag(torch.logspace(-2, 1, 16)) @ vh  # singular values 0.01 .. 10
    s = torch.linalg.svdvals(orthogonalize(g))
    assert s.min() > 0.3 and s.max() < 1.3  # the quintic's band (~0.7-1.2 after 5 steps)
    torch.testing.assert_close(orthogonalize(g.T), orthogonalize(g).T)


def test_conv_muon_matches_torch_muon_on_matrices_and_adamw_on_vectors():
    w0, b0, gw1, gb1, gw2, gb2 = _grads(2, (24, 10), (24,), (24, 10), (24,), (24, 10), (24,))
    ours_w, ours_b = nn.Parameter(w0.clone()), nn.Parameter(b0.clone())
    ref_w, ref_b = nn.Parameter(w0.clone()), nn.Parameter(b0.clone())
    ours = ConvMuon([ours_w, ours_b], lr=0.02, momentum=0.95, betas=(0.9, 0.999),
                    weight_decay=0.01)
    muon = torch.optim.Muon([ref_w], lr=0.02, momentum=0.95, nesterov=True, weight_decay=0.01,
                            adjust_lr_fn="match_rms_adamw")
    adamw = torch.optim.AdamW([ref_b], lr=0.02, betas=(0.9, 0.999), weight_decay=0.01)
    for gw, gb in ((gw1, gb1), (gw2, gb2)):
        ours_w.grad, ref_w.grad, ours_b.grad, ref_b.grad = gw, gw.clone(), gb, gb.clone()
        ours.step(), muon.step(), adamw.step()
    # torch's Newton-Schulz runs in bf16, ours in fp32: the same update to bf16's precision
    dw_ours, dw_ref = (ours_w - w0).detach().flatten(), (ref_w - w0).detach().flatten()
    assert torch.cosine_similarity(dw_ours, dw_ref, dim=0) > 0.995
    assert dw_ours.norm() == pytest.approx(float(dw_ref.norm()), rel=0.03)
    torch.testing.assert_close(ours_b.detach(), ref_b.detach())


def test_conv_muon_sees_a_kernel_as_its_flattened_matrix():
    w0, g = _grads(3, (8, 3, 3, 3), (8, 3, 3, 3))
    conv, flat = nn.Parameter(w0.clone()), nn.Parameter(w0.reshape(8, 27).clone())
    for p, grad in ((conv, g), (flat, g.reshape(8, 27))):
        p.grad = grad.clone()
        ConvMuon([p], lr=0.01).step()
    torch.testing.assert_close(conv.detach().reshape(8, 27), flat.detach())


def test_build_optimizer_names_them():
    p = [nn.Parameter(torch.ones(3, 3))]
    cpu = torch.device("cpu")
    assert isinstance(build_optimizer(p, OptimConfig(optimizer="lion"), cpu), Lion)
    muon = build_optimizer(p, OptimConfig(optimizer="muon", momentum=0.95), cpu)
    assert isinstance(muon, ConvMuon) and muon.param_groups[0]["momentum"] == 0.95


@pytest.mark.parametrize("name", ["lion", "muon"])
def test_fit_with_each_resumes_exactly(name, fake_root, tmp_path):
    common = ["--data", str(fake_root), "--optimizer", name, "--lr", "1e-3", *FAST]
    assert main(["fit", "--out", str(tmp_path / "a"), "--max-steps", "4", *common]) == 0
    assert main(["fit", "--out", str(tmp_path / "b"), "--max-steps", "2", *common]) == 0
    assert main(["fit", "--out", str(tmp_path / "b"), "--resume", "--max-steps", "4"]) == 0
    a, b = (load_checkpoint(tmp_path / r / "last.pt") for r in "ab")
    assert a["config"]["optim"]["optimizer"] == name
    for key, value in a["models"]["depthnet"].items():
        assert torch.isfinite(value.float()).all()
        torch.testing.assert_close(value, b["models"]["depthnet"][key], msg=key)
