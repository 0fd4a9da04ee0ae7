"""DepthNet shapes and the multi-scale L1 loss."""

from __future__ import annotations

import math

import pytest
import torch

from trainer.methods.losses import (
    area_downsample,
    multiscale_l1,
    multiscale_log_l1,
    supervised_loss,
)
from trainer.models import DepthNet


@pytest.mark.parametrize("size", [64, 128])
def test_output_shapes(size):
    torch.manual_seed(0)
    net = DepthNet(batch_norm=True)
    outs = net(torch.rand(2, 6, size, size))
    assert [tuple(o.shape) for o in outs] == [(2, size // 2**s, size // 2**s) for s in range(2, 7)]
    assert all(bool((o >= 0).all()) for o in outs)  # ELU + 1 (may underflow to 0 at init)
    net.eval()
    assert tuple(net.predict(torch.rand(1, 6, size, size)).shape) == (1, size, size)


def test_non_square_and_param_count():
    net = DepthNet(batch_norm=False)
    assert 10.2e6 < sum(p.numel() for p in net.parameters()) < 10.4e6
    outs = net(torch.rand(1, 6, 64, 128))
    assert tuple(outs[0].shape) == (1, 16, 32)
    with pytest.raises(ValueError, match="6, H, W"):
        net(torch.rand(1, 3, 64, 64))


def test_loss_zero_when_prediction_equals_target():
    target = torch.rand(2, 64, 64) * 100
    preds = [area_downsample(target, (64 // 2**s, 64 // 2**s)) for s in range(2, 7)]
    assert float(multiscale_l1(preds, target)) == pytest.approx(0.0, abs=1e-5)


def test_loss_hand_computed():
    # Constant maps: every scale's |error| is the same constant, so the loss is sum(w) * err.
    target = torch.full((1, 64, 64), 10.0)
    preds = [torch.full((1, 64 // 2**s, 64 // 2**s), 12.0) for s in range(2, 7)]
    assert float(multiscale_l1(preds, target)) == pytest.approx(2.0 * 0.435)
    w = (1.0, 0.0, 0.0, 0.0, 0.0)
    t = torch.zeros(1, 8, 8)
    t[0, :4, :4] = 4.0  # area-downsampled to 4x4: top-left 2x2 = 4, rest 0
    p = [torch.zeros(1, 4, 4)] + [torch.zeros(1, 1, 1)] * 4
    assert float(multiscale_l1(p, t, w)) == pytest.approx(4.0 * 4 / 16)
    with pytest.raises(ValueError):
        multiscale_l1(p[:4], t, w)


def test_log_l1_known_answers_and_scale_free():
    target = torch.rand(2, 64, 64) * 50 + 0.5
    preds = [area_downsample(target, (64 // 2**s, 64 // 2**s)) for s in range(2, 7)]
    assert float(multiscale_log_l1(preds, target)) == pytest.approx(0.0, abs=1e-5)
    # every prediction off by the same factor: |log 2| per pixel at every scale
    doubled = [p * 2 for p in preds]
    assert float(multiscale_log_l1(doubled, target)) == pytest.approx(math.log(2) * 0.435,
                                                                        rel=1e-5)
    # the same relative error costs the same at 0.5 m as at 50 m (L1 in metres: 100x more)
    near, far = torch.full((1, 64, 64), 0.5), torch.full((1, 64, 64), 50.0)
    p_near = [torch.full((1, 64 // 2**s, 64 // 2**s), 0.6) for s in range(2, 7)]
    p_far = [torch.full((1, 64 // 2**s, 64 // 2**s), 60.0) for s in range(2, 7)]
    assert float(multiscale_log_l1(p_near, near)) == pytest.approx(
        float(multiscale_log_l1(p_far, far)), rel=1e-5)
    assert float(multiscale_l1(p_far, far)) == pytest.approx(
        100 * float(multiscale_l1(p_near, near)), rel=1e-4)
    assert float(supervised_loss("l1", p_far, far)) == float(multiscale_l1(p_far, far))
    with pytest.raises(ValueError, match="unknown loss"):
        supervised_loss("l2", p_far, far)


def test_log_l1_keeps_a_gradient_where_elu_saturates():
    """A pre-activation deep in ELU's flat part (output ~0 for a 1 m target): the metre L1
    passes almost no gradient back, the log L1 a unit one."""
    x = torch.full((1, 16, 16), -8.0, requires_grad=True)
    target = torch.ones(1, 64, 64)
    grads = {}
    for name in ("l1", "log_l1"):
        x.grad = None
        out = torch.nn.functional.elu(x) + 1
        supervised_loss(name, [out], target, (1.0,)).backward()
        grads[name] = float(x.grad.abs().sum())
    assert grads["l1"] < 1e-3 and grads["log_l1"] == pytest.approx(1.0, rel=1e-3)


def test_head_init_depth_starts_on_the_linear_side():
    torch.manual_seed(0)
    net = DepthNet(batch_norm=True, head_init_depth=10.0)
    with torch.no_grad():
        outs = net(torch.rand(2, 6, 64, 64))
    for o in outs:
        assert float(o.min()) > 5.0 and float(o.max()) < 15.0  # no pixel saturated at 0


def test_exp_heads_start_at_the_init_depth_and_are_log_depths():
    torch.manual_seed(0)
    net = DepthNet(batch_norm=True, head_init_depth=10.0, depth_activation="exp")
    with torch.no_grad():
        outs = net(torch.rand(2, 6, 64, 64))
    for o in outs:
        assert float(o.min()) > 8.0 and float(o.max()) < 12.5
    head = torch.tensor([[[[-20.0, 0.0, math.log(40.0), 20.0]]]])
    got = net._act(head)[0, 0]  # clamped to the documented log-depth range, then exp
    assert got.tolist() == pytest.approx([math.exp(-9.0), 1.0, 40.0, math.exp(8.0)], rel=1e-5)


def test_exp_heads_give_a_log_loss_the_same_gradient_at_every_depth():
    """Why the option exists: through ELU + 1 a log loss's gradient on a head at depth d is
    1 / d (a pixel at 50 m learns 50x slower than one at 1 m); through exp it is 1."""
    net_elu = DepthNet(depth_activation="elu")
    net_exp = DepthNet(depth_activation="exp")
    target = torch.full((1, 1, 2), 100.0)  # above both predictions: same sign everywhere
    for net, heads, want in ((net_elu, [4.0, 49.0], [1 / 5, 1 / 50]),
                             (net_exp, [math.log(5.0), math.log(50.0)], [1.0, 1.0])):
        x = torch.tensor(heads).reshape(1, 1, 1, 2).requires_grad_(True)
        loss = supervised_loss("log_l1", [net._act(x)], target, (1.0,))
        loss.backward()
        assert (-x.grad.flatten() * 2).tolist() == pytest.approx(want, rel=1e-4)


def test_unknown_depth_activation_is_refused():
    with pytest.raises(ValueError, match="depth_activation='relu'"):
        DepthNet(depth_activation="relu")
