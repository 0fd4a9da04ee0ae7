"""The training loop: :func:`fit` reads top to bottom; the method supplies models, data, steps.

Distributed: launched by ``torchrun`` (env ``WORLD_SIZE`` > 1) it joins a process group (NCCL on
CUDA, gloo on CPU), wraps each trainable model in DDP, gives each rank its own slice of the data
stream (:class:`trainer.data.pairs.StepSampler`), and only rank 0 validates and writes files.
``batch_size`` is per process.

Precision (:mod:`trainer.precision`): ``--bf16`` / ``--channels-last`` left unset are decided
for the device and the method when the run starts, recorded in ``RUN/config.json`` and printed
on the run's first lines; with bf16, a start-up probe of torch's bf16 convolution gradient
decides whether the smallest convolutions run in fp32.

Failures (docs/safety.md): a data error (a corrupt or invalid file: ``DatasetError``, one line
naming it) or an interrupt saves ``last.pt`` first when a step was taken, so ``--resume``
continues from there; a resumed run drops ``metrics.csv`` rows logged after its checkpoint;
temp files of checkpoints a killed run was writing are removed. Ground-truth pixels that are
NaN/inf are left out of the loss and reported once on stderr with their count. A NaN or inf
in a gradient or weight (checked after every step) or in the loss stops the run at once with
:class:`trainer.errors.NonFiniteError` (``stillbox-train`` exit code 3), before anything is
saved: ``last.pt`` and ``best.pt`` keep the last good weights.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn as nn

from stillbox_gen.core.progress import ProgressLines
from stillbox_gen.core.safepath import remove_stale
from stillbox_gen.dataset.index import DatasetError

from .checkpoint import CheckpointError, load_checkpoint, load_models, save_checkpoint, unwrap
from .config import RunConfig
from .data.pairs import batch_to, eval_loader
from .data.restarting import RestartingLoader, RestartingPasses
from .data.streaming import is_stream, make_train_loader, train_datasets
from .device import resolve_device
from .ema import WeightEMA
from .errors import ConfigError, NonFiniteError
from .feed import resolve_workers
from .finetune import apply_phase, init_models, param_groups
from .logging_utils import RunLogger, write_curves
from .methods import get_method
from .metrics import JOINT_DEPTH_SCORE, joint_depth_score
from .optimizers import build_optimizer
from .precision import apply_fast_path_guard, describe, resolve_fast_path
from .run_paths import write_run_config
from .schedule import BudgetClock, lr_factor
from .step import FiniteGuard, train_step

# ----------------------------------------------------------------------------- setup helpers


def init_distributed(device_name: str) -> tuple[int, int, int]:
    """(rank, world_size, local_rank); joins the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, 0
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() and device_name != "cpu"
    if not dist.is_initialized():
        dist.init_process_group("nccl" if use_cuda else "gloo")
    return rank, world, local


def _progress(total: int, initial: int, enabled: bool):
    """tqdm bar on an interactive terminal (rank 0), silent otherwise."""
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, disable=not (enabled and sys.stderr.isatty()),
                dynamic_ncols=True, unit="step")


# ----------------------------------------------------------------------------- validation


def set_train_mode(models: dict[str, nn.Module], cfg: RunConfig) -> None:
    """Every model in train mode, except DepthNet's BatchNorm layers with
    ``cfg.model.freeze_bn`` (they keep normalising with, and no longer update, their running
    statistics; their affine weights still train)."""
    for m in models.values():
        m.train()
    if cfg.model.freeze_bn and "depthnet" in models:
        for mod in unwrap(models["depthnet"]).modules():
            if isinstance(mod, nn.modules.batchnorm._BatchNorm):
                mod.eval()


@torch.no_grad()
def validate(method, models: dict[str, nn.Module], loader, cfg: RunConfig,
             device: torch.device, want_images: bool = False):
    """Mean of ``method.validation_step`` over the loader (NaN-skipping), with
    :func:`trainer.metrics.joint_depth_score` where it has depth metrics, plus images of the
    first batch. Models are unwrapped and in eval mode here; train mode is restored."""
    bare = {n: unwrap(m) for n, m in models.items()}
    for m in bare.values():
        m.eval()
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    images = {}
    for k, batch in enumerate(loader):
        batch = batch_to(batch, device)
        for key, v in method.validation_step(bare, batch, cfg).items():
            v = v.double().cpu().numpy()
            ok = np.isfinite(v)
            sums[key] = sums.get(key, 0.0) + float(v[ok].sum())
            counts[key] = counts.get(key, 0) + int(ok.sum())
        if k == 0 and want_images:
            images = method.visualize(bare, batch, cfg)
    set_train_mode(bare, cfg)
    results = {k: sums[k] / counts[k] if counts[k] else float("nan") for k in sums}
    joint = joint_depth_score(results)  # from the means: a product of means, not a mean
    if joint is not None:
        results[JOINT_DEPTH_SCORE] = joint
    return results, images


# ----------------------------------------------------------------------------- fit


def fit(cfg: RunConfig, run_dir: str | Path, resume: bool = False) -> dict[str, float]:
    """Train ``cfg.method`` for ``cfg.train.max_steps`` steps, writing ``run_dir``:
    ``config.json``, ``last.pt`` (every ``ckpt_every`` steps and at the end), ``best.pt``
    (lowest validation ``method.best_metric``), ``metrics.csv``, ``tb/`` (scalars, images, the
    config as text, hparams with the last validation results) and, at the end, ``curves.png``.
    With ``train.time_budget_min`` the run also stops (validating and writing both checkpoints
    as at its last step) once it has trained that long, across resumes; the LR schedule is
    fitted to whichever limit ends it (:mod:`trainer.schedule`). With ``optim.ema_decay``,
    validation and the checkpoints' ``models`` are the EMA weights (:mod:`trainer.ema`).
    Progress: a tqdm bar on a terminal, plain lines on stdout when it is not one (every
    ``train.progress_every`` seconds). With ``resume``,
    continues from ``run_dir/last.pt`` (models, optimiser, schedule, data stream position).
    Returns the last validation results (rank 0; other ranks get {})."""
    run_dir = Path(run_dir)
    rank, world, local = init_distributed(cfg.train.device)
    device = resolve_device(cfg.train.device, local)
    # bf16 / channels_last "auto" decided for this device and method; config.json records it
    train_cfg, precision_why = resolve_fast_path(cfg.train, device, cfg.method)
    cfg = cfg.replace(train=train_cfg)
    t = cfg.train
    if t.threads:
        torch.set_num_threads(t.threads)
    elif world > 1 and device.type == "cpu":
        torch.set_num_threads(1)  # ranks share the cores: oversubscription costs 3-11x
    is_main = rank == 0

    # ---- models, optimiser, schedule (same init on every rank; DDP also broadcasts)
    method = get_method(cfg.method)

    notes: list[str] = []  # said once, after the run's first line (rank 0, new runs)

    def say(line: str) -> None:
        if is_main and not resume:
            notes.append(line)

    if hasattr(method, "resolve_config"):  # e.g. the supervised --stabilize auto (said once)
        cfg = method.resolve_config(cfg, say=say)
    torch.manual_seed(t.seed)
    models = method.build_models(cfg)
    if cfg.init and not resume:  # a resumed run's own last.pt replaces them anyway
        init_models(models, cfg.init, say=say)
    for m in models.values():
        m.to(device)
        if t.channels_last:
            m.to(memory_format=torch.channels_last)
    # with bf16: the kernel probe, and the smallest convolutions in fp32 where it fails
    precision = [f"fit: {describe(t, precision_why)}"]
    if line := apply_fast_path_guard(models, t, device):
        precision.append(f"fit: {line}")
    optimizer = build_optimizer(param_groups(models, cfg.optim), cfg.optim, device)
    clock = BudgetClock(t.time_budget_min * 60.0)  # --time-budget: the schedule fits it
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, cfg.optim, t.schedule_steps or t.max_steps,
                                        clock.fraction()))
    ema = WeightEMA(models, cfg.optim.ema_decay) if cfg.optim.ema_decay > 0 else None
    start_step, best = 0, float("inf")
    if resume and (run_dir / "last.pt").is_file():
        state = load_checkpoint(run_dir / "last.pt", map_location=device)
        extra = _load_trained_weights(state, models, ema)
        clock.already_s = float(extra.get("train_seconds", 0.0))
        if state.get("optimizer") is None:
            raise CheckpointError(f"{run_dir / 'last.pt'} holds weights only (no optimiser "
                                  "state): it cannot be resumed; start a run with --init")
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start_step, best = int(state["step"]), float(state["best"])
        # best.pt was picked on another metric (runs saved before the metric was recorded
        # picked on Abs Rel): the next validation replaces it
        if extra.get("best_metric", "abs_rel") != method.best_metric:
            best = float("inf")
    if world > 1:
        models = {n: _ddp(m, device) for n, m in models.items()}

    # ---- data (a folder, or scenes rendered on the fly: --data stream:PRESET)
    if resume and cfg.data.workers is None and is_stream(cfg.data.root):
        raise ConfigError("data.workers is auto in a resumed stream run: give the count it "
                          "started with (its RUN/config.json holds it)")
    train_ds, val_ds = train_datasets(method, cfg)
    # --workers auto: decided once (a stream: a short calibration, said once) and saved in
    # config.json, so --resume and --config keep the stream's batch order (trainer.feed)
    optim_cfg = cfg.optim
    cfg = resolve_workers(cfg, method, models, train_ds, device,
                          lambda ms: build_optimizer(param_groups(ms, optim_cfg), optim_cfg,
                                                     device), say=say, rank=rank, world=world)
    pin = device.type == "cuda"
    loader = RestartingLoader(lambda start: iter(make_train_loader(  # survives dead workers
        train_ds, t.batch_size, cfg.data.workers, t.seed, rank, world, start, pin)), start_step)
    val_loader = RestartingPasses(eval_loader(  # each validation pass survives them too
        val_ds, t.batch_size, cfg.data.workers, pin), "validation loader") if is_main else None

    # ---- outputs (rank 0 only)
    if is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        remove_stale(run_dir, ".*.pt.tmp*")  # checkpoints a killed run was writing
        write_run_config(cfg, run_dir)  # paths absolute and relative to the run (run_paths)
    logger = RunLogger(run_dir, enabled=is_main, keep_until=start_step)
    logger.text("config", f"```json\n{cfg.to_json()}```")
    if is_main:
        tb = (f"TensorBoard: tensorboard --logdir {logger.tb_dir}" if logger.tb_dir
              else "TensorBoard not installed: metrics.csv only")
        span = (f"from step {start_step}, time budget {t.time_budget_min:g} min, at most "
                f"{t.max_steps} steps" if t.time_budget_min else
                f"steps {start_step}..{t.max_steps}")
        print(f"fit: {cfg.method} run in {run_dir} ({span}); {tb}", flush=True)
        for line in precision + notes:  # --stabilize auto, --init (finetune.init_models)
            print(line, flush=True)
    # progress in steps, or in seconds of the time budget (its end is when the run ends)
    budget_s = int(clock.budget_s)
    total, done0 = (budget_s, int(clock.already_s)) if budget_s else (t.max_steps, start_step)
    bar = _progress(total, done0, is_main)
    lines = ProgressLines("fit", total, "s of budget" if budget_s else "steps", initial=done0,
                          interval=t.progress_every, enabled=None if is_main else False)
    status = ""  # the last logged loss and speed, for the progress lines

    def checkpoint(path: Path, step: int, weights_only: bool = False) -> None:
        """last.pt: everything --resume needs; best.pt (weights_only): no optimiser state,
        a third of the size, all that eval, infer and --init read. With EMA, ``models`` are
        the averaged weights and last.pt also holds the trained ones (trainer.ema)."""
        extra = {"train_seconds": clock.elapsed(), "best_metric": method.best_metric}
        if ema is not None and not weights_only:
            extra["raw_models"] = {n: unwrap(m).state_dict() for n, m in models.items()}
        save_checkpoint(path, cfg=cfg, models=ema.models if ema else models, step=step,
                        best=best, optimizer=None if weights_only else optimizer,
                        scheduler=None if weights_only else scheduler, extra=extra)

    results: dict[str, float] = {}
    step = start_step
    guard = FiniteGuard(models)  # after every step: one fused check of grads and weights
    saved = {"last.pt": start_step if resume else None, "best.pt": None}
    _sigterm_as_interrupt()
    tick, seen = time.perf_counter(), 0
    invalid, warned = torch.zeros((), dtype=torch.int64, device=device), False
    clock.start()
    end = _budget_spent(clock, world, device)  # a resumed run whose budget is already spent
    try:
        set_train_mode(models, cfg)
        while step < t.max_steps and not end:
            apply_phase(models, step, cfg, set_train_mode)  # --warmup-posenet: DepthNet frozen
            batch = batch_to(next(loader), device)
            loss, logs = train_step(method, models, batch, cfg, optimizer, device, step, guard)
            if ema is not None:
                ema.update(models, step + 1)
            scheduler.step()
            step += 1
            end = step == t.max_steps or _budget_spent(clock, world, device)
            seen += t.batch_size * world
            if budget_s:
                now_s = min(budget_s, int(clock.elapsed()))
                bar.update(now_s - bar.n)
                lines.update(extra=", ".join(filter(None, (f"step {step}", status))), done=now_s)
            else:
                bar.update(1)
                lines.update(1, status)
            if "invalid_depth_px" in logs:
                invalid += logs["invalid_depth_px"]  # stays on the device: no sync per step

            if step % t.log_every == 0 or end:
                loss_value = float(loss.detach())
                if not math.isfinite(loss_value):
                    raise NonFiniteError(f"step {step}: the loss is {loss_value}")
                now = time.perf_counter()
                scalars = {f"train/{k}": float(v) for k, v in logs.items()}
                scalars["train/lr"] = optimizer.param_groups[-1]["lr"]  # not DepthNet's scaled
                scalars["train/samples_per_s"] = seen / max(now - tick, 1e-9)
                tick, seen = now, 0
                logger.scalars(step, scalars)
                bar.set_postfix(loss=f"{loss_value:.3f}")
                status = f"loss {loss_value:.4g}, {scalars['train/samples_per_s']:.0f} samples/s"
                if not warned and is_main and int(invalid) > 0:
                    warned = True
                    print(f"warning: {int(invalid)} ground-truth depth pixels in the first "
                          f"{step} steps were NaN/inf: left out of the loss (said once; "
                          "stillbox-gen verify lists the files)", file=sys.stderr)

            if is_main and (step % t.val_every == 0 or end):
                imgs = t.image_every > 0 and (step % t.image_every == 0 or end)
                results, images = validate(method, ema.models if ema else models, val_loader,
                                           cfg, device, imgs)
                logger.scalars(step, {f"val/{k}": v for k, v in results.items()})
                print(validation_line(step, results, method.best_metric), flush=True)
                logger.images(step, {f"val/{k}": v for k, v in images.items()})
                score = results.get(method.best_metric, float("nan"))
                if math.isfinite(score) and score < best:
                    best = score
                    checkpoint(run_dir / "best.pt", step, weights_only=True)
                    saved["best.pt"] = step
            if is_main and (step % t.ckpt_every == 0 or end):
                checkpoint(run_dir / "last.pt", step)
                saved["last.pt"] = step
        if world > 1:
            dist.barrier()  # rank 0 may still be validating / saving
    except NonFiniteError as e:  # nothing saved: the checkpoints keep the last good weights
        raise NonFiniteError(_non_finite_line(e, run_dir, saved, cfg)) from None
    except (KeyboardInterrupt, DatasetError):  # Ctrl-C, SIGTERM, a corrupt data file
        if is_main and step > start_step:
            checkpoint(run_dir / "last.pt", step)  # resumable from exactly here
        raise
    finally:
        bar.close()
        lines.close(status)
        if results:
            logger.hparams(cfg.to_dict(), results)
        logger.close()
        if is_main and step > start_step:
            write_curves(run_dir / "metrics.csv", run_dir / "curves.png", method.best_metric)
        if world > 1 and dist.is_initialized():
            dist.destroy_process_group()
    return results


def _non_finite_line(e: NonFiniteError, run_dir: Path, saved: dict, cfg: RunConfig) -> str:
    """The one line of a run stopped on a non-finite value: where, what was kept, what to try."""
    kept = ", ".join(f"{name} holds step {s}" for name, s in saved.items() if s is not None)
    kept = f"nothing saved since; {kept}" if kept else "no checkpoint was written"
    fast = "--fp32, " if cfg.train.bf16 else ""
    return (f"fit stopped at {e} ({run_dir}: {kept}); try {fast}a lower --lr (this run: "
            f"{cfg.optim.lr:g}) or --grad-clip")


def _load_trained_weights(state: dict, models: dict[str, nn.Module],
                          ema: WeightEMA | None) -> dict:
    """A resumed run's weights: the trained ones (``extra["raw_models"]`` when the run kept an
    EMA, else ``models``) into ``models``; the EMA from the checkpoint's ``models`` (or from
    the trained weights when the run had none). Returns the checkpoint's ``extra``."""
    extra = state.get("extra") or {}
    raw = extra.get("raw_models")
    load_models({"models": raw} if raw else state, models)
    if ema is not None:
        ema.load_state_dicts(state["models"] if raw else
                             {n: unwrap(m).state_dict() for n, m in models.items()})
    return extra


def _budget_spent(clock: BudgetClock, world: int, device: torch.device) -> bool:
    """Whether the time budget is used up; under DDP rank 0's clock decides for every rank
    (ranks that disagreed would wait for each other forever)."""
    if clock.budget_s <= 0:
        return False
    spent = clock.spent()
    if world > 1:
        flag = torch.tensor([float(spent)], device=device)
        dist.broadcast(flag, 0)
        spent = bool(flag.item())
    return spent


def validation_line(step: int, results: dict[str, float], best_metric: str) -> str:
    """One stdout line per validation: the depth metrics that must be read together (Abs Rel
    rewards shrinking far depths; RMSE and d<1.25 do not), then the rest."""
    first = [k for k in ("abs_rel", "rmse", "a1", "rmse_log") if k in results]
    rest = sorted(k for k in results if k not in first)
    vals = ", ".join(f"{k} {results[k]:.4g}" for k in first + rest)
    return f"val step {step}: {vals} (best.pt: lowest {best_metric})"


def _sigterm_as_interrupt() -> None:
    """SIGTERM (preemption, `kill`) -> KeyboardInterrupt, so last.pt is saved on the way out."""
    if threading.current_thread() is threading.main_thread():
        def handler(signum, frame):
            raise KeyboardInterrupt

        signal.signal(signal.SIGTERM, handler)


def _ddp(model: nn.Module, device: torch.device) -> nn.Module:
    if not any(p.requires_grad for p in model.parameters()):
        return model
    ids = [device.index] if device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=ids)
