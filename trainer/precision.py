"""Precision: the one fp32 pattern, the fast path's policy, and the guard against a torch defect.

**fp32 where it matters** (:func:`fp32`). Under bf16 autocast (the "fast path": bf16 autocast
+ channels_last, ``fit --bf16 --channels-last``) only the networks run in bf16. Losses,
metrics, pose maths and anything reduced or inverted run in float32 whatever the autocast
state: pixel coordinates in bf16 are off by up to a quarter pixel at 64 px, a bf16 sum of 4096
pixels loses 8 bits, and some ops (``torch.linalg.cross``) refuse a bf16/fp32 mix outright.
Every method uses this one pattern: ``@fp32`` on a function (autocast off inside, bf16/fp16
tensor arguments cast to float32) or ``with fp32():`` around a block.

**The policy** (:data:`FAST_PATH_POLICY`, :func:`decide_fast_path`). ``--bf16`` /
``--channels-last`` left unset ("auto") are decided when a run starts, per device kind AND
method, from measured step speeds (docs/training.md, one thread, interleaved):

================  ==========  ============  ==========  =========================================
device            supervised  unsupervised  sfmlearner  fast path / fp32, measured
================  ==========  ============  ==========  =========================================
CUDA with bf16    on          on            on          not yet (bench/gpu_run.sh measures it)
CPU, native bf16  on          off           off         supervised 1.31x (64 px), 2.03x (128 px);
                                                        unsupervised 0.9-1.1x; sfmlearner: not
CPU, emulated     off         off           off         0.10-0.29x (AVX2), 0.53x (AVX-512F)
================  ==========  ============  ==========  =========================================

"native bf16" = ``avx512_bf16`` or ``amx_bf16`` in /proc/cpuinfo. A method the table does not
name, or a device kind it has no figure for, gets fp32 (no gain measured, no risk taken).
``STILLBOX_FAST_PATH=on|off`` replaces the table's answer (what "auto" becomes; explicit flags
still win): the test suite sets it, so it does not depend on the machine it runs on. The
decision is recorded in ``RUN/config.json`` and printed by ``fit``.

**The torch defect** (:func:`bf16_conv_grad_ok`, :func:`guard_small_convs`). torch 2.13.0's
CPU bf16 weight gradient of a convolution whose input is smaller than its kernel (DepthNet's
``conv6`` and PoseNet's ``encoder.5/.6`` at 32 px, PoseNet's ``encoder.6`` at 64 px) returns
garbage on the taps that see only padding (exactly 0 in fp32; observed up to 1e37, inf or NaN:
Adam then writes NaN into the weights). Reproduction: ``Conv2d(256, 256, 3, 2, 1)`` on a
``(4, 256, 1, 1)`` input, one backward under ``torch.autocast("cpu", dtype=torch.bfloat16)``:
wrong in 8 of 10 seeds on a CPU with ``avx512_bf16``, exact in 10 of 10 without it (torch takes
other kernels there). So whenever a run uses bf16, a start-up probe runs that reproduction on
the run's device (a few ms); where the kernel is wrong, every convolution whose input is
smaller than its kernel runs in fp32. Only such a convolution has taps that see only padding
(stride <= 2, padding < kernel, as in every network here), and they are the cheapest layers of
a network (1-2 px inputs), so the exclusion costs nothing measurable.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
from functools import lru_cache

import torch
import torch.nn as nn
import torch.nn.functional as F

from .errors import ConfigError

#: Environment variable that decides what "auto" means: on, off or auto (the policy table).
FAST_PATH_ENV = "STILLBOX_FAST_PATH"
_HALF = (torch.bfloat16, torch.float16)
_AUTOCAST_DEVICES = ("cpu", "cuda")

# ----------------------------------------------------------------------------- fp32 pattern


@contextlib.contextmanager
def _autocast_off():
    """Autocast off for every device type where it is on (a no-op where it is off)."""
    with contextlib.ExitStack() as stack:
        for dt in _AUTOCAST_DEVICES:
            if torch.is_autocast_enabled(dt):
                stack.enter_context(torch.autocast(dt, enabled=False))
        yield


def to_fp32(x):
    """``x`` with every bf16 / fp16 tensor cast to float32 (tensors, lists, tuples and
    NamedTuples, recursively); float64 and integer tensors and anything else unchanged."""
    if isinstance(x, torch.Tensor):
        return x.float() if x.dtype in _HALF else x
    if isinstance(x, tuple) and hasattr(x, "_fields"):  # a NamedTuple (a batch, Forward)
        return type(x)._make(to_fp32(v) for v in x)
    if isinstance(x, (list, tuple)):
        return type(x)(to_fp32(v) for v in x)
    return x


def fp32(fn=None):
    """The one fp32 pattern (module docstring). ``@fp32`` on a function: it runs with
    autocast off and its bf16/fp16 tensor arguments cast to float32 (so its results are
    float32 whatever the caller's autocast state). ``with fp32():`` around a block: autocast
    off inside (cast the block's half-precision inputs with :func:`to_fp32`)."""
    if fn is None:
        return _autocast_off()

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with _autocast_off():
            return fn(*to_fp32(args), **{k: to_fp32(v) for k, v in kwargs.items()})

    wrapper.fp32 = True  # the audit mark (tests/trainer/test_precision.py)
    return wrapper


# ----------------------------------------------------------------------------- the policy

#: What "auto" decides, per device kind and method (module docstring; docs/training.md).
FAST_PATH_POLICY: dict[str, dict[str, bool]] = {
    "cuda_bf16": {"supervised": True, "unsupervised": True, "sfmlearner": True},
    "cpu_native_bf16": {"supervised": True, "unsupervised": False, "sfmlearner": False},
    "cpu": {"supervised": False, "unsupervised": False, "sfmlearner": False},
    "cuda": {},  # a GPU without bf16 (before Ampere): fp32
}
_WHY = {
    "cuda_bf16": "a CUDA GPU with bf16",
    "cpu_native_bf16": "a CPU with native bf16",
    "cpu": "a CPU without native bf16, where bf16 is emulated: 0.1-0.5x",
    "cuda": "a CUDA GPU without bf16",
}


@lru_cache(maxsize=1)
def cpu_flags() -> frozenset[str]:
    """The ``flags`` of /proc/cpuinfo (empty where unreadable)."""
    try:
        with open("/proc/cpuinfo") as f:
            return frozenset(next((ln for ln in f if ln.startswith("flags")), "").split()[2:])
    except OSError:
        return frozenset()


def cpu_has_native_bf16() -> bool:
    """Whether this CPU computes bf16 natively (``avx512_bf16`` or ``amx_bf16``)."""
    flags = cpu_flags()
    return "avx512_bf16" in flags or "amx_bf16" in flags


def device_kind(device: torch.device) -> str:
    """The :data:`FAST_PATH_POLICY` row of ``device``."""
    if device.type == "cuda":
        return "cuda_bf16" if torch.cuda.is_bf16_supported() else "cuda"
    if device.type == "cpu":
        return "cpu_native_bf16" if cpu_has_native_bf16() else "cpu"
    return device.type  # mps, xpu, ...: not in the table, so fp32


def fast_path_env() -> str:
    """``STILLBOX_FAST_PATH``: ``on``, ``off`` or ``auto`` (unset or empty = auto);
    ConfigError (one line) for anything else."""
    v = os.environ.get(FAST_PATH_ENV, "").strip().lower() or "auto"
    if v not in ("on", "off", "auto"):
        raise ConfigError(f"{FAST_PATH_ENV}={os.environ[FAST_PATH_ENV]!r}: choose on, off or auto")
    return v


def decide_fast_path(device: torch.device, method: str) -> tuple[bool, str]:
    """``(on, why)``: what "auto" means for ``method`` on ``device`` (module docstring)."""
    env = fast_path_env()
    if env != "auto":
        return env == "on", f"{FAST_PATH_ENV}={env}"
    kind = device_kind(device)
    on = FAST_PATH_POLICY.get(kind, {}).get(method, False)
    return on, f"auto for {method} on {_WHY.get(kind, device.type)}"


def resolve_fast_path(train, device: torch.device, method: str):
    """``(train, why)``: ``train`` (a TrainConfig) with ``bf16`` / ``channels_last`` left at
    None (auto) replaced by :func:`decide_fast_path`; explicit values are kept (``why`` then
    says so)."""
    unset = [k for k in ("bf16", "channels_last") if getattr(train, k) is None]
    if not unset:
        return train, "as given"
    on, why = decide_fast_path(device, method)
    return dataclasses.replace(train, **{k: on for k in unset}), why


def autocast(train, device: torch.device):
    """The context a training step's forward and loss run in: bf16 autocast on ``device``
    when ``train.bf16``, else nothing."""
    if train.bf16:
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def describe(train, why: str) -> str:
    """The precision line of a run's first lines: what ``train`` uses, ``why`` (from
    :func:`resolve_fast_path`) and how to choose otherwise."""
    what = "bf16 autocast, losses and pose maths in fp32" if train.bf16 else "fp32"
    if train.channels_last:
        what += ", channels_last"
    other = "--fp32 for fp32" if train.bf16 or train.channels_last else \
        "--bf16 --channels-last for the fast path"
    return f"precision: {what} ({why}; {other})"


# ----------------------------------------------------------------------------- the defect

#: Seeds of the start-up probe: one seed shows the defect 8 times in 10, four miss it < 0.2 %.
PROBE_SEEDS = 4


@lru_cache(maxsize=8)
def bf16_conv_grad_ok(device: str) -> bool:
    """Whether the bf16 weight gradient of a stride-2 3x3 convolution on a 1x1 input is exact
    on ``device`` (a torch device name): the module docstring's reproduction, on fixed random
    data drawn from a private generator (the run's RNG is untouched), :data:`PROBE_SEEDS`
    times. Exact = the 8 taps that see only padding are exactly 0, the centre tap finite."""
    dev = torch.device(device)
    for seed in range(PROBE_SEEDS):
        g = torch.Generator().manual_seed(seed)
        w = (torch.randn(256, 256, 3, 3, generator=g) * 0.02).to(dev).requires_grad_()
        x = torch.randn(4, 256, 1, 1, generator=g).to(dev)
        with torch.autocast(dev.type, dtype=torch.bfloat16):
            y = F.conv2d(x, w, stride=2, padding=1)
        y.float().sum().backward()
        grad = w.grad.float()
        pad_only = grad.clone()
        pad_only[:, :, 1, 1] = 0
        if not (bool(torch.isfinite(grad).all()) and bool((pad_only == 0).all())):
            return False
    return True


class _Fp32WhenSmall:
    """Mixin of :class:`SmallInputFp32Conv2d` / ``...ConvTranspose2d``: under autocast, an
    input smaller than the kernel (either side) goes through in float32."""

    def forward(self, x, *args, **kwargs):
        if torch.is_autocast_enabled(x.device.type) and (
                x.shape[-2] < self.kernel_size[0] or x.shape[-1] < self.kernel_size[1]):
            with fp32():
                return super().forward(x.float(), *args, **kwargs)
        return super().forward(x, *args, **kwargs)


class SmallInputFp32Conv2d(_Fp32WhenSmall, nn.Conv2d):
    """``nn.Conv2d`` that runs in float32 on inputs smaller than its kernel (same weights)."""


class SmallInputFp32ConvTranspose2d(_Fp32WhenSmall, nn.ConvTranspose2d):
    """``nn.ConvTranspose2d`` that does the same (its cropped taps are the padding-only ones)."""


_GUARDED = {nn.Conv2d: SmallInputFp32Conv2d, nn.ConvTranspose2d: SmallInputFp32ConvTranspose2d}


def guard_small_convs(model: nn.Module) -> int:
    """Make every plain ``Conv2d`` / ``ConvTranspose2d`` of ``model`` run in float32 on inputs
    smaller than its kernel (the class is swapped in place: weights, state dict, deepcopy and
    DDP are unchanged). Returns how many were swapped."""
    n = 0
    for m in model.modules():
        cls = _GUARDED.get(type(m))
        if cls is not None:
            m.__class__ = cls
            n += 1
    return n


def apply_fast_path_guard(models: dict[str, nn.Module], train, device: torch.device) -> str:
    """Before a run that uses bf16 (``train.bf16``): the probe, and where the kernel is wrong
    :func:`guard_small_convs` on every model. Returns the line to print ("" for fp32)."""
    if not train.bf16:
        return ""
    if bf16_conv_grad_ok(str(device)):
        return f"torch's bf16 convolution gradients passed the start-up probe on {device}"
    n = sum(guard_small_convs(m) for m in models.values())
    return (f"torch's bf16 convolution weight gradient is wrong on {device} (start-up probe): "
            f"the convolutions whose input is smaller than their kernel run in fp32 ({n} "
            "guarded)")
