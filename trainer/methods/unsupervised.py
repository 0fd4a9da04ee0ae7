"""The unsupervised method (Pinard et al. 2018, "Learning structure-from-motion from motion").

Per sample of N frames (docs/unsupervised.md, "The method"): a target t and a reference r ≠ t
(random in training); PoseNet gives every frame's pose, compensated to the target, ``T_i_t``
(maps target-frame points into frame i — ONE convention, also used for ground truth); the
reference is stabilised with the rotation only, ``I_r^stab(p) = I_r(K R_r_t K^-1 p)`` (PoseNet's
rotation, or the GT/IMU one with ``--supervise-rotation``); ``ζ = DepthNet(I_r^stab, I_t)``; all
translations are scaled by ``D0 / (eps + |t_r_t|)``; every other frame i is warped into the
target, ``Î_i(p) = I_i(K T_i_t ζ(p) K^-1 p)``; the loss is
``Σ_s 2^-s (Σ_i [L1(Î_i, I_t) − α SSIM(Î_i, I_t)] + λ L_g(ζ_s))`` over valid pixels, plus
with ``--supervise-depth`` the supervised loss of ζ against the GT depth (D+O pretraining:
:mod:`trainer.methods.depth_supervision`, docs/transfer.md).

Models: ``{"depthnet": DepthNet, "posenet": PoseNet}``. Batches:
:class:`trainer.data.sequences.SequenceBatch`. Plugs into :mod:`trainer.methods` as
``"unsupervised"``; options are :class:`UnsupervisedOptions` (one ``fit`` flag each).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from stillbox_gen.core.dataclass_io import option

from .. import geometry as G
from ..checkpoint import load_models
from ..config import ConfigError, RunConfig
from ..data.pairs import images_to_float
from ..data.sequences import SequenceBatch, is_footage_folder, open_sequences
from ..data.streaming import WindowChunk, open_stream, sequence_windows
from ..geometry import gt_relative_poses
from ..metrics import JOINT_DEPTH_SCORE, scaled_metrics, window_pose_errors
from ..models import build_depthnet
from ..models.posenet import PoseNet, pose_matrices, relative_to_target
from ..precision import fp32
from . import DepthPrediction, EvalModels
from .depth_supervision import depth_supervision_loss
from .depthnet_eval import DEPTHNET_MODES, depthnet_predictor
from .photometric import (
    SMOOTHNESS,
    edge_aware_disparity_smoothness,
    laplacian_smoothness,
    warped_photometric,
)


@dataclass(frozen=True)
class UnsupervisedOptions:
    seq_length: int = option(3, "frames per sample N (the paper: 3 or 5)")
    frame_gap: int = option(1, "frame-index step between consecutive frames of a sample")
    supervise_rotation: bool = option(
        False, "stabilise and warp with the GT/IMU rotation; PoseNet's translation drives the "
        "warp (orientation supervision)")
    rotation_loss_weight: float = option(
        10.0, "with --supervise-rotation: weight of the L1 loss (rad) of PoseNet's rotation "
        "vectors vs GT (0 = no rotation head)")
    supervise_translation: bool = option(
        False, "warp with the GT/odometry translation direction (|t| is normalised away); "
        "PoseNet's translation is trained on it by a cosine loss")
    translation_loss_weight: float = option(
        1.0, "with --supervise-translation: weight of PoseNet's 1 - cos(t, t_GT) (0 = PoseNet "
        "not trained)")
    supervise_depth: bool = option(
        False, "add the supervised log-L1 loss of DepthNet vs the GT depth (the paper's D; "
        "D+O pretraining on synthetic scenes with --supervise-rotation; needs depth)")
    depth_loss_weight: float = option(1.0, "with --supervise-depth: weight of that loss")
    ssim_alpha: float = option(0.075, "alpha in L1 - alpha * SSIM (3x3 Gaussian windows)")
    smooth_weight: float = option(3.0, "lambda, weight of the smoothness term")
    smoothness: str = option(
        "laplacian", "paper: depth Laplacian / mean depth, edge-weighted; public code: "
        "2nd-order edge-aware disparity", tuple(SMOOTHNESS))
    # 0.003 (= gamma 0.77 for an image in grey levels 0..255): on the calibrated Still Box
    # scenes (format 2; far, sub-pixel parallax at 64 px) gamma 0.01 made a constant map
    # cheaper than the true depth with lambda = 3, as gamma 1 did on the old near scenes
    # (bench/unsup_landscape.py, docs/unsupervised.md).
    smooth_edge_scale: float = option(0.003, "gamma of the laplacian smoothness' image weight "
                                             "exp(-|grad I| / gamma), image in [0, 1]")
    smooth_kappa: float = option(1.0, "kappa of the edge_aware_disparity smoothness")
    norm_eps: float = option(1e-5, "eps in the translation normalisation D0 / (eps + |t_ref|)")
    num_scales: int = option(5, "DepthNet scales in the loss, finest first (1..5)")
    upsample_depth: bool = option(True, "warp at image size with upsampled depth (else area-"
                                        "downsample images and K to each depth scale)")
    flips: bool = option(True, "random horizontal flips of training samples")
    pose_batch_norm: bool = option(False, "BatchNorm in PoseNet")
    image_height: int = option(0, "resize frames to this height (0 = as stored; K follows)")
    image_width: int = option(0, "resize frames to this width (0 = as stored; K follows)")

    def validate(self) -> None:
        checks = [(self.seq_length >= 2, "seq_length", ">= 2"),
                  (self.frame_gap >= 1, "frame_gap", ">= 1"),
                  (1 <= self.num_scales <= 5, "num_scales", "in 1..5"),
                  (self.ssim_alpha >= 0 and self.smooth_weight >= 0, "ssim_alpha/smooth_weight",
                   ">= 0"),
                  (self.depth_loss_weight >= 0, "depth_loss_weight", ">= 0"),
                  ((self.image_height > 0) == (self.image_width > 0), "image_height/width",
                   "both set or both 0")]
        for ok, key, why in checks:
            if not ok:
                value = getattr(self, key.split("/")[0])
                raise ConfigError(f"options.{key}={value!r} must be {why}")

    @property
    def image_size(self) -> tuple[int, int] | None:
        return (self.image_height, self.image_width) if self.image_height else None

    @property
    def posenet_rotation(self) -> bool:
        return not self.supervise_rotation or self.rotation_loss_weight > 0


def build_models(cfg: RunConfig) -> dict[str, nn.Module]:
    o = cfg.options
    return {"depthnet": build_depthnet(cfg.model),
            "posenet": PoseNet(o.seq_length, rotation=o.posenet_rotation,
                               batch_norm=o.pose_batch_norm)}


# ----------------------------------------------------------------------------- the forward pass


class Forward(NamedTuple):
    """Everything one pass computes. Poses ``(B, N, 4, 4)`` ``T_i_t`` (docs/unsupervised.md)."""

    T_pred: torch.Tensor  # PoseNet's own, compensated to the target (metric scale unknown)
    T_warp: torch.Tensor  # used for warping: rotation stabilising, translation normalised
    depths: list[torch.Tensor]  # DepthNet's maps (B, 1, h, w), finest first, nominal units
    ref_stab: torch.Tensor  # (B, 3, H, W) stabilised reference, [0, 1]
    tgt_img: torch.Tensor  # (B, 3, H, W)
    others: torch.Tensor  # (B, N-1) long: frame positions i != t
    rot_loss: torch.Tensor  # supervised rotation loss (0 unless supervise_rotation)
    trans_loss: torch.Tensor  # supervised translation loss (0 unless supervise_translation)


@fp32
def normalize_translations(T: torch.Tensor, ref: torch.Tensor, D0: float,
                           eps: float) -> torch.Tensor:
    """Scale every translation of ``T (B, N, 4, 4)`` by ``D0 / (eps + |t_ref|)`` so that the
    reference ends up at distance ≈ D0 from the target (DepthNet's nominal displacement)."""
    b = torch.arange(T.shape[0], device=T.device)
    s = D0 / (eps + T[b, ref, :3, 3].norm(dim=-1))  # (B,)
    out = T.clone()
    out[:, :, :3, 3] = T[:, :, :3, 3] * s[:, None, None]
    return out


def other_positions(tgt: torch.Tensor, N: int) -> torch.Tensor:
    """``(B, N-1)`` positions ``i != tgt``, increasing."""
    idx = torch.arange(N, device=tgt.device).expand(tgt.shape[0], N)
    return idx[idx != tgt[:, None]].view(tgt.shape[0], N - 1)


@fp32
def _poses(vec, batch, o: UnsupervisedOptions, tgt, ref, gt_stab: bool):
    """PoseNet vectors -> (T_pred, T_used for warping, R_stab, supervised rotation loss,
    supervised translation loss)."""
    b = torch.arange(vec.shape[0], device=vec.device)
    T_i_a = pose_matrices(vec)  # anchor a = last frame
    T_pred = relative_to_target(T_i_a, tgt)
    rot_loss = trans_loss = vec.new_zeros(())
    T_used = T_gtrot = T_pred
    if o.supervise_rotation or gt_stab:
        if not bool(batch.has_rotation.all()):
            raise ValueError("rotation supervision / GT stabilisation needs measured rotations "
                             "(an orientation.txt per footage scene)")
        R_w = batch.poses[..., :3, :3].float()  # (B, N, 3, 3)
        R_gt_i_a = R_w.transpose(-1, -2) @ R_w[:, -1:]
        T_mix = T_i_a.clone()  # GT rotations, PoseNet's translations
        T_mix[..., :3, :3] = R_gt_i_a
        T_gtrot = relative_to_target(T_mix, tgt)
        if o.supervise_rotation:
            T_used = T_gtrot
            if o.posenet_rotation:  # L1 on rotation vectors (rad), the N-1 non-anchor frames
                rot_loss = (vec[:, :-1, 3:] - G.so3_log(R_gt_i_a[:, :-1])).abs().sum(-1).mean()
    R_stab = (T_gtrot if gt_stab else T_pred)[b, ref, :3, :3]
    if o.supervise_translation:
        if not bool(batch.has_translation.all()):
            raise ValueError("translation supervision needs measured translations "
                             "(a poses.txt per footage scene)")
        t_gt = gt_relative_poses(batch.poses.float(), tgt)[..., :3, 3]  # (B, N, 3)
        T_used = T_used.clone()
        T_used[..., :3, 3] = t_gt
        others = other_positions(tgt, vec.shape[1])[..., None].expand(-1, -1, 3)
        cos = F.cosine_similarity(T_pred[..., :3, 3].gather(1, others), t_gt.gather(1, others),
                                  dim=-1, eps=1e-12)
        trans_loss = (1.0 - cos).mean()
    return T_pred, T_used, R_stab, rot_loss, trans_loss


def forward(models, batch: SequenceBatch, o: UnsupervisedOptions, D0: float,
            ref: torch.Tensor | None = None, gt_stabilize: bool | None = None) -> Forward:
    """Run PoseNet and DepthNet on a batch (``ref`` / ``gt_stabilize`` override the batch's
    reference and the option, for evaluation)."""
    imgs = images_to_float(batch.imgs)  # (B, N, 3, H, W)
    B, N = imgs.shape[:2]
    b = torch.arange(B, device=imgs.device)
    tgt = batch.tgt
    ref = batch.ref if ref is None else ref
    K = batch.K.float()
    gt_stab = o.supervise_rotation if gt_stabilize is None else gt_stabilize

    vec = models["posenet"](imgs)  # (B, N, 6) [t, rotvec] of T_i_a (bf16 under autocast)
    # pose maths and the stabilising warp in fp32 (trainer.precision: bf16 pixel coordinates
    # would be off by up to a quarter pixel at 64 px)
    T_pred, T_used, R_stab, rot_loss, trans_loss = _poses(vec, batch, o, tgt, ref, gt_stab)
    ref_stab, _ = G.rotation_warp(imgs[b, ref], R_stab, K)
    tgt_img = imgs[b, tgt]
    depths = models["depthnet"](torch.cat([ref_stab, tgt_img], dim=1))
    T_warp = normalize_translations(T_used, ref, D0, o.norm_eps)
    return Forward(T_pred, T_warp, [d[:, None].float() for d in depths], ref_stab, tgt_img,
                   other_positions(tgt, N), rot_loss, trans_loss)


@fp32
def reconstruction_losses(f: Forward, imgs: torch.Tensor, K: torch.Tensor,
                           o: UnsupervisedOptions, per_sample: bool = False):
    """``(total, photo_per_scale, smooth_per_scale)`` with ``total = Σ_s 2^-s (L_p + λ L_g)``
    and ``L_p = Σ_{i≠t}`` (per-sample photometric loss over valid pixels, batch-averaged unless
    ``per_sample``). The N-1 source frames are warped in one batched call. Float32 whatever
    the autocast state (:func:`trainer.precision.fp32`)."""
    B = imgs.shape[0]
    b = torch.arange(B, device=imgs.device)[:, None]
    srcs = imgs[b, f.others]  # (B, N-1, 3, H, W)
    T_src = f.T_warp[b, f.others]  # (B, N-1, 4, 4)
    total, photos, smooths = 0.0, [], []
    for s, d in enumerate(f.depths[: o.num_scales]):
        L_p = warped_photometric(f.tgt_img, srcs, d, T_src, K, o.ssim_alpha, o.upsample_depth)
        if not per_sample:
            L_p = L_p.mean()
        if o.smoothness == "edge_aware_disparity":
            L_g = edge_aware_disparity_smoothness(d, f.tgt_img, o.smooth_kappa)
        else:
            L_g = laplacian_smoothness(d, f.tgt_img, o.smooth_edge_scale)
        total = total + math.ldexp(1.0, -s) * (L_p + o.smooth_weight * L_g)
        photos.append(L_p)
        smooths.append(L_g)
    return total, photos, smooths


@torch.no_grad()
@fp32
def pose_error_logs(f: Forward, batch: SequenceBatch) -> dict[str, torch.Tensor]:
    """Per-sample mean over frames i != t of PoseNet's rotation error and translation
    direction error (radians) against GT (NaN where GT is missing)."""
    T_gt = gt_relative_poses(batch.poses.float(), batch.tgt)
    return window_pose_errors(f.T_pred, T_gt, f.others, batch.has_rotation,
                              batch.has_translation)


def training_step(models, batch: SequenceBatch, cfg: RunConfig):
    """One loss evaluation: ``(loss scalar, logs of scalar tensors)``."""
    o = cfg.options
    f = forward(models, batch, o, cfg.data.nominal_displacement)
    imgs = images_to_float(batch.imgs)
    loss, photos, smooths = reconstruction_losses(f, imgs, batch.K.float(), o)
    if o.supervise_rotation:
        loss = loss + o.rotation_loss_weight * f.rot_loss
    if o.supervise_translation:
        loss = loss + o.translation_loss_weight * f.trans_loss
    if o.supervise_depth:  # D (docs/transfer.md)
        depth_loss = depth_supervision_loss(f.depths, batch, cfg.data.nominal_displacement,
                                            cfg.data.max_depth)
        loss = loss + o.depth_loss_weight * depth_loss
    logs = {"loss": loss.detach(), "photo": photos[0].detach(), "smooth": smooths[0].detach(),
            "depth_mean": f.depths[0].detach().mean()}
    if o.supervise_rotation:
        logs["rot_loss"] = f.rot_loss.detach()
    if o.supervise_translation:
        logs["trans_loss"] = f.trans_loss.detach()
    if o.supervise_depth:
        logs["depth_loss"] = depth_loss.detach()
    for k, v in pose_error_logs(f, batch).items():
        logs[k] = torch.nanmean(v)  # NaN when this batch has no GT (no device sync)
    return loss, logs


@torch.no_grad()
def validation_step(models, batch: SequenceBatch, cfg: RunConfig) -> dict[str, torch.Tensor]:
    """Per-sample photometric loss (finest scale), pose errors and, with GT depth, pose-scale
    depth metrics of the batch's (tgt, ref) pair stabilised as in training."""
    o, d = cfg.options, cfg.data
    f = forward(models, batch, o, d.nominal_displacement)
    _, photos, _ = reconstruction_losses(f, images_to_float(batch.imgs), batch.K.float(),
                                         o, per_sample=True)
    out = {"photo": photos[0], **pose_error_logs(f, batch)}
    if batch.depth.dim() == 5:  # (B, N, 1, H, W) when loaded
        out.update(depth_metrics_for(f, batch, d))
    return out


@fp32
def depth_metrics_for(f: Forward, batch: SequenceBatch, d) -> dict[str, torch.Tensor]:
    """Per-sample Abs Rel etc. of ζ at image size for the batch's (tgt, ref) pair, by
    :func:`trainer.metrics.scaled_metrics`: pose scale (``ζ · |t_r_t^GT| / D0``, the
    speedometer) and GT median scale."""
    b = torch.arange(len(batch.tgt), device=batch.tgt.device)
    gt = batch.depth[b, batch.tgt, 0]  # (B, H, W) metres
    disp = gt_relative_poses(batch.poses.double(), batch.tgt)[b, batch.ref, :3, 3].norm(dim=-1)
    pred = F.interpolate(f.depths[0], gt.shape[-2:], mode="bilinear", align_corners=False)[:, 0]
    m = scaled_metrics(pred, gt, disp, d.nominal_displacement, d.max_depth)
    return {"abs_rel": m["pose_scale"]["abs_rel"], "a1": m["pose_scale"]["a1"],
            "rmse": m["pose_scale"]["rmse"], "rmse_log": m["pose_scale"]["rmse_log"],
            "abs_rel_gt_median": m["gt_scale"]["abs_rel"]}


class UnsupervisedMethod:
    """The registry's ``"unsupervised"`` method (see :mod:`trainer.methods`)."""

    name = "unsupervised"
    options_class = UnsupervisedOptions
    # Abs Rel, RMSE and d<1.25 together (trainer.metrics.joint_depth_score says why);
    # switched to "photo" when the validation set has no depth
    best_metric = JOINT_DEPTH_SCORE

    def build_models(self, cfg: RunConfig) -> dict[str, nn.Module]:
        return build_models(cfg)

    def train_datasets(self, cfg: RunConfig):
        o, d = cfg.options, cfg.data
        footage = is_footage_folder(d.root, d.val_split)
        if o.supervise_depth and is_footage_folder(d.root, d.train_split):
            raise ConfigError(f"--supervise-depth needs GT depth: {d.root} is a footage folder")
        self.best_metric = "photo" if footage else JOINT_DEPTH_SCORE
        kw = dict(image_size=o.image_size)
        train = open_sequences(d.root, d.train_split, o.seq_length, o.frame_gap, train=True,
                               seed=cfg.train.seed, flips=o.flips,
                               with_depth=o.supervise_depth, **kw)
        val = open_sequences(d.root, d.val_split, o.seq_length, o.frame_gap,
                             with_depth=not footage, **kw)
        scenes = [sc for ds in (train, val) for sc in getattr(ds, "scenes", [])]
        no_rot = [sc.name for sc in scenes if sc.rotations is None]
        if o.supervise_rotation and no_rot:
            raise ConfigError(f"--supervise-rotation needs orientation.txt (or poses.txt) in "
                              f"every footage scene; missing in {no_rot[0]!r}")
        no_t = [sc.name for sc in scenes if sc.translations is None]
        if o.supervise_translation and no_t:
            raise ConfigError(f"--supervise-translation needs poses.txt in every footage "
                              f"scene; missing in {no_t[0]!r}")
        return train, val

    def stream_datasets(self, cfg: RunConfig, spec):
        """Training windows of streamed scenes; validation windows (with depth) of the
        spec's validation scenes."""
        o, d = cfg.options, cfg.data
        make = WindowChunk(o.seq_length, o.frame_gap, cfg.train.seed, o.flips, o.image_size,
                           spec.samples_per_scene, with_depth=o.supervise_depth)
        return open_stream(spec, make, lambda seqs: sequence_windows(
            seqs, o.seq_length, o.frame_gap, with_depth=True, image_size=o.image_size),
            in_subprocess=d.workers != 0)  # None = auto: >= 1

    def training_step(self, models, batch, cfg):
        return training_step(models, batch, cfg)

    def validation_step(self, models, batch, cfg):
        return validation_step(models, batch, cfg)

    def visualize(self, models, batch, cfg) -> dict:
        return {}

    def eval_models(self, state, cfg: RunConfig, device, frame_shift=None,
                    posenet: bool = False) -> EvalModels:
        """DepthNet (its own mode: ``gt_stabilized`` with ``--supervise-rotation``, else
        ``posenet_stabilized`` when PoseNet is loaded; ``eval``'s pair table GT-stabilises: it
        was trained on stabilised references) and, with ``posenet`` and a checkpoint that has
        one, PoseNet (``posenet_stabilized``: :func:`forward` with the rotation and
        translation supervision off, which change the warp only, not ζ nor PoseNet's poses);
        windows of the run's ``seq_length`` / ``frame_gap`` / image size."""
        o = cfg.options
        with_pose = posenet and "posenet" in state["models"]
        models = build_models(cfg) if with_pose else {"depthnet": build_depthnet(cfg.model)}
        load_models(state, models, only=("depthnet", "posenet") if with_pose else ("depthnet",))
        for m in models.values():
            m.to(device).eval()
        D0 = cfg.data.nominal_displacement
        posenet_depth, modes, pose_modes = None, DEPTHNET_MODES, ()
        if with_pose:
            plain = dataclasses.replace(o, supervise_rotation=False, supervise_translation=False)

            @torch.no_grad()
            def posenet_depth(batch: SequenceBatch, ref: torch.Tensor) -> DepthPrediction:
                f = forward(models, batch, plain, D0, ref=ref, gt_stabilize=False)
                size = batch.imgs.shape[-2:]
                depth = F.interpolate(f.depths[0], size, mode="bilinear",
                                      align_corners=False)[:, 0]
                return DepthPrediction(depth, D0, f.T_pred, f.others)

            pose_modes = ("posenet_stabilized",)
            if o.posenet_rotation:  # a translation-only PoseNet cannot stabilise
                modes = modes + pose_modes
        own = "gt_stabilized" if o.supervise_rotation or "posenet_stabilized" not in modes \
            else "posenet_stabilized"
        modes = (own,) + tuple(m for m in modes if m != own)
        return EvalModels(cfg, depthnet_predictor(models["depthnet"], D0, posenet_depth), modes,
                          frames=o.seq_length, gap=o.frame_gap, image_size=o.image_size,
                          pose_modes=pose_modes, pair=models["depthnet"].predict,
                          stabilize=True)
