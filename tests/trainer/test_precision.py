"""Precision (trainer/precision.py): the one fp32 pattern, every method correct under forced
autocast, the policy table with mocked CPU flags / CUDA / environment, the start-up probe
mocked both ways, the small-convolution exclusion, every network's gradients under the fast
path, and the torch defect itself where the native bf16 kernel is present.

Nothing here depends on the CPU it runs on, except the defect reproduction (skipped, with the
reason, where the native kernel is absent). Forced bf16 is emulated and slow on a CPU without
native bf16: these tests stay a few steps long on tiny data."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from fixtures import write_box_root
from torch.utils.data import DataLoader

from trainer import geometry as G
from trainer import metrics, precision
from trainer.config import DataConfig, ModelConfig, RunConfig, TrainConfig
from trainer.errors import ConfigError
from trainer.methods import depth_supervision, get_method, losses, photometric
from trainer.models import build_depthnet
from trainer.models import posenet as posenet_mod
from trainer.models.dispnet import DispNet
from trainer.models.posenet import PoseNet
from trainer.models.posexpnet import PoseExpNet

CPU = torch.device("cpu")


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/fixtures.py


@pytest.fixture(scope="module")
def box32(tmp_path_factory):
    """2 rendered box scenes (1 train, 1 val) of 5 frames at 32 px."""
    return write_box_root(tmp_path_factory.mktemp("prec") / "32", n_scenes=2, n_frames=5,
                          size=32)


# ----------------------------------------------------------------------------- fp32 pattern

#: The audited set: everything after the networks that reduces, inverts or does pose maths.
AUDITED = [
    *(getattr(G, n) for n in ("inverse_warp", "rotation_warp", "so3_exp", "so3_log",
                              "pose_vec_to_mat", "invert_transform", "gt_relative_poses")),
    *(getattr(metrics, n) for n in ("scaled_metrics", "per_image_metrics", "depth_metrics",
                                    "rotation_error", "translation_direction_error",
                                    "pose_errors", "window_pose_errors")),
    *(getattr(photometric, n) for n in ("ssim", "photometric_loss", "warped_photometric",
                                        "laplacian_smoothness", "second_order_smoothness",
                                        "edge_aware_disparity_smoothness")),
    losses.supervised_loss, losses.area_downsample, depth_supervision.depth_supervision_loss,
    posenet_mod.pose_matrices, posenet_mod.relative_to_target,
]


@pytest.mark.parametrize("fn", AUDITED, ids=lambda f: f.__name__)
def test_losses_metrics_and_pose_maths_go_through_the_one_fp32_pattern(fn):
    assert getattr(fn, "fp32", False), f"{fn.__module__}.{fn.__name__} is not @fp32"


def test_fp32_turns_autocast_off_and_casts_half_arguments():
    @precision.fp32
    def f(a, pair, b=None):
        assert not torch.is_autocast_enabled("cpu")
        return a @ a, pair[0].dtype, b.dtype

    x = torch.rand(4, 4, dtype=torch.bfloat16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y, d0, d1 = f(x, (x, 1), b=x.double())
        assert torch.is_autocast_enabled("cpu")  # restored after the call
        with precision.fp32():
            assert (torch.rand(2, 2) @ torch.rand(2, 2)).dtype == torch.float32
    assert (y.dtype, d0, d1) == (torch.float32, torch.float32, torch.float64)


def _batch(method, cfg, n=2):
    train, _ = method.train_datasets(cfg)
    return next(iter(DataLoader(train, batch_size=n)))


@pytest.mark.parametrize("name,opts", [
    ("supervised", {}),
    ("unsupervised", {"supervise_depth": True, "supervise_rotation": True,
                      "supervise_translation": True}),
    ("sfmlearner", {"exp_weight": 0.2}),
])
def test_every_method_trains_under_forced_autocast_with_fp32_losses(box32, name, opts):
    """The sfmlearner step used to fail here on any CPU ("expected scalar type Float but
    found BFloat16" in torch.linalg.cross: the pose errors ran after the fp32 block)."""
    m = get_method(name)
    cfg = RunConfig(method=name, data=DataConfig(root=str(box32), workers=0),
                    options=m.options_class(**opts)).validate()
    batch = _batch(m, cfg)
    torch.manual_seed(0)
    models = m.build_models(cfg)
    for x in models.values():
        x.eval()  # the same BatchNorm statistics in both passes
    loss32, logs32 = m.training_step(models, batch, cfg)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss16, logs16 = m.training_step(models, batch, cfg)
    loss16.backward()
    assert loss16.dtype == torch.float32 and bool(torch.isfinite(loss16))
    l16, l32 = float(loss16.detach()), float(loss32.detach())
    assert abs(l16 - l32) < 0.05 * abs(l32) + 1e-3
    assert set(logs16) == set(logs32)
    for k, v in logs16.items():
        v = torch.as_tensor(v)
        assert v.dtype != torch.bfloat16, k
    grads = [p.grad for x in models.values() for p in x.parameters() if p.grad is not None]
    assert grads and all(bool(torch.isfinite(g).all()) for g in grads)


# ----------------------------------------------------------------------------- the policy


@pytest.mark.parametrize("flags,method,want", [
    ({"avx512f", "avx512_bf16"}, "supervised", True),
    ({"amx_bf16"}, "supervised", True),
    ({"avx512f", "avx512_bf16"}, "unsupervised", False),  # 0.9-1.1x: not worth it
    ({"avx512f", "avx512_bf16"}, "sfmlearner", False),
    ({"avx512f", "avx2"}, "supervised", False),  # emulated bf16: 0.5x and slower
    ({"avx2"}, "unsupervised", False),
    ({"avx512f", "avx512_bf16"}, "a-new-method", False),  # not in the table: fp32
])
def test_auto_follows_the_table_on_mocked_cpus(monkeypatch, flags, method, want):
    monkeypatch.delenv(precision.FAST_PATH_ENV, raising=False)
    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset(flags))
    on, why = precision.decide_fast_path(CPU, method)
    assert on is want and why.startswith(f"auto for {method} on a CPU")


@pytest.mark.parametrize("bf16_ok", [True, False])
def test_auto_on_a_mocked_cuda(monkeypatch, bf16_ok):
    monkeypatch.delenv(precision.FAST_PATH_ENV, raising=False)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: bf16_ok)
    for method in ("supervised", "unsupervised", "sfmlearner"):
        assert precision.decide_fast_path(torch.device("cuda:0"), method)[0] is bf16_ok


def test_the_environment_decides_auto_and_explicit_flags_win(monkeypatch):
    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset({"avx512_bf16"}))
    auto = TrainConfig()  # bf16 / channels_last None
    for env, want in (("on", True), ("off", False), ("ON ", True), ("", True), ("auto", True)):
        monkeypatch.setenv(precision.FAST_PATH_ENV, env)
        train, why = precision.resolve_fast_path(auto, CPU, "supervised")
        assert train.bf16 is train.channels_last is want, (env, why)
    monkeypatch.setenv(precision.FAST_PATH_ENV, "on")
    given = TrainConfig(bf16=False, channels_last=True)
    assert precision.resolve_fast_path(given, CPU, "supervised") == (given, "as given")
    half, _ = precision.resolve_fast_path(TrainConfig(bf16=False), CPU, "supervised")
    assert (half.bf16, half.channels_last) == (False, True)  # only the unset one follows
    monkeypatch.setenv(precision.FAST_PATH_ENV, "maybe")
    with pytest.raises(ConfigError, match="STILLBOX_FAST_PATH='maybe'"):
        precision.decide_fast_path(CPU, "supervised")


def test_fit_prints_the_precision_on_its_first_lines(box32, tmp_path, capsys, monkeypatch):
    from trainer.cli import main as cli_main

    monkeypatch.setenv(precision.FAST_PATH_ENV, "off")
    argv = ["fit", "--data", str(box32), "--out", str(tmp_path / "r"), "--max-steps", "1",
            "--batch-size", "2", "--workers", "0", "--threads", "1", "--image-every", "0"]
    assert cli_main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1] == ("fit: precision: fp32 (STILLBOX_FAST_PATH=off; --bf16 "
                        "--channels-last for the fast path)"), lines
    assert cli_main([*argv[:4], str(tmp_path / "r"), "--resume", "--max-steps", "2"]) == 0
    assert "fit: precision: fp32" in capsys.readouterr().out  # a resumed run says it too


# ----------------------------------------------------------------------------- the defect


def _defect_seeds(seeds=10) -> int:
    """How many of ``seeds`` seeds of the raw reproduction give a wrong weight gradient."""
    wrong = 0
    for seed in range(seeds):
        torch.manual_seed(seed)
        conv = torch.nn.Conv2d(256, 256, 3, 2, 1)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            y = conv(torch.randn(4, 256, 1, 1))
        y.float().sum().backward()
        g = conv.weight.grad.clone()
        g[:, :, 1, 1] = 0
        wrong += not bool((g == 0).all())
    return wrong


NATIVE = precision.cpu_has_native_bf16() and torch.ops.mkldnn._is_mkldnn_bf16_supported()


@pytest.mark.skipif(not NATIVE, reason="the defect lives in oneDNN's native bf16 kernel: this "
                    "CPU has no avx512_bf16 / amx_bf16, torch takes exact kernels here")
def test_torch_bf16_conv_weight_gradient_defect_still_reproduces():
    """torch 2.13.0: wrong in 8 of 10 seeds. When this fails, torch fixed it: the probe then
    passes and the exclusion in trainer/precision.py can go (docs/training.md)."""
    assert _defect_seeds() > 0, "torch's bf16 kernel is exact now: drop the exclusion"
    assert not precision.bf16_conv_grad_ok("cpu")


def _padding_only_taps(conv: torch.nn.Conv2d, size: tuple[int, int]) -> torch.Tensor:
    """``(kH, kW)`` bool: the taps that see only padding on an input of ``size``."""
    real = []
    for n, k, s, p in zip(size, conv.kernel_size, conv.stride, conv.padding, strict=True):
        outs = (n + 2 * p - k) // s + 1
        real.append(torch.tensor([any(0 <= s * o - p + t < n for o in range(outs))
                                  for t in range(k)]))
    return ~(real[0][:, None] & real[1][None, :])


def test_the_exclusion_runs_small_inputs_in_fp32_and_keeps_padding_taps_exact():
    torch.manual_seed(0)
    conv = torch.nn.Conv2d(256, 256, 3, 2, 1)
    net = torch.nn.Sequential(conv)
    assert precision.guard_small_convs(net) == 1
    assert type(conv) is precision.SmallInputFp32Conv2d and "weight" in conv.state_dict()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        small = conv(torch.randn(4, 256, 1, 1))
        big = conv(torch.randn(1, 256, 4, 4))
    assert (small.dtype, big.dtype) == (torch.float32, torch.bfloat16)  # big ones stay fast
    small.sum().backward()
    taps = _padding_only_taps(conv, (1, 1))
    assert int(taps.sum()) == 8 and bool((conv.weight.grad[:, :, taps] == 0).all())


@pytest.mark.parametrize("probe_ok", [True, False])
def test_the_start_up_probe_decides_the_exclusion(monkeypatch, probe_ok):
    monkeypatch.setattr(precision, "bf16_conv_grad_ok", lambda device: probe_ok)
    models = {"posenet": PoseNet(3), "depthnet": build_depthnet(ModelConfig())}
    line = precision.apply_fast_path_guard(models, TrainConfig(bf16=True), CPU)
    guarded = [m for x in models.values() for m in x.modules()
               if isinstance(m, precision.SmallInputFp32Conv2d)]
    assert bool(guarded) is not probe_ok
    assert ("passed the start-up probe" in line) is probe_ok
    assert precision.apply_fast_path_guard(models, TrainConfig(bf16=False), CPU) == ""


def test_the_probe_leaves_the_rng_alone():
    precision.bf16_conv_grad_ok.cache_clear()
    torch.manual_seed(3)
    want = torch.rand(3)
    torch.manual_seed(3)
    assert isinstance(precision.bf16_conv_grad_ok("cpu"), bool)
    assert torch.equal(torch.rand(3), want)


def _proj(outputs) -> torch.Tensor:
    """A fixed random linear function of a network's outputs (so the gradient that enters
    the network is exact in both precisions: only the network's own arithmetic differs)."""
    total = torch.zeros(())
    for k, t in enumerate(outputs):
        g = torch.Generator().manual_seed(k)
        total = total + (t.float() * torch.randn(t.shape, generator=g)).mean()
    return total


def _nets(size: int):
    """name -> (model, loss of a fixed random input): every network of the three methods."""
    torch.manual_seed(size)  # the weights
    g = torch.Generator().manual_seed(size)
    pair, seq = torch.rand(1, 6, size, size, generator=g), torch.rand(1, 3, 3, size, size,
                                                                      generator=g)
    return {"depthnet": (build_depthnet(ModelConfig()), lambda m: _proj(m(pair))),
            "posenet": (PoseNet(3), lambda m: _proj([m(seq)])),
            "dispnet": (DispNet(), lambda m: _proj(m(seq[:, 0]))),
            "posexpnet": (PoseExpNet(3, exp=True),
                          lambda m: (lambda masks, vec: _proj([vec, *masks]))(
                              *m(seq[:, 1], seq[:, ::2])))}


@pytest.mark.parametrize("size", [32, 64, 128])
def test_every_network_gradient_under_the_fast_path_is_finite_and_close_to_fp32(size):
    """As fit runs them (the probe, the exclusion where it fails, channels_last); on a CPU
    with the defective kernel this fails without the exclusion (padding-only taps of the
    1-2 px convolutions: garbage instead of exact zeros). Measured on a CPU without native
    bf16: cosine >= 0.995, relative difference <= 0.10 (PoseNet at 128 px; DepthNet <= 0.008);
    the defect gives 1e37, inf or NaN."""
    fast = TrainConfig(bf16=True, channels_last=True)
    for name, (model, loss_of) in _nets(size).items():
        torch.manual_seed(0)
        model.eval()
        loss_of(model).backward()
        g32 = [p.grad.clone() for p in model.parameters()]
        model.zero_grad(set_to_none=True)
        precision.apply_fast_path_guard({name: model}, fast, CPU)
        model.to(memory_format=torch.channels_last)
        seen = {}

        def record(m, inputs, output, seen=seen):
            seen[m] = tuple(inputs[0].shape[-2:])  # returns None: the output is kept

        hooks = [m.register_forward_hook(record)
                 for m in model.modules() if isinstance(m, torch.nn.Conv2d)]
        with precision.autocast(fast, CPU):
            loss = loss_of(model)
        loss.backward()
        for h in hooks:
            h.remove()
        g16 = [p.grad for p in model.parameters()]
        a, b = torch.cat([g.flatten() for g in g32]), torch.cat([g.flatten() for g in g16])
        assert bool(torch.isfinite(b).all()), name
        assert float(F.cosine_similarity(a, b, dim=0)) > 0.98, name
        assert float((a - b).norm() / a.norm()) < 0.2, name
        for conv, shape in seen.items():  # taps that see only padding: exactly 0, as in fp32
            taps = _padding_only_taps(conv, shape)
            if bool(taps.any()):
                assert bool((conv.weight.grad[:, :, taps] == 0).all()), (name, shape)
