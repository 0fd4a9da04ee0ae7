"""The supervised method (Pinard et al. 2017, "End-to-end depth from motion with stabilized
monocular videos"): DepthNet regressing the depth of the second frame for the nominal
displacement D0, from frame pairs with a random gap (DESIGN §5, docs/training.md).

Models: ``{"depthnet": DepthNet}``. Batches: :class:`trainer.data.pairs.PairBatch`. Plugs into
:mod:`trainer.methods` as ``"supervised"``; options are :class:`SupervisedOptions` (one
``fit`` flag each).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn as nn

from stillbox_gen.dataclass_io import option

from ..checkpoint import load_models
from ..config import ConfigError, RunConfig
from ..data.pairs import EvalPairs, PairBatch, TrainPairs, chw_to_hwc, load_sequences, pair_input
from ..data.streaming import PairChunk, open_stream
from ..metrics import scaled_metrics
from ..models import build_depthnet
from . import EvalModels
from .depthnet_eval import DEPTHNET_MODES, depthnet_predictor
from .losses import LOSS_WEIGHTS_2017, SUPERVISED_LOSSES, supervised_loss


@dataclass(frozen=True)
class SupervisedOptions:
    # Runs saved before --loss existed trained with the 2017 L1.
    LEGACY_VALUES: ClassVar[dict[str, Any]] = {"loss": "l1"}

    loss: str = option("log_l1", "log_l1: L1 on log depth (weights pixels by relative error; "
                       "better on every metric in docs/training.md); l1: the 2017 recipe, L1 in "
                       "metres", choices=SUPERVISED_LOSSES)
    loss_weights: tuple[float, ...] = option(LOSS_WEIGHTS_2017,
                                             "multi-scale loss weights, 1/4..1/64")
    swap: bool = option(True, "randomly swap the order of the two frames")
    flips: bool = option(True, "random horizontal / vertical flips")
    stabilize: bool = option(False, "warp the first frame by the GT rotation (rotation datasets)")

    def validate(self) -> None:
        if len(self.loss_weights) != 5 or min(self.loss_weights) < 0:
            raise ConfigError(f"loss_weights={self.loss_weights!r} needs 5 values >= 0")
        if self.loss not in SUPERVISED_LOSSES:
            raise ConfigError(f"loss={self.loss!r}: choose from {', '.join(SUPERVISED_LOSSES)}")


class SupervisedMethod:
    """Pinard 2017: DepthNet regressing nominal-displacement depth with a multi-scale loss
    (``options.loss``: L1 on log depth by default, the 2017 L1 in metres with ``l1``)."""

    name = "supervised"
    options_class = SupervisedOptions
    best_metric = "abs_rel"

    def build_models(self, cfg: RunConfig) -> dict[str, nn.Module]:
        return {"depthnet": build_depthnet(cfg.model)}

    def train_datasets(self, cfg: RunConfig):
        d, o = cfg.data, cfg.options
        train = TrainPairs(load_sequences(d.root, d.train_split), d.frame_shift, d.max_depth,
                           d.nominal_displacement, seed=cfg.train.seed, swap=o.swap,
                           flips=o.flips)
        return train, self._val_pairs(cfg, load_sequences(d.root, d.val_split))

    def stream_datasets(self, cfg: RunConfig, spec):
        """Training pairs of streamed scenes; validation pairs of the spec's validation
        scenes."""
        d, o = cfg.data, cfg.options
        make = PairChunk(d.frame_shift, d.max_depth, d.nominal_displacement, cfg.train.seed,
                         o.swap, o.flips, spec.samples_per_scene)
        return open_stream(spec, make, lambda seqs: self._val_pairs(cfg, seqs),
                           in_subprocess=d.workers > 0)

    @staticmethod
    def _val_pairs(cfg: RunConfig, sequences) -> EvalPairs:
        d = cfg.data
        return EvalPairs(sequences, d.frame_shift, d.max_depth, d.nominal_displacement,
                         max_pairs=d.val_max_pairs)

    def training_step(self, models, batch: PairBatch, cfg: RunConfig):
        o = cfg.options
        x = pair_input(batch, o.stabilize)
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
        out = models["depthnet"].predict(pair_input(batch, o.stabilize))
        m = scaled_metrics(out, batch.depth, batch.displacement, d.nominal_displacement,
                           d.max_depth, scales=("pose_scale",))["pose_scale"]
        l1 = (out - batch.target).abs().mean(dim=(-2, -1))
        return {"abs_rel": m["abs_rel"], "mae": m["mae"], "a1": m["a1"], "l1_nominal": l1}

    def visualize(self, models, batch: PairBatch, cfg: RunConfig) -> dict[str, np.ndarray]:
        return visualize_pair(models["depthnet"], batch, cfg.options.stabilize)

    def eval_models(self, state, cfg: RunConfig, device, frame_shift: int | None = None,
                    posenet: bool = False) -> EvalModels:
        """DepthNet alone (no pose network), fed as in training (``options.stabilize``: its
        own mode is ``gt_stabilized`` then, else ``unstabilized``); evaluation pairs are
        windows of two frames ``frame_shift`` apart (default: the run's ``data.frame_shift``),
        but any window works (it reads the target and the reference only)."""
        net = build_depthnet(cfg.model)
        load_models(state, {"depthnet": net}, only=("depthnet",))
        net = net.to(device).eval()
        modes = DEPTHNET_MODES[::-1] if cfg.options.stabilize else DEPTHNET_MODES
        return EvalModels(cfg, depthnet_predictor(net, cfg.data.nominal_displacement), modes,
                          frames=2, gap=int(frame_shift or cfg.data.frame_shift),
                          any_window=True, pair=net.predict, stabilize=cfg.options.stabilize)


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
