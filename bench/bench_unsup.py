"""Throughput of one unsupervised training step (PoseNet + DepthNet + warps + loss + Adam).

    .venv/bin/python bench/bench_unsup.py [--sizes 64] [--frames 3 5] [--batch 8] [--steps 10]
                                          [--threads 0] [--device cpu] [--supervise-rotation]

Synthetic in-memory batches (random frames, the Still Box K, constant-velocity poses), so the
number is the model/loss step alone, not data loading. Prints a table of samples/s.

Learning check (generates a small rotation dataset once, trains, evaluates with PoseNet):

    .venv/bin/python bench/bench_unsup.py --learn OUT [--scenes 200] [--train-steps 600]
        [--supervise-rotation] [--set smooth_edge_scale=0.01 ...]

prints validation Abs Rel at pose scale (stabilised by PoseNet's and by the GT rotation) next to
the best constant answer (each image's own median GT depth) and writes ``OUT/<tag>.json``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from timing import samples_per_second  # bench/timing.py

from stillbox_gen.world.geometry import intrinsics_from_fov, make_transform, so3_exp
from trainer.config import DataConfig, OptimConfig
from trainer.data.sequences import SequenceBatch
from trainer.loop import build_optimizer
from trainer.methods import run_config
from trainer.methods.unsupervised import UnsupervisedMethod, UnsupervisedOptions


def fake_batch(B: int, N: int, size: int, device: torch.device, seed: int = 0) -> SequenceBatch:
    rng = np.random.default_rng(seed)
    K = intrinsics_from_fov(size, size, 90.0)
    poses = np.stack([np.stack([make_transform(so3_exp(rng.normal(size=3) * 0.02 * k),
                                               np.array([0.0, 0.0, 0.1 * k])) for k in range(N)])
                      for _ in range(B)])
    tgt = rng.integers(0, N, size=B)
    ref = (tgt + rng.integers(1, N, size=B)) % N
    t = torch.as_tensor
    return SequenceBatch(
        imgs=t(rng.integers(0, 256, size=(B, N, 3, size, size), dtype=np.uint8)).to(device),
        K=t(K, dtype=torch.float32).expand(B, 3, 3).contiguous().to(device),
        poses=t(poses, dtype=torch.float32).to(device),
        has_rotation=torch.ones(B, dtype=torch.bool, device=device),
        has_translation=torch.ones(B, dtype=torch.bool, device=device),
        tgt=t(tgt).to(device), ref=t(ref).to(device), depth=torch.zeros(B, 0, device=device),
        key=torch.zeros(B, 3, dtype=torch.int64, device=device))


def bench(size: int, N: int, B: int, steps: int, device: torch.device, sup: bool) -> float:
    cfg = run_config(method="unsupervised", data=DataConfig(root="unused"),
                    options=UnsupervisedOptions(seq_length=N, supervise_rotation=sup))
    method = UnsupervisedMethod()
    torch.manual_seed(0)
    models = {k: m.to(device).train() for k, m in method.build_models(cfg).items()}
    params = [p for m in models.values() for p in m.parameters()]
    opt = build_optimizer(params, OptimConfig(lr=2e-4), device)
    batch = fake_batch(B, N, size, device)

    def step():
        loss, _ = method.training_step(models, batch, cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return samples_per_second(step, steps, B, device, warmup=2)


def learning_check(a) -> None:
    import json
    import subprocess
    import sys
    from pathlib import Path

    from trainer.config import ModelConfig, TrainConfig
    from trainer.data.sequences import StillboxSequences
    from trainer.eval.posenet import evaluate_posenet_checkpoint, format_posenet_table
    from trainer.loop import fit
    from trainer.metrics import MetricAccumulator, scaled_metrics

    out = Path(a.learn)
    if not (out / "data" / "dataset.json").is_file():
        subprocess.run([sys.executable, "-m", "stillbox_gen", "generate", "--preset",
                        a.preset, "--scenes", str(a.scenes), "--frames", str(a.frames_per_scene),
                        "--scenes-per-shard", "10", "--seed", str(a.seed),
                        "--max-heading", str(a.max_heading),
                        "--out", str(out / "data"), "--quiet", "--workers", "1"], check=True)
    root = out / "data" / "64"
    sets = dict(kv.split("=", 1) for kv in a.set)
    opts = UnsupervisedOptions(supervise_rotation=a.supervise_rotation,
                               supervise_translation=a.supervise_translation,
                               **{k: type(getattr(UnsupervisedOptions(), k))(v)
                                  for k, v in sets.items()})
    tag = "sup_rot" if a.supervise_rotation else "unsup"
    tag += "_sup_trans" if a.supervise_translation else ""
    tag += "".join(f"_{k}{v}" for k, v in sets.items()) + ("_init" if a.init else "")
    tag += "_freezebn" if a.freeze_bn else ""
    cfg = run_config(method="unsupervised", data=DataConfig(root=str(root), workers=0),
                    init=str(Path(a.init).resolve()) if a.init else None,
                    optim=OptimConfig(lr=a.lr), options=opts,
                    model=ModelConfig(freeze_bn=a.freeze_bn),
                    train=TrainConfig(max_steps=a.train_steps, batch_size=a.batch,
                                      val_every=max(1, a.train_steps // 5),
                                      ckpt_every=max(1, a.train_steps // 5),
                                      log_every=50, image_every=0, threads=a.threads or 0,
                                      device=a.device)).validate()
    t0 = time.perf_counter()
    fit(cfg, out / tag)
    train_s = time.perf_counter() - t0
    res = evaluate_posenet_checkpoint(out / tag / "last.pt", root, "val", device=a.device)
    # DepthNet alone on GT-stabilised (i, i + 3) pairs, for the run and for its --init
    from trainer.eval.evaluate import evaluate

    pairs = {"run": evaluate(out / tag / "last.pt", root, "val", stabilize="on")}
    if a.init:
        pairs["init"] = evaluate(a.init, root, "val", stabilize="on")
    res["depthnet_pairs_pose_scale"] = {k: v["pose_scale"] for k, v in pairs.items()}
    # best constant: each target's own median valid GT depth (it even knows the scale)
    acc = MetricAccumulator()
    ds = StillboxSequences(root, "val", opts.seq_length, opts.frame_gap, with_depth=True)
    for i in range(len(ds)):
        s = ds[i]
        gt = s.depth[int(s.tgt), 0][None].double()
        for r in range(opts.seq_length):
            if r == int(s.tgt):
                continue
            T = np.linalg.inv(s.poses[r].double().numpy()) @ s.poses[int(s.tgt)].double().numpy()
            disp = torch.tensor([np.linalg.norm(T[:3, 3])])
            acc.add(scaled_metrics(torch.ones_like(gt), gt, disp,  # median GT everywhere
                                   scales=("gt_scale",))["gt_scale"])
    res["constant_median"] = acc.result()
    res["train_seconds"], res["steps"], res["options"] = train_s, a.train_steps, vars(opts)
    (out / f"{tag}.json").write_text(json.dumps(res, indent=2, default=str))
    print(format_posenet_table(res))
    c = res["constant_median"]
    print(f"constant (each target's median GT): Abs Rel {c['abs_rel']:.3f}, RMSE log "
          f"{c['rmse_log']:.3f}, a1 {c['a1']:.3f}, RMSE {c['rmse']:.3f}")
    for k, v in res["depthnet_pairs_pose_scale"].items():
        print(f"DepthNet alone, GT-stabilised (i, i+3) pairs, pose scale, {k}: Abs Rel "
              f"{v['abs_rel']:.3f}, a1 {v['a1']:.3f}")
    print(f"{tag}: {a.train_steps} steps in {train_s:.0f} s; Abs Rel pose scale "
          f"{res['depth']['stab_posenet/pose_scale']['abs_rel']:.3f} (PoseNet stab), "
          f"{res['depth']['stab_gt/pose_scale']['abs_rel']:.3f} (GT stab); constant "
          f"{res['constant_median']['abs_rel']:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[64])
    ap.add_argument("--frames", type=int, nargs="+", default=[3, 5])
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = default)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--supervise-rotation", action="store_true")
    ap.add_argument("--supervise-translation", action="store_true",
                    help="learning check: warp with the GT translation direction (isolates "
                         "DepthNet's photometric learning from PoseNet's)")
    ap.add_argument("--max-heading", type=float, default=180.0,
                    help="learning check: generate motion within this angle of +z (degrees)")
    ap.add_argument("--learn", help="run the learning check in this folder instead")
    ap.add_argument("--scenes", type=int, default=200)
    ap.add_argument("--preset", default="stillbox-rot", help="learning check: dataset preset")
    ap.add_argument("--frames-per-scene", type=int, default=10,
                    help="learning check: frames per generated scene")
    ap.add_argument("--train-steps", type=int, default=600)
    ap.add_argument("--lr", type=float, default=2e-4)
    ap.add_argument("--set", nargs="*", default=[], help="option=value (UnsupervisedOptions)")
    ap.add_argument("--init", help="learning check: start from this checkpoint (e.g. a "
                                   "supervised run on other data: the paper's S -> K recipe)")
    ap.add_argument("--freeze-bn", action="store_true",
                    help="learning check: DepthNet BatchNorm on running statistics")
    ap.add_argument("--seed", type=int, default=0, help="learning check: dataset seed (use "
                                                          "one the --init run never saw)")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    if a.learn:
        return learning_check(a)
    dev = torch.device(a.device)
    print(f"device {dev}, torch {torch.__version__}, threads {torch.get_num_threads()}, "
          f"batch {a.batch}, supervise_rotation {a.supervise_rotation}")
    print(f"{'size':>6}{'N':>4}{'samples/s':>12}{'ms/step':>10}")
    for size in a.sizes:
        for N in a.frames:
            sps = bench(size, N, a.batch, a.steps, dev, a.supervise_rotation)
            print(f"{size:>6}{N:>4}{sps:>12.1f}{1000 * a.batch / sps:>10.1f}", flush=True)


if __name__ == "__main__":
    main()
