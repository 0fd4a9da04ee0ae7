"""Training methods: the :class:`Method` protocol, the registry, and what evaluation gets from
a checkpoint of any method (:class:`EvalModels`).

This module is the only place that knows which methods exist: the loop, ``fit``'s flags, the
data, ``eval``, the study and the checkpoints all go through :func:`get_method`. Adding a
method is one module implementing :class:`Method` plus one line in :data:`METHODS`
(docs/dev/adding-a-method.md). Entries are imported lazily, so a method whose module is
missing only fails when chosen, and nothing here imports a method (nor the config: this
module sits below :mod:`trainer.config`, which asks it for a method's options class).

A method is an object with::

    name: str                      # registry key, saved in configs and checkpoints
    options_class: type            # frozen dataclass of the method's own settings; every field
                                   # becomes a `fit` flag (--field-name), with metadata "help"
                                   # and "choices" (stillbox_gen.core.dataclass_io.option). Optional
                                   # `validate()`; optional LEGACY_VALUES (trainer.config).
    best_metric: str               # validation key, lower is better, decides RUN/best.pt

    build_models(cfg) -> dict[str, nn.Module]
        Fresh models on CPU, by name (the checkpoint's keys; e.g. "depthnet", "posenet").
        Evaluation never reaches into them: it goes through ``eval_models``.
    train_datasets(cfg) -> (train_ds, val_ds)            # cfg.data.root: a folder on disk
    stream_datasets(cfg, spec) -> (train_ds, val_ds)     # cfg.data.root: "stream:..." (spec:
                                                         # trainer.data.streaming.StreamSpec;
                                                         # ConfigError if it cannot stream)
        torch Datasets. A map-style train_ds is drawn with indices from
        trainer.data.pairs.StepSampler (index % len(ds) = item; the whole index seeds the
        augmentation: use numpy.random.default_rng([cfg.train.seed, index])); a stream is an
        IterableDataset (trainer.data.streaming.open_stream). Samples must be
        default-collatable (tensors, NamedTuples, dicts); val_ds is iterated in order.
    training_step(models, batch, cfg) -> (loss: Tensor scalar, logs: dict[str, Tensor | float])
        `batch` is on the device (uint8 images stay uint8: convert with
        trainer.data.pairs.images_to_float). `models` may be DDP-wrapped: call them, don't
        reach into them. Runs under bf16 autocast when cfg.train.bf16: everything after the
        networks (losses, metrics, pose maths) goes through trainer.precision.fp32. Logs are
        scalars, converted to floats only when logged (keep them as tensors: no GPU sync per
        step).
    validation_step(models, batch, cfg) -> dict[str, Tensor (B,)]
        Per-sample values (NaN = not defined for that sample); the loop averages them over the
        validation set (nanmean) and logs them as "val/<key>". Called under torch.no_grad with
        every model in eval() mode and unwrapped. Depth metrics: trainer.metrics.scaled_metrics.
    visualize(models, batch, cfg) -> dict[str, np.ndarray (H, W, 3) uint8]
        TensorBoard images for the first sample of a validation batch ({} for none).
    eval_models(state, cfg, device, frame_shift=None, posenet=False) -> EvalModels
        A checkpoint (trainer.checkpoint.load_checkpoint's dict, its RunConfig) ready for
        evaluation on ``device`` (see :class:`EvalModels`); with ``posenet``, also the
        checkpoint's pose network when it has one (a method whose depth needs its pose
        network for any scale, like SfMLearner's P scale, loads it anyway).
    resolve_config(cfg, say) -> RunConfig                 # optional: data-dependent settings,
                                                          # resolved once by fit (new runs)
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

from ..config import DEFAULT_METHOD, RunConfig
from ..errors import ConfigError

if TYPE_CHECKING:  # annotations only: the registry loads no torch until a method is asked for
    import numpy as np
    import torch
    import torch.nn as nn


METHODS: dict[str, str] = {
    "supervised": "trainer.methods.supervised:SupervisedMethod",
    "unsupervised": "trainer.methods.unsupervised:UnsupervisedMethod",
    "sfmlearner": "trainer.methods.sfmlearner:SfMLearnerMethod",
}
assert DEFAULT_METHOD in METHODS  # the config's default names a registered method


#: How an evaluation window's depth is predicted (``EvalModels.predict``'s ``mode``):
#: ``unstabilized`` DepthNet(I_r, I_t); ``gt_stabilized`` DepthNet(I_r warped by the GT rotation
#: K R_r_t K^-1, I_t); ``posenet_stabilized`` the same with the pose network's rotation;
#: ``single_frame`` a monocular network's depth of I_t alone (SfMLearner), scaled by its pose
#: network's |t_r_t| (the "P" scale) or by the GT median.
MODES = ("unstabilized", "gt_stabilized", "posenet_stabilized", "single_frame")


class DepthPrediction(NamedTuple):
    """What a checkpoint predicts for the target of a batch of windows (``SequenceBatch``)
    with a given reference.

    depth: ``(B, H, W) float32`` at image size, in the network's output units.
    output_displacement: what those units correspond to, for
        :func:`trainer.metrics.scaled_metrics` (metric depth = depth · d / output_displacement
        with d the real displacement between the reference and the target): a float (DepthNet:
        D0, the nominal displacement), or ``(B,)`` (a monocular network: its pose network's
        ``|t_r_t|``, "true over predicted displacement").
    T_pred: ``(B, N, 4, 4) float32`` the pose network's ``T_i_t`` (target-frame points into
        frame i; translation scale unknown), or None when this mode runs no pose network.
    others: ``(B, N-1) int64`` window positions ``i != t`` (with ``T_pred``), or None.
    """

    depth: torch.Tensor
    output_displacement: float | torch.Tensor
    T_pred: torch.Tensor | None = None
    others: torch.Tensor | None = None


@dataclass
class EvalModels:
    """A checkpoint of any method, ready for evaluation (models in eval mode on the device).

    Windows (the study, ``study compare``, the pose table of ``eval``): ``predict(batch, ref,
    mode) -> DepthPrediction`` for a :class:`trainer.data.sequences.SequenceBatch` on the
    device, ``ref (B,) int64`` window positions and a ``mode`` of :data:`MODES` among
    ``modes`` (the first is the method's own way; ``pose_modes`` are those that run the pose
    network and return its ``T_pred``). It needs windows of ``frames`` frames ``gap`` apart,
    target = the middle frame, resized to ``image_size`` ``(H, W)`` (None = as stored), unless
    ``any_window`` (it reads only the target and the reference frames: any window will do).

    Pairs (``eval``'s pair table, ``infer``): ``pair(x (B, 6, H, W) float [0, 1]) -> (B, H, W)``
    the depth of the second frame for the nominal displacement D0 (DepthNet's ``predict``), and
    ``stabilize``: whether the first frame is warped by the GT rotation in training (what
    ``eval --stabilize auto`` does). None for a method without a pair network (SfMLearner):
    ``eval`` and ``infer`` then use ``predict`` on windows."""

    cfg: RunConfig
    predict: Callable[..., DepthPrediction]
    modes: tuple[str, ...]
    frames: int
    gap: int
    image_size: tuple[int, int] | None = None
    any_window: bool = False
    pose_modes: tuple[str, ...] = ()
    pair: Callable[[torch.Tensor], torch.Tensor] | None = None
    stabilize: bool = False


class Method(Protocol):
    name: str
    options_class: type
    best_metric: str

    def build_models(self, cfg: RunConfig) -> dict[str, nn.Module]: ...

    def train_datasets(self, cfg: RunConfig) -> tuple[Any, Any]: ...

    def stream_datasets(self, cfg: RunConfig, spec: Any) -> tuple[Any, Any]: ...

    def training_step(self, models: dict[str, nn.Module], batch: Any,
                      cfg: RunConfig) -> tuple[torch.Tensor, dict[str, Any]]: ...

    def validation_step(self, models: dict[str, nn.Module], batch: Any,
                        cfg: RunConfig) -> dict[str, torch.Tensor]: ...

    def visualize(self, models: dict[str, nn.Module], batch: Any,
                  cfg: RunConfig) -> dict[str, np.ndarray]: ...

    def eval_models(self, state: dict[str, Any], cfg: RunConfig, device: torch.device,
                    frame_shift: int | None = None, posenet: bool = False) -> EvalModels: ...


def method_class(name: str) -> type:
    """The class registered as ``name`` (ConfigError with one line if unknown or if its
    module cannot be imported)."""
    if name not in METHODS:
        raise ConfigError(f"unknown method {name!r}: choose from {', '.join(METHODS)}")
    mod_name, _, cls_name = METHODS[name].partition(":")
    try:
        return getattr(importlib.import_module(mod_name), cls_name)
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"method {name!r} is not available ({type(e).__name__}: {e})") from None


def get_method(name: str) -> Method:
    """A fresh instance of the registered method ``name`` (see :func:`method_class`)."""
    return method_class(name)()


def options_class(name: str) -> type:
    """The options dataclass of method ``name`` (see :func:`method_class`)."""
    return method_class(name).options_class


def run_config(method: str = DEFAULT_METHOD, options: Any = None, **sections: Any) -> RunConfig:
    """A :class:`trainer.config.RunConfig` of ``method`` (ConfigError if unknown): ``options``
    None = the method's defaults, else an instance of its ``options_class``; ``sections``:
    ``data``, ``model``, ``optim``, ``train``, ``init`` as RunConfig takes them."""
    cls = options_class(method)
    if options is None:
        options = cls()
    elif not isinstance(options, cls):
        raise ConfigError(f"options of method {method!r} must be {cls.__name__}, got "
                          f"{type(options).__name__}")
    return RunConfig(method=method, options=options, **sections)


def config_from_dict(data: Any) -> RunConfig:
    """A saved run config (``RUN/config.json``, a checkpoint's ``config``), validated, its
    options read with its method's options class (ConfigError with one line on bad input)."""
    if not isinstance(data, dict):
        raise ConfigError(f"a run config must be a JSON object, got {type(data).__name__}")
    method = data.get("method", DEFAULT_METHOD)
    if not isinstance(method, str):
        raise ConfigError("run config: method and init must be strings")
    return RunConfig.from_dict(data, options_class(method))
