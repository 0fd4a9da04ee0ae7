"""Checkpoints: every model of a method + the run config (+ optimiser state for resuming).

Format (``torch.save`` of plain containers, loadable with ``weights_only=True``)::

    {"format": 1, "method": str, "config": RunConfig.to_dict(), "step": int,
     "best": float, "models": {name: state_dict}, "optimizer": ..., "scheduler": ...}

State dicts are saved unwrapped; loading strips ``module.`` (DataParallel / DDP) and
``_orig_mod.`` (torch.compile) prefixes, so checkpoints from any of those load into a bare model.
Also accepted: ``{"state_dict": ...}`` (the 2017 DepthNet code) or a bare DepthNet state dict.

A run's ``last.pt`` holds the optimiser and schedule state (``--resume``: Adam's two moments
make it three times the weights, ~124 MB for DepthNet); ``best.pt`` and the files written by
``stillbox-train export-weights`` have ``optimizer``/``scheduler`` = None (~41 MB), which is all
that ``eval``, ``infer`` and ``--init`` read.

Never a NaN or an infinity (docs/safety.md): :func:`save_checkpoint` refuses to write a
checkpoint whose weights or optimiser state hold one (:class:`trainer.errors.NonFiniteError`),
and :func:`load_checkpoint` refuses to read one (CheckpointError: ``eval``, ``infer``,
``fit --init`` / ``--resume`` and the studies' ``--checkpoint`` exit 2 with one line).
"""

from __future__ import annotations

import os
import pickle
import warnings
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn

from .config import RunConfig
from .errors import NonFiniteError
from .finite import first_non_finite
from .methods import config_from_dict

FORMAT = 1
_PREFIXES = ("module.", "_orig_mod.")


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or does not fit the models (one-line message)."""


def unwrap(model: nn.Module) -> nn.Module:
    """The bare model inside DataParallel / DDP / torch.compile wrappers."""
    while hasattr(model, "module") or hasattr(model, "_orig_mod"):
        model = getattr(model, "module", None) or model._orig_mod
    return model


def clean_state_dict(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Strip wrapper prefixes (``module.``, ``_orig_mod.``, possibly nested) from keys."""
    out = {}
    for k, v in sd.items():
        changed = True
        while changed:
            changed = False
            for p in _PREFIXES:
                if k.startswith(p):
                    k, changed = k[len(p):], True
        out[k] = v
    return out


def save_checkpoint(path: str | Path, *, cfg, models: dict[str, nn.Module], step: int,
                    best: float = float("inf"), optimizer=None, scheduler=None,
                    extra: dict[str, Any] | None = None) -> None:
    """Write atomically (temp file + rename): a kill mid-save never leaves a broken file.
    NonFiniteError (nothing written) when a weight or an optimiser-state tensor is not finite."""
    path = Path(path)
    state = {
        "format": FORMAT,
        "method": cfg.method,
        "config": cfg.to_dict(),
        "step": int(step),
        "best": float(best),
        "models": {n: unwrap(m).state_dict() for n, m in models.items()},
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "extra": extra or {},
    }
    bad = first_non_finite(_named_tensors(state))
    if bad is not None:
        raise NonFiniteError(f"refusing to write {path}: {bad} holds NaN or inf")
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        torch.save(state, tmp)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as e:  # a full disk: torch's zip writer says RuntimeError
        tmp.unlink(missing_ok=True)  # never a half-written temp file left behind
        raise OSError(f"cannot write checkpoint {path}: {_first_line(e)} (is the disk "
                      "full?)") from None


def _first_line(e: BaseException) -> str:
    lines = [ln for ln in str(e).splitlines() if ln.strip()]
    return lines[0].strip() if lines else type(e).__name__


def _named_tensors(state: dict[str, Any]):
    """``(name, tensor)`` of a checkpoint's weights (``models.<model>.<key>``) and of its
    optimiser state (``optimizer.state.<param index>.<key>``), for the finite check."""
    for model, sd in state["models"].items():
        for k, v in sd.items():
            yield f"models.{model}.{k}", v
    opt = state.get("optimizer") or {}
    for i, per_param in (opt.get("state") or {}).items():
        for k, v in per_param.items():
            yield f"optimizer.state.{i}.{k}", v


def export_weights(src: str | Path, dst: str | Path) -> tuple[int, int]:
    """Write ``src`` to ``dst`` without optimiser / scheduler state (format, method, config,
    step, best and the models stay: enough for eval, infer and ``--init``, not ``--resume``).
    Returns (bytes of src, bytes of dst)."""
    state = load_checkpoint(src)
    state["optimizer"] = state["scheduler"] = None
    tmp = Path(dst).with_name(f".{Path(dst).name}.tmp{os.getpid()}")
    torch.save(state, tmp)
    os.replace(tmp, dst)
    return Path(src).stat().st_size, Path(dst).stat().st_size


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint into our format (see module doc); CheckpointError if unusable."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        with warnings.catch_warnings():  # e.g. "pickle protocol 4": the refusal says enough
            warnings.simplefilter("ignore")
            raw = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means "not a checkpoint"
        lines = [ln.strip() for ln in str(e).strip().splitlines() if ln.strip()] or [""]
        # torch's weights_only refusal is an essay: keep its one informative line
        first = next((ln for ln in lines if "GLOBAL" in ln or "Unsupported" in ln), lines[0])
        first = first.removeprefix("WeightsUnpickler error: ")[:160]
        if isinstance(e, pickle.UnpicklingError) and "GLOBAL" in first:
            raise CheckpointError(f"refused checkpoint {path}: it holds Python objects other "
                                  f"than weights, not loaded as it could run code ({first})"
                                  ) from None
        raise CheckpointError(f"cannot read checkpoint {path} (truncated, corrupt or not a "
                              f"checkpoint): {type(e).__name__}: {first}") from None
    if isinstance(raw, dict) and "models" in raw and "config" in raw:
        if not (isinstance(raw["models"], dict) and isinstance(raw["config"], dict)
                and all(_is_state_dict(sd) for sd in raw["models"].values())
                and isinstance(raw.get("step", 0), int)
                and isinstance(raw.get("best", 0.0), (int, float))):
            raise CheckpointError(f"{path} is a malformed stillbox checkpoint")
        raw["models"] = {n: clean_state_dict(sd) for n, sd in raw["models"].items()}
        _refuse_non_finite(path, raw)
        return raw
    sd = raw.get("state_dict", raw) if isinstance(raw, dict) else None
    if not _is_state_dict(sd):
        raise CheckpointError(f"{path} is not a stillbox or DepthNet checkpoint")
    sd = clean_state_dict(sd)
    _refuse_non_finite(path, {"models": {"depthnet": sd}})
    bn = any("running_mean" in k for k in sd)
    config = {"method": "supervised", "model": {"batch_norm": bn}}  # the 2017 method's net
    return {"format": 0, "method": "supervised", "config": config, "step": 0,
            "best": float("inf"), "models": {"depthnet": sd}, "optimizer": None,
            "scheduler": None, "extra": {}}


def _refuse_non_finite(path: Path, state: dict[str, Any]) -> None:
    """CheckpointError (one line) when a weight of ``state`` is NaN or inf (a diverged run)."""
    bad = first_non_finite((f"{m}.{k}", v) for m, sd in state["models"].items()
                           for k, v in sd.items())
    if bad is not None:
        raise CheckpointError(f"refused checkpoint {path}: {bad} holds NaN or inf (the run "
                              "diverged; train again with --fp32 or a lower --lr)")


def _is_state_dict(sd: Any) -> bool:
    return isinstance(sd, dict) and all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                        for k, v in sd.items())


def load_models(state: dict[str, Any], models: dict[str, nn.Module], strict: bool = True,
                only: tuple[str, ...] | None = None) -> list[str]:
    """Load ``state["models"]`` into ``models`` (wrapped or not). Returns the names loaded.
    ``only`` restricts to some names (e.g. ``("depthnet",)`` for evaluation)."""
    loaded = []
    for name, model in models.items():
        if only is not None and name not in only:
            continue
        if name not in state["models"]:
            if strict:
                raise CheckpointError(f"checkpoint has no model {name!r} "
                                      f"(has {sorted(state['models'])})")
            continue
        try:
            unwrap(model).load_state_dict(state["models"][name], strict=True)
        except RuntimeError as e:
            first = str(e).strip().splitlines()[0]
            raise CheckpointError(f"model {name!r} does not fit the checkpoint: {first}") from None
        loaded.append(name)
    return loaded


def config_from_checkpoint(state: dict[str, Any]) -> RunConfig:
    """The run config saved in a checkpoint (validated; options filled, see trainer.config)."""
    return config_from_dict(state["config"])
