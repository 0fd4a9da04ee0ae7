"""Typed trainer configuration: frozen dataclasses, JSON (de)serialisation.

A run's whole configuration is one :class:`RunConfig`, saved as ``RUN/config.json`` and inside
every checkpoint (``fit --config RUN/config.json`` repeats a run). Each leaf dataclass field
becomes one ``fit`` flag (``--field-name``, :mod:`trainer.fit_args`), so a method adds its own
flags just by declaring an options dataclass (see :mod:`trainer.methods`). Field metadata may
carry ``help`` and ``choices`` (:func:`stillbox_gen.core.dataclass_io.option`). Units are SI
(metres, seconds, radians).

``options`` is the chosen method's options dataclass. This module knows no method: the method
registry builds run configs (:func:`trainer.methods.run_config` fills a method's default
options, :func:`trainer.methods.config_from_dict` reads a saved config with its method's
options class, defaults where a file has none: ``null``, or a run saved before the field
existed, :func:`_with_legacy`), so building or reading a config loads no method module and no
torch until a method is asked for. A config whose options were never resolved fails
:meth:`RunConfig.validate` with one line.

One validation pass, whatever the source (``RUN/config.json``, a checkpoint, flags):
:meth:`RunConfig.validate` checks every field's type (an ``int`` field holds an int, a
``float`` field a finite number, a ``bool`` a bool, never a bool taken as a number; tuples
element-wise), then the ranges. JSON values are coerced strictly by the engine the generator
uses too (:mod:`stillbox_gen.core.dataclass_io`: a section must be an object; ``"yes"`` is no
boolean for an int field, ``2.5`` no int).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from stillbox_gen.core.coerce import short
from stillbox_gen.core.dataclass_io import check_types, from_dict, option, to_dict

from .errors import ConfigError
from .schedule import SCHEDULES

__all__ = ["DEFAULT_METHOD", "NOMINAL_DISPLACEMENT", "ConfigError", "DataConfig", "ModelConfig",
           "OptimConfig", "RunConfig", "TrainConfig"]

#: What a run config without a ``method`` key, and ``fit`` without ``--method``, train (the
#: registry, :data:`trainer.methods.METHODS`, lists the methods and checks this is one).
DEFAULT_METHOD = "supervised"

#: DepthNet's nominal displacement between its two input frames, metres (docs/conventions.md).
NOMINAL_DISPLACEMENT = 0.3


#: What a saved ``train`` section that lacks these keys meant: the defaults before ``auto``.
LEGACY_TRAIN = {"bf16": False, "channels_last": False}


def _train_with_legacy(saved: Any) -> Any:
    """A saved ``train`` section completed with :data:`LEGACY_TRAIN` (so a config file that
    predates the fast-path default keeps its fp32 meaning); anything but a dict is passed on
    for the one-line type error."""
    if not isinstance(saved, dict):
        return saved
    return {**LEGACY_TRAIN, **saved}


def _data_auto(saved: Any) -> Any:
    """A saved ``data`` section whose ``workers`` is the word ``"auto"`` -> null (= auto)."""
    if isinstance(saved, dict) and saved.get("workers") == "auto":
        return {**saved, "workers": None}
    return saved


def _with_legacy(opts_cls, saved: dict[str, Any] | None) -> dict[str, Any]:
    """A saved options dict completed with ``opts_cls.LEGACY_VALUES``: the values that runs
    saved before a field existed actually used (so ``--resume`` / ``eval`` of an old run
    does not silently pick up a newer default), then passed through ``opts_cls.upgrade_saved``
    when it has one (values whose type changed, e.g. the supervised ``stabilize`` that was a
    boolean and is now ``auto|on|off``: ``true`` -> ``"on"``)."""
    if not saved:
        return {}
    legacy = getattr(opts_cls, "LEGACY_VALUES", {})
    out = {**{k: v for k, v in legacy.items() if k not in saved}, **saved}
    upgrade = getattr(opts_cls, "upgrade_saved", None)
    return upgrade(out) if upgrade is not None else out


@dataclass(frozen=True)
class DataConfig:
    """Where the frames come from and how depth targets are normalised."""

    root: str = option("", "resolution root folder (with train.txt/val.txt/test.txt)")
    train_split: str = option("train", "split list used for training", ("train", "val", "test"))
    val_split: str = option("val", "split list used for validation", ("train", "val", "test"))
    frame_shift: int = option(3, "nominal frame gap; training gaps are drawn in 0..2*shift")
    max_depth: float = option(100.0, "targets are clipped to [0, max_depth] (nominal metres)")
    nominal_displacement: float = option(NOMINAL_DISPLACEMENT, "D0, metres between the two inputs")
    # None = auto, resolved once when a run starts (trainer.feed: a calibration for a stream,
    # 2 for a folder) and saved in RUN/config.json as an integer, so that --resume and
    # --config keep a stream's batch order (it depends on the worker count).
    workers: int | None = option(None, "DataLoader worker processes: auto (unset; a stream "
                                       "measures what keeps the trainer fed, a folder uses "
                                       "2) or N (0 = load in the main process)")
    val_max_pairs: int = option(0, "cap on validation pairs per validation pass (0 = all)")


#: DepthNet's head activations (trainer.models.depthnet says what each does).
DEPTH_ACTIVATIONS = ("elu", "exp")


@dataclass(frozen=True)
class ModelConfig:
    """DepthNet hyper-parameters (docs/training.md, "Model")."""

    batch_norm: bool = option(True, "BatchNorm after every conv (needs batch >= 2 at 64 px)")
    input_std: float = option(0.2, "input normalisation (x - 0.5) / std, x in [0, 1]; "
                                   "2018 code: 0.5")
    head_init_depth: float = option(10.0, "start the prediction heads at this depth (nominal m, "
                                          "small weights); 0 = the 2017 He init everywhere")
    depth_activation: str = option("elu", "prediction heads' activation: elu = ELU + 1 (the "
                                   "2017 code), exp = each head a log depth "
                                   "(docs/speedrun.md)", DEPTH_ACTIVATIONS)
    # Why: BatchNorm's batch statistics depend on what a batch holds. A supervised DepthNet saw
    # mixed frame gaps (0..6); batches of the unsupervised method (or of footage) differ, and in
    # train mode the same weights then output ~5x deeper maps (docs/unsupervised.md).
    freeze_bn: bool = option(False, "keep DepthNet's BatchNorm on its running statistics while "
                                    "training (fine-tuning with --init on other data)")


@dataclass(frozen=True)
class OptimConfig:
    optimizer: str = option("adam", "optimiser (adamw: Adam with decoupled weight decay; "
                            "lion; muon: Muon on conv weights, AdamW on the rest; "
                            "trainer.optimizers)", ("adam", "adamw", "sgd", "lion", "muon"))
    lr: float = option(2e-4, "peak learning rate")
    momentum: float = option(0.9, "SGD and Muon momentum")
    dampening: float = option(0.0, "SGD dampening (the 2017 DepthNet code: 0.9)")
    nesterov: bool = option(False, "SGD with Nesterov momentum (needs dampening 0)")
    betas: tuple[float, float] = option((0.9, 0.999), "Adam / AdamW betas (Lion: its two "
                                                   "betas, e.g. 0.9 0.99; Muon: its AdamW part's)")
    weight_decay: float = option(0.0, "weight decay (L2 for adam / sgd, decoupled for "
                                       "adamw, lion, muon)")
    schedule: str = option("constant", "LR schedule after warm-up, fitted to --max-steps or "
                           "--time-budget (trainer.schedule)", SCHEDULES)
    warmup_steps: int = option(0, "linear LR warm-up steps")
    step_size: int = option(10000, "step schedule: multiply LR by gamma every step_size steps")
    gamma: float = option(0.5, "step schedule factor")
    grad_clip: float = option(0.0, "clip the global gradient norm (0 = off)")
    # Why an option (docs/speedrun.md): validation, best.pt and eval then see the averaged weights.
    ema_decay: float = option(0.0, "weight EMA decay (e.g. 0.99; 0 = off): validation, "
                                   "checkpoints, eval and infer use the averaged weights")
    # Fine-tuning a pretrained checkpoint (--init) on other data: trainer.finetune
    depthnet_lr_scale: float = option(1.0, "DepthNet's learning rate = lr x this (< 1 keeps a "
                                           "pretrained DepthNet near its start)")
    warmup_posenet: int = option(0, "first N steps train every model but DepthNet, which stays "
                                    "frozen in eval mode (the pose net adapts to new footage "
                                    "before it may move a pretrained depth)")


@dataclass(frozen=True)
class TrainConfig:
    max_steps: int = option(1000, "optimiser steps in total (a resumed run continues to this)")
    # Why: a run trained in chunks (--resume with a rising --max-steps: the transfer study's
    # curves, checkpoints scored along the way) would otherwise restart a decaying schedule
    # at every chunk and end each chunk at LR 0.
    schedule_steps: int = option(0, "the LR schedule's length in steps (0 = --max-steps); "
                                    "set it to the total when training in --resume chunks")
    time_budget_min: float = option(0.0, "stop after this many minutes of training (0 = "
                                         "none), the LR schedule fitted to it; --max-steps "
                                         "still caps the steps")
    batch_size: int = option(32, "samples per step and per process")
    seed: int = option(0, "seed of weights init and of the data stream")
    device: str = option("auto", "auto (CUDA when present), cpu, cuda, cuda:N")
    # The fast path where it is faster: None = auto, decided per device AND method when the
    # run starts (trainer.precision.FAST_PATH_POLICY, from measured step speeds) and recorded
    # in RUN/config.json. The learning check scored bf16 + channels_last level with fp32
    # (docs/training.md). `fit --fp32` (= --no-bf16 --no-channels-last) forces fp32. A saved
    # config without these keys (written before "auto" existed) keeps fp32: LEGACY_TRAIN.
    bf16: bool | None = option(None, "bf16 autocast for the networks; losses and pose maths "
                                     "stay fp32 (unset = auto: the device and method decide, "
                                     "docs/training.md)")
    channels_last: bool | None = option(None, "channels_last memory format (unset = auto, "
                                              "as --bf16)")
    threads: int = option(0, "torch threads per process (0 = default; 1 per rank under CPU DDP)")
    log_every: int = option(20, "steps between scalar logs")
    val_every: int = option(500, "steps between validations (and best.pt updates)")
    ckpt_every: int = option(250, "steps between last.pt saves")
    image_every: int = option(500, "steps between TensorBoard image logs (0 = never)")
    progress_every: float = option(30.0, "seconds between plain progress lines on stdout when it "
                                         "is not a terminal (nohup, a scheduler, > log)")


@dataclass(frozen=True)
class RunConfig:
    """Everything a run needs. ``options``: the method's own frozen dataclass; build with
    :func:`trainer.methods.run_config` (which fills its defaults), see the module docstring."""

    method: str = DEFAULT_METHOD
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    options: Any = None
    init: str | None = None  # checkpoint whose weights initialise the models (--init)
    # The named recipe applied (trainer.recipes; "" = none: a config built field by field, or
    # saved before recipes existed). A label: every value it set is in the sections too.
    recipe: str = ""

    SECTIONS = ("data", "model", "optim", "train")

    def to_dict(self) -> dict[str, Any]:
        d = {"method": self.method, "init": self.init, "recipe": self.recipe}
        for s in self.SECTIONS:
            d[s] = to_dict(getattr(self, s))
        d["options"] = to_dict(self.options)
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n"

    @staticmethod
    def from_dict(data: dict[str, Any], opts_cls: type) -> RunConfig:
        """The config in ``data`` (a run's ``config.json``) with its method's options read as
        ``opts_cls``; :func:`trainer.methods.config_from_dict` picks that class."""
        if not isinstance(data, dict):
            raise ConfigError(f"a run config must be a JSON object, got {type(data).__name__}")
        method = data.get("method", DEFAULT_METHOD)
        if not isinstance(method, str) or not isinstance(data.get("init"), (str, type(None))):
            raise ConfigError("run config: method and init must be strings")
        if not isinstance(data.get("recipe", ""), str):
            raise ConfigError(f"run config: recipe must be a string, got "
                              f"{short(data.get('recipe'))}")
        opts = data.get("options")
        if not isinstance(opts, (dict, type(None))):
            raise ConfigError(f"run config: options must be a JSON object, got {short(opts)}")
        data = {**data, "train": _train_with_legacy(data.get("train", {})),
                "data": _data_auto(data.get("data", {}))}
        sections = {s: from_dict(cls, data.get(s, {}), ConfigError, f"{s}.")
                    for s, cls in zip(RunConfig.SECTIONS, (DataConfig, ModelConfig,
                                                           OptimConfig, TrainConfig),
                                      strict=True)}
        return RunConfig(
            method=method, init=data.get("init"), recipe=data.get("recipe", ""), **sections,
            options=from_dict(opts_cls, _with_legacy(opts_cls, opts), ConfigError, "options."),
        ).validate()

    def replace(self, **sections: Any) -> RunConfig:
        return dataclasses.replace(self, **sections)

    def validate(self) -> RunConfig:
        if self.options is None:
            raise ConfigError(f"run config of method {self.method!r}: options unresolved (build "
                              "it with trainer.methods.run_config or config_from_dict)")
        for name in self.SECTIONS:
            check_types(getattr(self, name), name, ConfigError)
        check_types(self.options, "options", ConfigError)
        d, t, o = self.data, self.train, self.optim
        _check(d.frame_shift >= 1, "data.frame_shift", d.frame_shift, "must be >= 1")
        _check(d.max_depth > 0, "data.max_depth", d.max_depth, "must be > 0")
        _check(d.nominal_displacement > 0, "data.nominal_displacement", d.nominal_displacement,
               "must be > 0")
        _check(d.workers is None or d.workers >= 0, "data.workers", d.workers,
               "must be >= 0 (or null = auto)")
        _check(self.model.input_std > 0, "model.input_std", self.model.input_std, "must be > 0")
        _check(o.lr > 0, "optim.lr", o.lr, "must be > 0")
        _check(o.weight_decay >= 0, "optim.weight_decay", o.weight_decay, "must be >= 0")
        _check(0 <= o.ema_decay < 1, "optim.ema_decay", o.ema_decay, "must be in [0, 1)")
        _check(0 <= o.dampening < 1, "optim.dampening", o.dampening, "must be in [0, 1)")
        _check(not (o.nesterov and o.dampening), "optim.nesterov", o.nesterov,
               "needs dampening 0")
        _check(t.time_budget_min >= 0, "train.time_budget_min", t.time_budget_min,
               "must be >= 0")
        _check(o.depthnet_lr_scale >= 0, "optim.depthnet_lr_scale", o.depthnet_lr_scale,
               "must be >= 0")
        _check(o.warmup_posenet >= 0, "optim.warmup_posenet", o.warmup_posenet, "must be >= 0")
        _check(t.max_steps >= 0, "train.max_steps", t.max_steps, "must be >= 0")
        _check(t.schedule_steps >= 0, "train.schedule_steps", t.schedule_steps, "must be >= 0")
        _check(t.batch_size >= 1, "train.batch_size", t.batch_size, "must be >= 1")
        for k in ("log_every", "val_every", "ckpt_every"):
            _check(getattr(t, k) >= 1, f"train.{k}", getattr(t, k), "must be >= 1")
        _check(t.progress_every >= 0, "train.progress_every", t.progress_every, "must be >= 0")
        if hasattr(self.options, "validate"):
            self.options.validate()
        if hasattr(self.options, "validate_with"):  # rules that read other sections too
            self.options.validate_with(self)
        return self


def _check(ok: bool, key: str, value: Any, why: str) -> None:
    if not ok:
        raise ConfigError(f"{key}={value!r} {why}")
