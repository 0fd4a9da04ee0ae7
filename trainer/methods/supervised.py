"""The supervised method (Pinard et al. 2017, "End-to-end depth from motion with stabilized
monocular videos"): DepthNet regressing the depth of the second frame for the nominal
displacement D0, from frame pairs with a random gap (docs/training.md, "Data").

Models: ``{"depthnet": DepthNet}``. Batches: :class:`trainer.data.pairs.PairBatch`. Plugs into
:mod:`trainer.methods` as ``"supervised"``; options are :class:`SupervisedOptions` (one
``fit`` flag each).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn as nn

from stillbox_gen.core.dataclass_io import option

from ..checkpoint import load_models
from ..config import ConfigError, RunConfig
from ..data.pairs import EvalPairs, PairBatch, TrainPairs, chw_to_hwc, load_sequences, pair_input
from ..data.streaming import PairChunk, open_stream
from ..metrics import JOINT_DEPTH_SCORE, scaled_metrics
from ..models import build_depthnet
from . import EvalModels
from .depthnet_eval import DEPTHNET_MODES, depthnet_predictor
from .losses import LOSS_WEIGHTS_2017, SUPERVISED_LOSSES, supervised_loss

STABILIZE = ("auto", "on", "off")


@dataclass(frozen=True)
class SupervisedOptions:
    # Runs saved before --loss existed trained with the 2017 L1.
    LEGACY_VALUES: ClassVar[dict[str, Any]] = {"loss": "l1"}

    loss: str = option("log_l1", "log_l1: L1 on log depth (weights pixels by relative error; "
                       "better on every metric in docs/training.md); log_l1_si: the same plus a "
                       "scale-invariant term (docs/speedrun.md); l1: the 2017 recipe, L1 in "
                       "metres", choices=SUPERVISED_LOSSES)
    loss_weights: tuple[float, ...] = option(LOSS_WEIGHTS_2017,
                                             "multi-scale loss weights, 1/4..1/64")
    swap: bool = option(True, "randomly swap the order of the two frames")
    flips: bool = option(True, "random horizontal / vertical flips")
    min_gap: int = option(0, "smallest frame gap of a training pair; 0 = the 2017 draw (gap "
                          "0..max, shortened at a scene's end, gap-0 pairs included), >= 1 = "
                          "exact gaps min..max (docs/speedrun.md)")
    max_gap: int = option(0, "largest frame gap of a training pair (0 = 2 x frame_shift, the "
                          "2017 range)")
    # Why "auto" (docs/training.md): the 2017 DepthNet takes stabilised pairs; on the tiny preset
    # (rotation up to 0.5 rad/s) 1500 supervised steps scored 1.09x the constant's Abs Rel
    # unstabilised and 0.95x stabilised. fit resolves "auto" once, from the training data,
    # and saves "on" or "off" (resolve_stabilize), so eval and --resume read what was used.
    stabilize: str = option(
        "auto", "warp the first frame by the GT rotation: auto = on when the training data "
        "has rotation (fit says which, once), on (also bare --stabilize), off (= "
        "--no-stabilize: the raw pairs)", STABILIZE, const="on", negative="off")

    def __post_init__(self):  # the boolean of runs saved before "auto" (and of Python callers)
        if isinstance(self.stabilize, bool):
            object.__setattr__(self, "stabilize", "on" if self.stabilize else "off")

    @staticmethod
    def upgrade_saved(saved: dict[str, Any]) -> dict[str, Any]:
        """Saved options -> current ones: ``stabilize`` true/false (before ``auto``) means
        "on"/"off" (trainer.config._with_legacy)."""
        if isinstance(saved.get("stabilize"), bool):
            return {**saved, "stabilize": "on" if saved["stabilize"] else "off"}
        return saved

    @property
    def stabilized(self) -> bool:
        """Whether DepthNet's pairs are GT-stabilised. An unresolved "auto" (a config that
        never went through fit) counts as on: what fit picks on any rotation data."""
        return self.stabilize != "off"

    def validate(self) -> None:
        if self.stabilize not in STABILIZE:
            raise ConfigError(f"stabilize={self.stabilize!r}: choose from {', '.join(STABILIZE)}")
        if len(self.loss_weights) != 5 or min(self.loss_weights) < 0:
            raise ConfigError(f"loss_weights={self.loss_weights!r} needs 5 values >= 0")
        if self.min_gap < 0 or self.max_gap < 0:
            raise ConfigError(f"min_gap={self.min_gap}, max_gap={self.max_gap}: need >= 0")
        if self.loss not in SUPERVISED_LOSSES:
            raise ConfigError(f"loss={self.loss!r}: choose from {', '.join(SUPERVISED_LOSSES)}")

    def validate_with(self, run: RunConfig) -> None:
        """The gap range against ``data.frame_shift`` (``max_gap`` 0 means 2 x it)."""
        top = self.max_gap or 2 * run.data.frame_shift
        if self.min_gap > top:
            raise ConfigError(f"min_gap={self.min_gap} is above the largest training gap "
                              f"{top} (max_gap={self.max_gap}; 0 = 2 x frame_shift)")


class SupervisedMethod:
    """Pinard 2017: DepthNet regressing nominal-displacement depth with a multi-scale loss
    (``options.loss``: L1 on log depth by default, the 2017 L1 in metres with ``l1``)."""

    name = "supervised"
    options_class = SupervisedOptions
    # Abs Rel, RMSE and d<1.25 together (trainer.metrics.joint_depth_score says why)
    best_metric = JOINT_DEPTH_SCORE

    def build_models(self, cfg: RunConfig) -> dict[str, nn.Module]:
        return {"depthnet": build_depthnet(cfg.model)}

    def resolve_config(self, cfg: RunConfig, say=print) -> RunConfig:
        """``cfg`` with ``stabilize`` "auto" resolved from the training data (once, said by
        ``say``): "on" when any training scene rotates, else "off"."""
        if cfg.options.stabilize != "auto":
            return cfg
        rotates = training_data_rotates(cfg)
        say(f"fit: --stabilize auto: the training data {'has' if rotates else 'has no'} "
            f"rotation, so pairs are {'' if rotates else 'not '}stabilised by the GT rotation "
            f"(--stabilize {'on' if rotates else 'off'}; --no-stabilize for the raw pairs)")
        return cfg.replace(options=dataclasses.replace(cfg.options,
                                                       stabilize="on" if rotates else "off"))

    def train_datasets(self, cfg: RunConfig):
        d, o = cfg.data, cfg.options
        train = TrainPairs(load_sequences(d.root, d.train_split), d.frame_shift, d.max_depth,
                           d.nominal_displacement, seed=cfg.train.seed, swap=o.swap,
                           flips=o.flips, min_gap=o.min_gap, max_gap=o.max_gap)
        return train, self._val_pairs(cfg, load_sequences(d.root, d.val_split))

    def stream_datasets(self, cfg: RunConfig, spec):
        """Training pairs of streamed scenes; validation pairs of the spec's validation
        scenes."""
        d, o = cfg.data, cfg.options
        make = PairChunk(d.frame_shift, d.max_depth, d.nominal_displacement, cfg.train.seed,
                         o.swap, o.flips, spec.samples_per_scene, o.min_gap, o.max_gap)
        return open_stream(spec, make, lambda seqs: self._val_pairs(cfg, seqs),
                           in_subprocess=d.workers != 0)  # None = auto: >= 1

    @staticmethod
    def _val_pairs(cfg: RunConfig, sequences) -> EvalPairs:
        d = cfg.data
        return EvalPairs(sequences, d.frame_shift, d.max_depth, d.nominal_displacement,
                         max_pairs=d.val_max_pairs)

    def training_step(self, models, batch: PairBatch, cfg: RunConfig):
        o = cfg.options
        x = pair_input(batch, o.stabilized)
        if cfg.train.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        preds = models["depthnet"](x)
        loss = supervised_loss(o.loss, preds, batch.target, o.loss_weights)
        with torch.no_grad():
            t = batch.target
            p = nn.functional.interpolate(preds[0][:, None].float(), size=t.shape[-2:],
                                          mode="bilinear", align_corners=False)[:, 0]
            l1 = torch.nanmean((p - t).abs())
            invalid = (~torch.isfinite(t)).sum()  # NaN/inf ground truth, left out of the loss
        return loss, {"loss": loss.detach(), "l1_nominal": l1, "invalid_depth_px": invalid}

    def validation_step(self, models, batch: PairBatch, cfg: RunConfig):
        o, d = cfg.options, cfg.data
        out = models["depthnet"].predict(pair_input(batch, o.stabilized))
        m = scaled_metrics(out, batch.depth, batch.displacement, d.nominal_displacement,
                           d.max_depth, scales=("pose_scale",))["pose_scale"]
        l1 = (out - batch.target).abs().mean(dim=(-2, -1))
        return {"abs_rel": m["abs_rel"], "rmse": m["rmse"], "a1": m["a1"],
                "rmse_log": m["rmse_log"], "mae": m["mae"], "l1_nominal": l1}

    def visualize(self, models, batch: PairBatch, cfg: RunConfig) -> dict[str, np.ndarray]:
        return visualize_pair(models["depthnet"], batch, cfg.options.stabilized)

    def eval_models(self, state, cfg: RunConfig, device, frame_shift: int | None = None,
                    posenet: bool = False) -> EvalModels:
        """DepthNet alone (no pose network), fed as in training (``options.stabilize``: its
        own mode is ``gt_stabilized`` then, else ``unstabilized``); evaluation pairs are
        windows of two frames ``frame_shift`` apart (default: the run's ``data.frame_shift``),
        but any window works (it reads the target and the reference only)."""
        net = build_depthnet(cfg.model)
        load_models(state, {"depthnet": net}, only=("depthnet",))
        net = net.to(device).eval()
        modes = DEPTHNET_MODES[::-1] if cfg.options.stabilized else DEPTHNET_MODES
        return EvalModels(cfg, depthnet_predictor(net, cfg.data.nominal_displacement), modes,
                          frames=2, gap=int(frame_shift or cfg.data.frame_shift),
                          any_window=True, pair=net.predict, stabilize=cfg.options.stabilized)


def training_data_rotates(cfg: RunConfig) -> bool:
    """Whether any training scene of ``cfg.data`` has a nonzero angular velocity (a stream:
    whether its generator config draws rotation)."""
    from ..data.streaming import is_stream, parse_stream_spec

    d = cfg.data
    if is_stream(d.root):
        t = parse_stream_spec(d.root).generator.trajectory
        top = max(t.angular_speed_range) if t.rotation == "range" else t.angular_speed
        return t.rotation != "off" and top > 0
    return any(q.angular_speed > 0 for q in load_sequences(d.root, d.train_split))


def visualize_pair(depthnet: nn.Module, batch: PairBatch, stabilize: bool) -> dict[str, np.ndarray]:
    """First sample: input pair side by side; GT target | prediction, colour-mapped alike."""
    from ..logging_utils import colorize

    x = pair_input(batch, stabilize)[:1]
    pred = depthnet.predict(x)[0].float().cpu().numpy()
    target = batch.target[0].float().cpu().numpy()
    pair = (chw_to_hwc(torch.cat([x[0, :3], x[0, 3:]], dim=-1)) * 255).round()
    vmax = float(np.percentile(target, 99))  # same colour scale for GT and prediction
    depth = np.concatenate([colorize(target, 0, vmax), colorize(pred, 0, vmax)], axis=1)
    return {"pair": pair.clip(0, 255).astype(np.uint8), "depth_gt_pred": depth}
