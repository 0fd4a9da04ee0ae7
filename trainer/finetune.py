"""Starting from a pretrained checkpoint (``fit --init``) and fine-tuning it without wrecking it.

Why (docs/transfer.md, "Why each part"): a DepthNet pretrained on synthetic scenes and fine-tuned on
other footage by the unsupervised method is driven by the pose network's translations. With a
pose network that starts from random weights, or that has not yet adapted to the new footage,
the photometric loss is minimised by moving the depth far away (measured: Abs Rel 0.499 -> 10.2).
Three controls, all off by default (old runs train exactly as before):

- ``--init CKPT`` loads EVERY model the checkpoint has and the run builds (a D+O checkpoint of
  the unsupervised method: DepthNet and PoseNet), exactly (strict state dicts, BatchNorm
  statistics included); fit says once which models came from the checkpoint and which start
  from random weights (:func:`init_models`);
- ``--warmup-posenet N``: the first N steps train every model but DepthNet, which stays frozen
  and in eval mode (its BatchNorm on the running statistics: the depth the photometric loss
  sees is the depth the evaluation sees) (:func:`apply_phase`, :func:`drop_frozen_grads`);
- ``--depthnet-lr-scale S``: DepthNet's learning rate is ``lr * S`` (:func:`param_groups`).

``--freeze-bn`` (trainer.config.ModelConfig) keeps DepthNet's BatchNorm on its running
statistics for the whole run.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch.nn as nn

from .checkpoint import load_checkpoint, load_models, unwrap

DEPTHNET = "depthnet"


def init_models(models: dict[str, nn.Module], path: str | Path,
                say: Callable[[str], None] = print) -> list[str]:
    """Load every model of checkpoint ``path`` that ``models`` has (strict state dicts;
    CheckpointError, one line, when a model does not fit). Says which models were loaded and
    which start from random weights. Returns the names loaded."""
    state = load_checkpoint(path)
    loaded = load_models(state, models, strict=False)
    fresh = [n for n in models if n not in loaded]
    line = (f"fit: --init {path}: {', '.join(loaded) or 'no model'} from the checkpoint "
            f"(step {int(state.get('step', 0))} of a {state.get('method', '?')} run)")
    if fresh:
        line += f"; {', '.join(fresh)} from random weights (not in the checkpoint)"
    say(line)
    return loaded


def param_groups(models: dict[str, nn.Module], optim) -> list:
    """The optimiser's parameters: one flat list (as before) unless
    ``optim.depthnet_lr_scale != 1``, then two groups, DepthNet's at ``lr * scale``."""
    trainable = {n: [p for p in m.parameters() if p.requires_grad] for n, m in models.items()}
    if optim.depthnet_lr_scale == 1.0 or DEPTHNET not in models:
        return [p for ps in trainable.values() for p in ps]
    rest = [p for n, ps in trainable.items() if n != DEPTHNET for p in ps]
    groups = [{"params": trainable[DEPTHNET], "lr": optim.lr * optim.depthnet_lr_scale}]
    return groups + ([{"params": rest, "lr": optim.lr}] if rest else [])


def in_warmup(step: int, optim) -> bool:
    """Whether optimiser step ``step`` (0-based) is one of the PoseNet-only warm-up steps."""
    return step < optim.warmup_posenet


def apply_phase(models: dict[str, nn.Module], step: int, cfg,
                set_train_mode: Callable) -> None:
    """Before step ``step``: during the warm-up DepthNet is in eval mode (frozen, BatchNorm on
    its running statistics); on the first step after it, every model back in train mode."""
    if DEPTHNET not in models or cfg.optim.warmup_posenet == 0:
        return
    if in_warmup(step, cfg.optim):
        unwrap(models[DEPTHNET]).eval()
    elif step == cfg.optim.warmup_posenet:
        set_train_mode(models, cfg)


def drop_frozen_grads(models: dict[str, nn.Module], step: int, optim) -> None:
    """During the warm-up: DepthNet's gradients -> None, so the optimiser skips its weights
    (Adam leaves parameters without a gradient untouched, moments included)."""
    if DEPTHNET in models and in_warmup(step, optim):
        for p in models[DEPTHNET].parameters():
            p.grad = None
