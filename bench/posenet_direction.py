"""How fast can PoseNet learn the translation direction at all? (a diagnostic of the unsupervised
learning check: docs/unsupervised.md, "Benchmark and learning check")

    .venv/bin/python bench/posenet_direction.py DATA/64 [--steps 1500] [--lr 1e-3]
        [--batch-norm] [--stabilize] [--batch 8] [--frame-gap 3] [--threads 1]

Trains a bare translation-only PoseNet *directly* on the ground-truth direction of the
reference (loss ``1 - cos(t_r_t, t_r_t^GT)``; no DepthNet, no photometric loss), the cleanest
signal PoseNet can ever get, and prints the mean direction error on the training batches every
100 steps next to two answers that read nothing from the frames: a random direction (90°) and
"constant forward motion" (``t_r_t = -(r - t) z``, good on mostly-forward data such as
``--max-heading 30``). If PoseNet needs many steps here, the photometric loss (a noisier signal)
will need more. ``--stabilize`` first warps every frame to the target's orientation with the GT
rotation (``K R_i_t K^-1``), so the net sees pure-translation motion.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import torch.nn.functional as F

from trainer import geometry as G
from trainer.data.pairs import images_to_float, train_loader
from trainer.data.sequences import StillboxSequences
from trainer.geometry import gt_relative_poses
from trainer.models.posenet import PoseNet, pose_matrices, relative_to_target


def _angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    cos = F.cosine_similarity(a, b, dim=-1, eps=1e-12)
    return torch.rad2deg(torch.acos(cos.clamp(-1, 1)))


def constant_forward_error(ds: StillboxSequences, n: int = 400) -> float:
    """Mean error of ``t_r_t = -(r - t) z`` over the first ``n`` samples' (tgt, ref)."""
    errs = []
    for i in range(min(n, len(ds))):
        s = ds[i]
        T = gt_relative_poses(s.poses[None].double(), s.tgt[None])[0]
        r, t = int(s.ref), int(s.tgt)
        guess = torch.tensor([0.0, 0.0, -float(np.sign(r - t))], dtype=torch.float64)
        errs.append(float(_angle_deg(T[r, :3, 3], guess)))
    return float(np.mean(errs))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", help="resolution root of a generated dataset (DATA/64)")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--frame-gap", type=int, default=3)
    ap.add_argument("--batch-norm", action="store_true")
    ap.add_argument("--stabilize", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    ds = StillboxSequences(a.root, "train", 3, a.frame_gap, train=True, seed=a.seed)
    net = PoseNet(3, rotation=False, batch_norm=a.batch_norm).train()
    opt = torch.optim.Adam(net.parameters(), lr=a.lr)
    batches = iter(train_loader(ds, a.batch, 0, a.seed))
    print(f"{len(ds)} training windows; constant-forward error "
          f"{constant_forward_error(ds):.1f} deg, random 90 deg; batch_norm {a.batch_norm}, "
          f"stabilize {a.stabilize}, lr {a.lr}")
    print(f"{'step':>6}{'dir err (deg)':>15}{'s':>7}")
    hist, t0 = [], time.perf_counter()
    for step in range(1, a.steps + 1):
        b = next(batches)
        imgs = images_to_float(b.imgs)
        B, N = imgs.shape[:2]
        T_gt = gt_relative_poses(b.poses.float(), b.tgt)  # (B, N, 4, 4) T_i_t
        bi = torch.arange(B)
        if a.stabilize:  # frame i seen with the target's orientation; then t' = R_i_t^T t_i_t
            R = T_gt[..., :3, :3]
            K = b.K.float()[:, None].expand(B, N, 3, 3)
            imgs = G.rotation_warp(imgs.flatten(0, 1), R.flatten(0, 1),
                                   K.flatten(0, 1))[0].view_as(imgs)
            t_gt = (R.transpose(-1, -2) @ T_gt[..., :3, 3:])[..., 0]
            vec = net(imgs)[..., :3]
            t_pred = vec - vec[bi, b.tgt][:, None]  # pure translations compose by subtraction
        else:
            t_gt = T_gt[..., :3, 3]
            t_pred = relative_to_target(pose_matrices(net(imgs)), b.tgt)[..., :3, 3]
        loss = (1 - F.cosine_similarity(t_pred[bi, b.ref], t_gt[bi, b.ref], dim=-1)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        hist.append(float(_angle_deg(t_pred[bi, b.ref].detach(), t_gt[bi, b.ref]).mean()))
        if step % 100 == 0:
            print(f"{step:>6}{np.mean(hist[-100:]):>15.1f}{time.perf_counter() - t0:>7.0f}",
                  flush=True)


if __name__ == "__main__":
    main()
