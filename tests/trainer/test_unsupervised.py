"""Tests of the unsupervised method: conventions against the generator, pose handling, learning.

``tiny_root`` (tests/conftest.py) is a real run of the generator, built once per session.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
from fixtures import write_box_root
from torch.utils.data import DataLoader

from trainer import geometry as G
from trainer.config import DataConfig, OptimConfig, TrainConfig
from trainer.data.pairs import images_to_float
from trainer.data.sequences import StillboxSequences
from trainer.geometry import gt_relative_poses
from trainer.methods import run_config
from trainer.methods.photometric import photometric_loss
from trainer.methods.unsupervised import (
    UnsupervisedMethod,
    UnsupervisedOptions,
    forward,
    normalize_translations,
    other_positions,
)
from trainer.models.posenet import PoseNet, pose_matrices, relative_to_target

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/fixtures.py


def _gt_warp_errors(root, split="train", gap=1):
    """Mean L1 (valid pixels) of frames 0 and 2 of each window (``gap`` frames apart) warped
    into frame 1 with GT depth and pose, and the same for the unwarped frames and for the
    inverse pose (a convention error)."""
    ds = StillboxSequences(root, split, 3, gap, with_depth=True)
    gt, ident, wrong = [], [], []
    for k in range(len(ds)):
        s = ds[k]
        imgs = images_to_float(s.imgs).double()
        T = gt_relative_poses(s.poses[None].double(), torch.tensor([1]))[0]  # T_i_1
        depth, K, tgt = s.depth[1][None].double(), s.K[None].double(), imgs[1][None]
        for i in (0, 2):
            for out, Ti in ((gt, T[i][None]), (wrong, G.invert_transform(T[i][None]))):
                w, v = G.inverse_warp(imgs[i][None], depth, Ti, K)
                assert v.float().mean() > 0.5
                out.append(float(photometric_loss(w, tgt, v, alpha=0.0)))
            ident.append(float((imgs[i] - imgs[1]).abs().mean()))
    return [sum(x) / len(x) for x in (gt, ident, wrong)]


def test_generated_frames_warp_into_neighbours_with_gt_depth_and_pose(tiny_root):
    """Ties generator and trainer conventions (K, pixel centres, T_i_j, z-depth) together.

    The margin over not warping at all is asserted two frames apart: on the calibrated scenes
    (format 2 on, median depth ~25 m) one frame moves the image so little that the unwarped
    error is only ~2x the warp's JPEG + resampling floor (measured 0.498 with Pillow frames,
    0.501 with simplejpeg's), which measured the motion, not the conventions."""
    gt, ident, wrong = _gt_warp_errors(tiny_root)
    assert gt < 0.035, gt  # measured 0.014 (JPEG + 64 px texture resampling)
    assert gt < 0.5 * wrong, (gt, wrong)  # measured 0.35
    gt, ident, wrong = _gt_warp_errors(tiny_root, gap=2)
    assert gt < 0.035, gt  # measured 0.015
    assert gt < 0.5 * ident and gt < 0.5 * wrong, (gt, ident, wrong)  # measured 0.34, 0.25


def test_exact_fixture_warps_almost_perfectly(tmp_path):
    gt, ident, wrong = _gt_warp_errors(write_box_root(tmp_path / "fake"))
    assert gt < 0.008 and gt < 0.2 * ident and gt < 0.2 * wrong, (gt, ident, wrong)


def test_translation_normalisation_gives_ref_at_nominal_distance():
    gen = torch.Generator().manual_seed(0)
    B, N = 4, 5
    T = G.pose_vec_to_mat(torch.randn(B * N, 6, generator=gen)).view(B, N, 4, 4)
    ref = torch.tensor([0, 3, 1, 4])
    out = normalize_translations(T, ref, D0=0.3, eps=1e-9)
    b = torch.arange(B)
    assert torch.allclose(out[b, ref, :3, 3].norm(dim=-1), torch.full((B,), 0.3), atol=1e-6)
    assert torch.equal(out[..., :3, :3], T[..., :3, :3])
    ratio = out[..., :3, 3].norm(dim=-1) / T[..., :3, 3].norm(dim=-1)  # one factor per sample
    assert torch.allclose(ratio, ratio[:, :1].expand(B, N), atol=1e-5)


def test_posenet_convention_compensation_matches_ground_truth():
    """Anchor-relative GT poses T_i_a compensated to a target give exactly T_i_t of the GT."""
    gen = torch.Generator().manual_seed(1)
    B, N = 3, 5
    T_w = G.pose_vec_to_mat(0.3 * torch.randn(B * N, 6, generator=gen, dtype=torch.float64))
    T_w = T_w.view(B, N, 4, 4)
    T_w = G.invert_transform(T_w[:, :1]) @ T_w  # window-local (first frame = identity)
    tgt = torch.tensor([0, 2, 4])
    T_i_a = G.invert_transform(T_w) @ T_w[:, -1:]  # what PoseNet predicts (a = last frame)
    got = relative_to_target(T_i_a, tgt)
    assert torch.allclose(got, gt_relative_poses(T_w, tgt), atol=1e-12)
    eye = torch.eye(4, dtype=torch.float64).expand(B, 4, 4)
    assert torch.allclose(got[torch.arange(B), tgt], eye)
    # and PoseNet's own output follows the same vector convention, anchor = identity
    net = PoseNet(3)
    vec = net(torch.rand(2, 3, 3, 64, 64))
    assert vec.shape == (2, 3, 6) and torch.all(vec[:, -1] == 0)
    assert torch.allclose(pose_matrices(vec)[:, -1], torch.eye(4).expand(2, 4, 4))


def _cfg(root, **opts):
    return run_config(method="unsupervised", data=DataConfig(root=str(root), workers=0),
                     options=UnsupervisedOptions(**opts)).validate()


def _fixed_batch(cfg, n=4):
    m = UnsupervisedMethod()
    train, _ = m.train_datasets(cfg)
    return m, next(iter(DataLoader(train, batch_size=n, shuffle=True,
                                   generator=torch.Generator().manual_seed(0))))


def test_gt_stabilisation_uses_the_gt_rotation(tiny_root):
    cfg = _cfg(tiny_root, supervise_rotation=True)
    m, batch = _fixed_batch(cfg, 2)
    torch.manual_seed(0)
    models = m.build_models(cfg)
    f = forward(models, batch, cfg.options, 0.3)
    b = torch.arange(2)
    T_gt = gt_relative_poses(batch.poses, batch.tgt)
    want, _ = G.rotation_warp(images_to_float(batch.imgs)[b, batch.ref],
                              T_gt[b, batch.ref, :3, :3], batch.K)
    assert torch.allclose(f.ref_stab, want, atol=1e-5)
    assert torch.allclose(f.T_warp[..., :3, :3], T_gt[..., :3, :3], atol=1e-5)
    n = f.T_pred[b, batch.ref, :3, 3].norm(dim=-1)  # PoseNet's raw |t_ref| (before the scaling)
    want_norm = 0.3 * n / (cfg.options.norm_eps + n)
    assert torch.allclose(f.T_warp[b, batch.ref, :3, 3].norm(dim=-1), want_norm, rtol=1e-4)


def test_translation_supervision_warps_with_the_gt_direction(tiny_root):
    """--supervise-translation: the warp's translations are the GT ones (normalised to D0 at
    the reference), the rotation stays the GT one, and the loss knows PoseNet's direction."""
    cfg = _cfg(tiny_root, supervise_rotation=True, supervise_translation=True)
    m, batch = _fixed_batch(cfg, 2)
    torch.manual_seed(0)
    f = forward(m.build_models(cfg), batch, cfg.options, 0.3)
    b = torch.arange(2)
    T_gt = gt_relative_poses(batch.poses, batch.tgt)
    s = 0.3 / (cfg.options.norm_eps + T_gt[b, batch.ref, :3, 3].norm(dim=-1))
    assert torch.allclose(f.T_warp[..., :3, 3], T_gt[..., :3, 3] * s[:, None, None], atol=1e-5)
    assert torch.allclose(f.T_warp[..., :3, :3], T_gt[..., :3, :3], atol=1e-5)
    o = other_positions(batch.tgt, 3)  # the loss averages every non-target frame
    cos = torch.nn.functional.cosine_similarity(f.T_pred[b[:, None], o, :3, 3],
                                                T_gt[b[:, None], o, :3, 3], dim=-1)
    assert 0.0 < float(f.trans_loss.detach()) < 2.0
    assert torch.allclose(f.trans_loss, (1 - cos).mean(), atol=1e-6)


def test_translation_supervision_trains_posenet_direction(tiny_root):
    cfg = _cfg(tiny_root, supervise_rotation=True, supervise_translation=True,
               translation_loss_weight=10.0)
    _, batch = _fixed_batch(cfg, 2)
    logs = _train(cfg, batch, 12, 1e-3)
    err = [x["trans_dir_err"] for x in logs]
    assert "trans_loss" in logs[0]
    assert sum(err[-3:]) / 3 < 0.6 * err[0], [round(e, 3) for e in err]


def _train(cfg, batch, steps, lr):
    torch.manual_seed(0)
    m = UnsupervisedMethod()
    models = m.build_models(cfg)
    opt = torch.optim.Adam([p for x in models.values() for p in x.parameters()], lr=lr)
    logs = []
    for _ in range(steps):
        loss, log = m.training_step(models, batch, cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
        logs.append({k: float(v) for k, v in log.items()})
    return logs


def test_a_few_steps_reduce_the_photometric_loss(tiny_root):
    cfg = _cfg(tiny_root)
    _, batch = _fixed_batch(cfg, 2)
    logs = _train(cfg, batch, 10, 2e-4)
    first, last = logs[0]["photo"], min(x["photo"] for x in logs[-3:])
    assert last < first - 0.01, [round(x["photo"], 4) for x in logs]


def test_orientation_supervision_logs_decreasing_rotation_error(tiny_root):
    cfg = _cfg(tiny_root, supervise_rotation=True)
    _, batch = _fixed_batch(cfg, 2)
    logs = _train(cfg, batch, 12, 2e-4)  # the paper's lr
    rot = [x["rot_err"] for x in logs]
    assert "rot_loss" in logs[0]
    assert sum(rot[-3:]) / 3 < 0.6 * rot[0], [round(r, 4) for r in rot]


def test_fit_through_the_loop_and_init_from_checkpoint(tiny_root, tmp_path):
    from trainer.checkpoint import load_checkpoint
    from trainer.loop import fit

    base = _cfg(tiny_root, seq_length=3)
    cfg = base.replace(optim=OptimConfig(lr=2e-4), train=TrainConfig(
        max_steps=2, batch_size=2, log_every=1, val_every=2, ckpt_every=2, image_every=0,
        device="cpu", threads=1), data=DataConfig(root=str(tiny_root), workers=0))
    res = fit(cfg, tmp_path / "run")
    for k in ("photo", "rot_err", "trans_dir_err", "abs_rel", "abs_rel_gt_median"):
        assert k in res and res[k] == res[k], (k, res)
    state = load_checkpoint(tmp_path / "run" / "last.pt")
    assert set(state["models"]) == {"depthnet", "posenet"} and state["method"] == "unsupervised"
    # --init: a second run starts from those weights (PoseNet too)
    fit(cfg.replace(init=str(tmp_path / "run" / "last.pt"),
                    train=TrainConfig(max_steps=1, batch_size=2, val_every=5, ckpt_every=1,
                                      image_every=0, device="cpu", threads=1)),
        tmp_path / "run2")
    assert (tmp_path / "run2" / "last.pt").is_file()


def test_evaluation_of_an_unsupervised_checkpoint(tiny_root, tmp_path):
    from trainer.eval.evaluate import evaluate
    from trainer.eval.posenet import evaluate_posenet_checkpoint
    from trainer.loop import fit

    cfg = _cfg(tiny_root).replace(train=TrainConfig(
        max_steps=1, batch_size=2, val_every=5, ckpt_every=1, image_every=0, device="cpu",
        threads=1))
    fit(cfg, tmp_path / "run")
    ckpt = tmp_path / "run" / "last.pt"
    r = evaluate_posenet_checkpoint(ckpt, tiny_root, "test", batch_size=4, max_samples=4)
    assert r["samples"] == 4
    for key in ("stab_posenet/pose_scale", "stab_posenet/gt_scale", "stab_gt/pose_scale",
                "stab_gt/gt_scale"):
        res = r["depth"][key]
        assert res["images"] == 4 * 2 and 0 < res["abs_rel"] < 1e3, (key, res)
    assert r["depth"]["stab_gt/pose_scale"] != r["depth"]["stab_posenet/pose_scale"]
    assert 0 <= r["pose"]["rot_err_deg"] < 180 and 0 <= r["pose"]["trans_dir_err_deg"] <= 180
    # the DepthNet-only evaluation of trainer.eval.evaluate also runs (GT-stabilised pairs)
    r2 = evaluate(ckpt, tiny_root, "test", max_pairs=4)
    assert r2["stabilized"] is True and r2["pose_scale"]["images"] > 0


def test_supervised_init_then_fine_tune_on_a_footage_folder(tiny_root, tmp_path):
    """The S -> K recipe: a supervised checkpoint initialises DepthNet, then the method trains
    on a plain footage folder (no depth: validation falls back to the photometric loss)."""
    from fixtures import write_box_root, write_footage_folder

    from trainer.checkpoint import load_checkpoint
    from trainer.loop import fit

    tr = TrainConfig(max_steps=1, batch_size=2, val_every=5, ckpt_every=1, image_every=0,
                     device="cpu", threads=1)
    sup = run_config(method="supervised", data=DataConfig(root=str(tiny_root), workers=0,
                                                         val_max_pairs=4),
                    train=dataclasses.replace(tr, seed=1)).validate()  # not the ft run's init
    fit(sup, tmp_path / "sup")
    init = load_checkpoint(tmp_path / "sup" / "last.pt")["models"]["depthnet"]
    footage = write_footage_folder(tmp_path / "footage", write_box_root(tmp_path / "fake"))
    cfg = _cfg(footage).replace(init=str(tmp_path / "sup" / "last.pt"), train=tr,
                                optim=OptimConfig(lr=1e-6))
    res = fit(cfg, tmp_path / "ft")
    assert "photo" in res and "abs_rel" not in res and res["rot_err"] == res["rot_err"]
    ft = load_checkpoint(tmp_path / "ft" / "last.pt")["models"]
    assert set(ft) == {"depthnet", "posenet"}
    w0, w1 = init["conv1.0.weight"], ft["depthnet"]["conv1.0.weight"]
    assert (w1 - w0).abs().max() < 1e-4  # started from the supervised weights (tiny lr)


def test_bf16_autocast_keeps_geometry_in_float32(tiny_root):
    cfg = _cfg(tiny_root, supervise_rotation=True)
    m, batch = _fixed_batch(cfg, 2)
    torch.manual_seed(0)
    models = m.build_models(cfg)
    for x in models.values():
        x.eval()  # same BatchNorm statistics for both passes
    loss32, _ = m.training_step(models, batch, cfg)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss16, logs = m.training_step(models, batch, cfg)
    assert loss16.dtype == torch.float32 and torch.isfinite(loss16)
    l16, l32 = float(loss16.detach()), float(loss32.detach())
    assert abs(l16 - l32) < 0.05 * abs(l32)
    assert all(torch.isfinite(torch.as_tensor(v)) for v in logs.values())


def test_rotation_supervision_on_footage_needs_orientation_files(tmp_path):
    from fixtures import write_footage_folder

    from trainer.config import ConfigError

    fake = write_box_root(tmp_path / "fake", n_scenes=2, n_frames=3)
    with_imu = write_footage_folder(tmp_path / "imu", fake)
    bare = write_footage_folder(tmp_path / "bare", fake, with_orientation=False)
    m = UnsupervisedMethod()
    train, _ = m.train_datasets(_cfg(with_imu, supervise_rotation=True))
    assert m.best_metric == "photo" and bool(train[0].has_rotation)
    with pytest.raises(ConfigError, match="orientation.txt"):
        m.train_datasets(_cfg(bare, supervise_rotation=True))
    m.train_datasets(_cfg(bare))  # fine without rotation supervision
    with pytest.raises(ConfigError, match="poses.txt"):  # an IMU gives no translation
        m.train_datasets(_cfg(with_imu, supervise_rotation=True, supervise_translation=True))
