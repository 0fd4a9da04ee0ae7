"""Training samples/s streaming (scenes rendered on the fly) vs from disk, at 64 and 128 px.

    .venv/bin/python bench/bench_stream.py --out /tmp/bench_stream [--steps 20] [--json R.json]

For each size: generates (once) the same scenes on disk that the stream renders (preset
``stillbox-rot``: 20 frames, rotation; seed 1), then measures, after a warm-up (worker start,
GL context, first scenes) is excluded:

- ``data``: samples/s of the loader alone (nothing else running): disk (``TrainPairs`` over
  the written files: JPEG decode, .npy) and stream (render + JPEG round trip + pairs), for 1
  and 2 DataLoader workers;
- ``train``: samples/s of supervised training steps (forward, multi-scale L1, backward, fused
  Adam, ``--threads`` torch threads) fed by each loader, and on one fixed in-memory batch
  (the upper bound: what training alone consumes).

``--workers 1 2 auto``: ``auto`` is the count ``fit --workers auto`` picks (trainer.feed: a
calibration of render and step cost, printed with its figures), for the stream rows.

Streaming keeps up when ``train(stream)`` is close to ``train(fixed batch)``. Because
wall-clock rates on a shared machine depend on what else runs, ``--cpu-cost`` also measures
CPU seconds (``time.process_time``, in one process, one torch thread) per sample: of
rendering a streamed sample, of loading one from disk and of one training step; their ratio
is the number of render cores one training core needs, whatever the load. Prints a table,
optionally JSON. CPU numbers: docs/studies.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import torch  # noqa: E402

from stillbox_gen.core.presets import preset_config  # noqa: E402
from stillbox_gen.run import run_generation  # noqa: E402
from trainer.config import DataConfig, RunConfig, TrainConfig  # noqa: E402
from trainer.data.pairs import TrainPairs, batch_to, load_sequences  # noqa: E402
from trainer.data.streaming import make_train_loader, train_datasets  # noqa: E402
from trainer.device import resolve_device  # noqa: E402
from trainer.feed import resolve_workers  # noqa: E402
from trainer.finetune import param_groups  # noqa: E402
from trainer.loop import build_optimizer  # noqa: E402
from trainer.methods import get_method, run_config  # noqa: E402
from trainer.methods.supervised import SupervisedMethod, SupervisedOptions  # noqa: E402

PRESET, SEED = "stillbox-rot", 1


def disk_root(out: Path, size: int, scenes: int) -> Path:
    cfg = preset_config(PRESET).override({"seed": SEED, "num_scenes": scenes,
                                          "render.resolutions": (size,),
                                          "output.scenes_per_shard": 10})
    run_generation(cfg, out / f"disk{size}", quiet=True)
    return out / f"disk{size}" / str(size)


def run_cfg(size: int, batch: int, workers: int, threads: int) -> RunConfig:
    spec = f"stream:{PRESET}:resolution={size},seed={SEED},val_scenes=1,chunk_scenes=4"
    return run_config(method="supervised", options=SupervisedOptions(),
                     data=DataConfig(root=spec, workers=workers),
                     train=TrainConfig(batch_size=batch, threads=threads)).validate()


def auto_workers(size: int, batch: int, threads: int, device) -> int:
    """What ``fit --workers auto`` picks for this stream, batch and device (it says why)."""
    cfg = run_cfg(size, batch, 0, threads)
    cfg = cfg.replace(data=dataclasses.replace(cfg.data, workers=None))
    method = SupervisedMethod()
    models = {k: m.to(device) for k, m in method.build_models(cfg).items()}
    train, _ = train_datasets(method, cfg)
    cfg = resolve_workers(cfg, method, models, train, device, lambda ms: build_optimizer(
        param_groups(ms, cfg.optim), cfg.optim, device))
    return cfg.data.workers


def loader(kind: str, root: Path, cfg: RunConfig):
    t = cfg.train
    if kind == "disk":
        ds = TrainPairs(load_sequences(str(root), "train"), seed=t.seed)
    else:
        ds, _ = train_datasets(get_method(cfg.method), cfg)
    return iter(make_train_loader(ds, t.batch_size, cfg.data.workers, t.seed))


def data_rate(it, batches: int, warmup: int) -> float:
    for _ in range(warmup):
        next(it)
    t0 = time.perf_counter()
    n = sum(len(next(it).ref) for _ in range(batches))
    return n / (time.perf_counter() - t0)


def train_rate(it, cfg: RunConfig, steps: int, warmup: int, device) -> float:
    """``it`` yields batches; ``None`` = one fixed batch (in memory) for every step."""
    method = SupervisedMethod()
    torch.manual_seed(0)
    net = method.build_models(cfg)["depthnet"].to(device).train()
    opt = build_optimizer(net.parameters(), cfg.optim, device)
    fixed = None
    t0, n = 0.0, 0
    for step in range(warmup + steps):
        if step == warmup:
            t0, n = time.perf_counter(), 0
        batch = fixed if fixed is not None else batch_to(next(it["it"]), device)
        if it["fixed"] and fixed is None:
            fixed = batch
        loss, _ = method.training_step({"depthnet": net}, batch, cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        n += len(batch.ref)
    if device.type == "cuda":
        torch.cuda.synchronize()
    return n / (time.perf_counter() - t0)


def cpu_cost(kind: str, root: Path, size: int, batch: int, batches: int, warmup: int) -> float:
    """CPU ms per sample of one loader in this process (no workers)."""
    it = loader(kind, root, run_cfg(size, batch, 0, 1))
    for _ in range(warmup):
        next(it)
    t0 = time.process_time()
    n = sum(len(next(it).ref) for _ in range(batches))
    return 1e3 * (time.process_time() - t0) / n


def train_cpu_cost(root: Path, size: int, batch: int, steps: int, warmup: int) -> float:
    """CPU ms per sample of a training step on one thread (fixed batch)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    cfg = run_cfg(size, batch, 0, 1)
    method = SupervisedMethod()
    net = method.build_models(cfg)["depthnet"].train()
    opt = build_optimizer(net.parameters(), cfg.optim, torch.device("cpu"))
    b = next(loader("disk", root, cfg))
    for step in range(warmup + steps):
        if step == warmup:
            t0 = time.process_time()
        loss, _ = method.training_step({"depthnet": net}, b, cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    torch.set_num_threads(threads)
    return 1e3 * (time.process_time() - t0) / (steps * batch)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True, help="cache of the on-disk sets")
    p.add_argument("--sizes", type=int, nargs="+", default=[64, 128])
    p.add_argument("--scenes", type=int, default=30, help="scenes on disk per size")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--warmup", type=int, default=16,
                   help="batches before timing: > 4 x workers, the DataLoader prefetch")
    p.add_argument("--workers", nargs="+", default=["1", "2"],
                   help="DataLoader worker counts; 'auto' = fit's choice (stream rows only)")
    p.add_argument("--threads", type=int, default=2, help="torch threads of the training process")
    p.add_argument("--device", default="auto")
    p.add_argument("--json", type=Path)
    p.add_argument("--cpu-cost", action="store_true", help="CPU ms per sample only (see above)")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    device = resolve_device(a.device)
    results = []
    for size in a.sizes if a.cpu_cost else []:
        root = disk_root(a.out, size, a.scenes)
        cost = {k: cpu_cost(k, root, size, a.batch, a.steps, a.warmup) for k in ("disk", "stream")}
        cost["train"] = train_cpu_cost(root, size, a.batch, a.steps, a.warmup)
        results.append({"size": size, "cpu_ms_per_sample": cost})
        print(f"{size:>4}px  CPU ms/sample: stream {cost['stream']:.2f}, disk {cost['disk']:.2f},"
              f" train step (1 thread) {cost['train']:.2f}; render cores per training core: "
              f"{cost['stream'] / cost['train']:.2f}", flush=True)
    for size in [] if a.cpu_cost else a.sizes:
        root = disk_root(a.out, size, a.scenes)
        cfg0 = run_cfg(size, a.batch, 0, a.threads)
        first = loader("disk", root, cfg0)
        fixed = train_rate({"it": first, "fixed": True}, cfg0, a.steps, a.warmup, device)
        results.append({"size": size, "source": "fixed batch", "workers": 0, "train": fixed})
        print(f"{size:>4}px  fixed batch            train {fixed:7.1f} samples/s", flush=True)
        for kind in ("disk", "stream"):
            for w in a.workers:
                if w == "auto" and kind == "disk":
                    continue
                label = w
                if w == "auto":
                    w = auto_workers(size, a.batch, a.threads, device)
                    label = f"auto={w}"
                w = int(w)
                cfg = run_cfg(size, a.batch, w, a.threads)
                data = data_rate(loader(kind, root, cfg), a.steps, a.warmup)
                train = train_rate({"it": loader(kind, root, cfg), "fixed": False}, cfg,
                                   a.steps, a.warmup, device)
                results.append({"size": size, "source": kind, "workers": w, "data": data,
                                "train": train, "label": str(label)})
                print(f"{size:>4}px  {kind:<6} {label:>6} worker(s)   data {data:7.1f}   "
                      f"train {train:7.1f} samples/s", flush=True)
    info = {"device": str(device), "threads": a.threads, "batch": a.batch, "cpus": os.cpu_count(),
            "preset": PRESET, "results": results}
    if a.json:
        a.json.write_text(json.dumps(info, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
