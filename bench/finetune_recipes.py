"""Which fine-tune controls keep a pretrained D+O checkpoint sane? (docs/transfer.md, "Why
each part")

    .venv/bin/python bench/finetune_recipes.py --out /tmp/ftr [--pretrain-steps 60] [--steps 10]

Tiny and self-contained: 32 px box scenes (tests/fixtures.write_box_root) as the source, other
box scenes (another seed, slower rotation) exported as footage as the target. Pretrains D+O
(``--supervise-depth --supervise-rotation``, lr 1e-3, batch 4), then fine-tunes it on the
footage ``--steps`` steps with each recipe, and prints the target's Abs Rel (GT median / pose
scale, PoseNet-stabilised, scored by trainer.studies.transfer.score on every target scene) at the
start and after each recipe. The table in docs/transfer.md came from the defaults.
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from fixtures import write_box_root, write_footage_folder  # noqa: E402, I001
from stillbox_gen.dataset.index import open_resolution_root  # noqa: E402
from trainer.methods import run_config  # noqa: E402
from trainer.config import DataConfig, ModelConfig, OptimConfig, TrainConfig  # noqa: E402
from trainer.studies.transfer import score  # noqa: E402
from trainer.loop import fit  # noqa: E402
from trainer.methods.unsupervised import UnsupervisedOptions  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path, help="work folder (replaced)")
    ap.add_argument("--pretrain-steps", type=int, default=60)
    ap.add_argument("--steps", type=int, default=10)
    a = ap.parse_args()
    torch.set_num_threads(1)
    shutil.rmtree(a.out, ignore_errors=True)
    src = write_box_root(a.out / "src", n_scenes=6, n_frames=5, size=32, seed=0)
    tgt = write_box_root(a.out / "tgt", n_scenes=4, n_frames=5, size=32, seed=5, rotation=0.2)
    footage = write_footage_folder(a.out / "footage", tgt)
    tr = TrainConfig(max_steps=a.pretrain_steps, batch_size=4, val_every=10**6, ckpt_every=10**6,
                     image_every=0, device="cpu", threads=1, log_every=10)
    pre = run_config(method="unsupervised", data=DataConfig(root=str(src), workers=0), train=tr,
                    optim=OptimConfig(lr=1e-3),
                    options=UnsupervisedOptions(supervise_depth=True, supervise_rotation=True))
    fit(pre.validate(), a.out / "pretrain")
    rr = open_resolution_root(tgt)
    seqs = rr.sequences("train") + rr.sequences("val")
    ns = argparse.Namespace(device="cpu", batch_size=4)

    def abs_rel(ckpt: Path) -> str:
        r = score(f"x={ckpt}", seqs, ns, ("posenet_stabilized",))["aggregate"]
        r = r["posenet_stabilized"]
        return f"{r['gt_scale']['abs_rel']:.4f} | {r['pose_scale']['abs_rel']:.4f}"

    rows = [("start (the D+O checkpoint)", abs_rel(a.out / "pretrain" / "last.pt"))]
    recipes = {
        "plain `--init`": (ModelConfig(), OptimConfig()),
        "`--freeze-bn`": (ModelConfig(freeze_bn=True), OptimConfig()),
        f"`--freeze-bn --warmup-posenet {a.steps // 2}`":
            (ModelConfig(freeze_bn=True), OptimConfig(warmup_posenet=a.steps // 2)),
        "`--freeze-bn --depthnet-lr-scale 0.1`":
            (ModelConfig(freeze_bn=True), OptimConfig(depthnet_lr_scale=0.1)),
    }
    for i, (name, (model, optim)) in enumerate(recipes.items()):
        cfg = run_config(method="unsupervised", data=DataConfig(root=str(footage), workers=0),
                        model=model, optim=optim,
                        train=dataclasses.replace(tr, max_steps=a.steps, seed=1),
                        init=str(a.out / "pretrain" / "last.pt")).validate()
        fit(cfg, a.out / f"ft{i}")
        rows.append((name, abs_rel(a.out / f"ft{i}" / "last.pt")))
    print(f"\n{a.steps} fine-tune steps after {a.pretrain_steps} D+O steps; target Abs Rel\n")
    print("| fine-tune | GT median | pose scale |\n|---|---|---|")
    for name, v in rows:
        print(f"| {name} | {v} |")


if __name__ == "__main__":
    main()
