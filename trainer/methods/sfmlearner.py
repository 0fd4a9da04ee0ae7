"""SfMLearner (Zhou et al. 2017, "Unsupervised learning of depth and ego-motion from video"), as
its public PyTorch reimplementation (ClementPinard/SfmLearner-Pytorch) trains it: the paper's
third Still Box baseline (docs/compare.md).

Per window of N = 3 or 5 frames (target t = the middle frame, the sources j != t):

- DispNet (:class:`trainer.models.dispnet.DispNet`) gives 4 disparities of I_t alone, finest
  first; depth ``D_s = 1 / disp_s`` (no metric scale: a monocular network);
- PoseExpNet (:class:`trainer.models.posexpnet.PoseExpNet`) gives ``T_j_t`` of every source
  (translation up to the same unknown scale) and, with ``--exp-weight > 0``, explainability
  masks ``E_s (B, J, h, w)``;
- loss ``Σ_s [Σ_j photo_s(j) + λ_e BCE(E_s, 1)] + λ_s Σ_s 2.3^-s smooth2(D_s)``: ``photo_s``
  the L1 (− α SSIM) error of source j inverse-warped into the target with ``D_s``
  (:func:`trainer.methods.photometric.warped_photometric`, images area-downsampled and K
  scaled to each scale as the original does, pixel-weighted by ``E_s``), ``smooth2`` the
  second-order smoothness of the depth
  (:func:`~trainer.methods.photometric.second_order_smoothness`; the original applies it to
  ``1 / disp`` with the weight divided by 2.3 per scale), ``BCE(E, 1) = mean(-log E)``
  the regulariser that keeps the masks from switching every pixel off.

Defaults are the original's (``-s 0.1``, ``-m 0`` i.e. no masks, no SSIM, sequence length 3,
Adam 2e-4); its README trains with ``-m 0.2``.

Evaluation (``single_frame`` mode, :class:`trainer.methods.EvalModels`): the depth of I_t
alone; "GT" scale = per-image median ratio; "P" scale = ``depth · |t_r_t^GT| / |t_r_t^pred|``,
the true displacement over PoseExpNet's, per (target, reference) pair (the 2018 paper's "the
output is multiplied by the ratio of the true displacement to PoseNet's"; the original's
``test_disp.py`` averages that ratio over the references of a window). Both go through
:func:`trainer.metrics.scaled_metrics` with ``output_displacement = |t_r_t^pred|``.

Models: ``{"dispnet": DispNet, "posexpnet": PoseExpNet}``; batches
:class:`trainer.data.sequences.SequenceBatch`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn

from stillbox_gen.core.dataclass_io import option

from .. import geometry as G
from ..checkpoint import load_models
from ..config import ConfigError, RunConfig
from ..data.pairs import images_to_float
from ..data.sequences import SequenceBatch, is_footage_folder, open_sequences
from ..data.streaming import WindowChunk, open_stream, sequence_windows
from ..geometry import gt_relative_poses
from ..metrics import JOINT_DEPTH_SCORE, scaled_metrics, window_pose_errors
from ..models.dispnet import DispNet
from ..models.posexpnet import PoseExpNet
from ..precision import fp32, to_fp32
from . import DepthPrediction, EvalModels
from .photometric import second_order_smoothness, warped_photometric
from .unsupervised import other_positions


@dataclass(frozen=True)
class SfMLearnerOptions:
    seq_length: int = option(3, "frames per sample N (target = the middle one)", (3, 5))
    frame_gap: int = option(1, "frame-index step between consecutive frames of a sample")
    smooth_weight: float = option(0.1, "weight of the second-order depth smoothness (-s)")
    exp_weight: float = option(0.0, "weight of the explainability regulariser (-m); > 0 "
                                    "turns the explainability masks on (README: 0.2)")
    ssim_alpha: float = option(0.0, "alpha in L1 - alpha * SSIM (the original: 0, L1 only)")
    num_scales: int = option(4, "disparity scales in the loss, finest first (1..4)")
    flips: bool = option(True, "random horizontal flips of training samples")
    image_height: int = option(0, "resize frames to this height (0 = as stored; K follows)")
    image_width: int = option(0, "resize frames to this width (0 = as stored; K follows)")

    def validate(self) -> None:
        checks = [(self.seq_length in (3, 5), "seq_length", "3 or 5"),
                  (self.frame_gap >= 1, "frame_gap", ">= 1"),
                  (1 <= self.num_scales <= 4, "num_scales", "in 1..4"),
                  (min(self.smooth_weight, self.exp_weight, self.ssim_alpha) >= 0,
                   "smooth_weight/exp_weight/ssim_alpha", ">= 0"),
                  ((self.image_height > 0) == (self.image_width > 0), "image_height/width",
                   "both set or both 0")]
        for ok, key, why in checks:
            if not ok:
                raise ConfigError(f"options.{key}={getattr(self, key.split('/')[0])!r} "
                                  f"must be {why}")

    @property
    def image_size(self) -> tuple[int, int] | None:
        return (self.image_height, self.image_width) if self.image_height else None


def build_models(cfg: RunConfig) -> dict[str, nn.Module]:
    o = cfg.options
    return {"dispnet": DispNet(),
            "posexpnet": PoseExpNet(o.seq_length, exp=o.exp_weight > 0)}


def _split(batch: SequenceBatch, tgt: torch.Tensor):
    """``(imgs (B, N, 3, H, W) [0, 1], tgt image (B, 3, H, W), sources (B, N-1, 3, H, W),
    others (B, N-1))``."""
    imgs = images_to_float(batch.imgs)
    B, N = imgs.shape[:2]
    b = torch.arange(B, device=imgs.device)
    others = other_positions(tgt, N)
    return imgs, imgs[b, tgt], imgs[b[:, None], others], others


@fp32
def poses_to_window(vec: torch.Tensor, others: torch.Tensor, N: int) -> torch.Tensor:
    """PoseExpNet's ``(B, N-1, 6)`` vectors of ``T_j_t`` -> ``(B, N, 4, 4)`` ``T_i_t`` over the
    window (identity at the target), as :func:`trainer.metrics.window_pose_errors` wants."""
    B, J, _ = vec.shape
    T = torch.eye(4, dtype=vec.dtype, device=vec.device).repeat(B, N, 1, 1)
    T[torch.arange(B, device=vec.device)[:, None], others] = \
        G.pose_vec_to_mat(vec.reshape(B * J, 6)).view(B, J, 4, 4)
    return T


def losses(models, batch: SequenceBatch, o: SfMLearnerOptions):
    """``(total, logs, pose errors, per-sample photometric loss (B,))`` of one window batch
    (target = the middle frame); see the module doc. Everything after the networks (pose
    maths, warps, losses, pose errors) in float32 (:func:`trainer.precision.fp32`: bf16 would
    misplace pixels)."""
    tgt = torch.full_like(batch.tgt, batch.imgs.shape[1] // 2)
    imgs, tgt_img, srcs, others = _split(batch, tgt)
    disps = models["dispnet"](tgt_img)
    masks, vec = models["posexpnet"](tgt_img, srcs)
    with fp32():
        disps, masks, vec = to_fp32((disps, masks, vec))
        B, J, _ = vec.shape
        T = G.pose_vec_to_mat(vec.reshape(B * J, 6)).view(B, J, 4, 4)
        K = batch.K.float()
        photo = imgs.new_zeros(B)
        exp = smooth = imgs.new_zeros(())
        for s, disp in enumerate(disps[: o.num_scales]):
            depth = 1.0 / disp
            wt = None if masks is None else masks[s][:, :, None]
            photo = photo + warped_photometric(tgt_img, srcs, depth, T, K, o.ssim_alpha,
                                               upsample_depth=False, weight=wt)
            if wt is not None:  # binary cross-entropy against 1 (torch's, log clamped)
                exp = exp + torch.nn.functional.binary_cross_entropy(wt, torch.ones_like(wt))
            smooth = smooth + second_order_smoothness(depth) / 2.3**s
        total = photo.mean() + o.exp_weight * exp + o.smooth_weight * smooth
        logs = {"loss": total.detach(), "photo": photo.detach().mean(),
                "smooth": smooth.detach(), "disp_mean": disps[0].detach().mean()}
        if masks is not None:
            logs["exp_loss"] = exp.detach()
            logs["exp_mean"] = masks[0].detach().mean()
        T_pred = poses_to_window(vec.detach(), others, imgs.shape[1])
        T_gt = gt_relative_poses(batch.poses.float(), tgt)
        errs = window_pose_errors(T_pred, T_gt, others, batch.has_rotation,
                                  batch.has_translation)
    return total, logs, errs, photo.detach()


def predictor(models: dict[str, nn.Module]):
    """``predict(batch, ref, mode="single_frame") -> DepthPrediction`` (see the module doc):
    DispNet's depth of the window's target at image size, ``output_displacement`` =
    PoseExpNet's ``|t_ref_t|`` ``(B,)``, and its ``T_pred`` over the window."""

    @torch.no_grad()
    def predict(batch: SequenceBatch, ref: torch.Tensor, mode: str = "single_frame"):
        if mode != "single_frame":
            raise ValueError(f"mode {mode!r}: an sfmlearner checkpoint answers single_frame")
        imgs, tgt_img, srcs, others = _split(batch, batch.tgt)
        depth = models["dispnet"].predict(tgt_img).float()
        _, vec = models["posexpnet"](tgt_img, srcs)
        T_pred = poses_to_window(vec.float(), others, imgs.shape[1])
        b = torch.arange(len(ref), device=ref.device)
        t_norm = T_pred[b, ref, :3, 3].norm(dim=-1).clamp_min(1e-12)
        return DepthPrediction(depth, t_norm, T_pred, others)

    return predict


class SfMLearnerMethod:
    """The registry's ``"sfmlearner"`` method (see :mod:`trainer.methods`)."""

    name = "sfmlearner"
    options_class = SfMLearnerOptions
    # Abs Rel, RMSE and d<1.25 together (trainer.metrics.joint_depth_score says why);
    # switched to "photo" when the validation set has no depth
    best_metric = JOINT_DEPTH_SCORE

    def build_models(self, cfg: RunConfig) -> dict[str, nn.Module]:
        return build_models(cfg)

    def train_datasets(self, cfg: RunConfig):
        o, d = cfg.options, cfg.data
        footage = is_footage_folder(d.root, d.val_split)
        self.best_metric = "photo" if footage else JOINT_DEPTH_SCORE
        kw = dict(image_size=o.image_size)
        return (open_sequences(d.root, d.train_split, o.seq_length, o.frame_gap, train=True,
                               seed=cfg.train.seed, flips=o.flips, **kw),
                open_sequences(d.root, d.val_split, o.seq_length, o.frame_gap,
                               with_depth=not footage, **kw))

    def stream_datasets(self, cfg: RunConfig, spec):
        o, d = cfg.options, cfg.data
        make = WindowChunk(o.seq_length, o.frame_gap, cfg.train.seed, o.flips, o.image_size,
                           spec.samples_per_scene)
        return open_stream(spec, make, lambda seqs: sequence_windows(
            seqs, o.seq_length, o.frame_gap, with_depth=True, image_size=o.image_size),
            in_subprocess=d.workers != 0)  # None = auto: >= 1

    def training_step(self, models, batch, cfg):
        loss, logs, errs, _ = losses(models, batch, cfg.options)
        for k, v in errs.items():
            logs[k] = torch.nanmean(v)
        return loss, logs

    @torch.no_grad()
    def validation_step(self, models, batch, cfg) -> dict[str, torch.Tensor]:
        """Per-sample photometric loss (all scales, as trained), pose errors and, with GT
        depth, depth metrics of (middle target, first frame): P and GT scale."""
        o, d = cfg.options, cfg.data
        out = {"photo": losses(models, batch, o)[3]}
        tgt = torch.full_like(batch.tgt, batch.imgs.shape[1] // 2)
        mid = batch._replace(tgt=tgt, ref=torch.zeros_like(tgt))
        p = predictor(models)(mid, mid.ref)
        out.update(window_pose_errors(p.T_pred, gt_relative_poses(batch.poses.float(), tgt),
                                      p.others, batch.has_rotation, batch.has_translation))
        if batch.depth.dim() == 5:
            b = torch.arange(len(tgt), device=tgt.device)
            gt = batch.depth[b, tgt, 0]
            disp = gt_relative_poses(batch.poses.double(), tgt)[b, mid.ref, :3, 3].norm(dim=-1)
            m = scaled_metrics(p.depth, gt, disp, d.nominal_displacement, d.max_depth,
                               output_displacement=p.output_displacement)
            out.update(abs_rel=m["pose_scale"]["abs_rel"], a1=m["pose_scale"]["a1"],
                       rmse=m["pose_scale"]["rmse"], rmse_log=m["pose_scale"]["rmse_log"],
                       abs_rel_gt_median=m["gt_scale"]["abs_rel"])
        return out

    def visualize(self, models, batch, cfg) -> dict:
        return {}

    def eval_models(self, state, cfg: RunConfig, device, frame_shift=None,
                    posenet: bool = False) -> EvalModels:
        """DispNet and PoseExpNet (always: the P scale needs the pose network); windows of the
        run's ``seq_length`` / ``frame_gap`` / image size, target = the middle frame; one
        mode, ``single_frame``; no pair network (``eval`` and ``infer`` use windows)."""
        o = cfg.options
        models = build_models(cfg)
        load_models(state, models, only=("dispnet", "posexpnet"))
        for m in models.values():
            m.to(device).eval()
        return EvalModels(cfg, predictor(models), ("single_frame",), frames=o.seq_length,
                          gap=o.frame_gap, image_size=o.image_size,
                          pose_modes=("single_frame",))
