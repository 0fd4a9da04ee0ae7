"""``stillbox-train`` / ``python -m trainer``: fit, eval, infer, study, export-weights.

The console script enters through :mod:`trainer.entry` (``--version``, ``--help`` and the
"PyTorch is not installed" line, without importing torch).

Bad input exits with code 2 and one line on stderr (no traceback), before anything is written;
every other failure is one line too (:mod:`stillbox_gen.boundary`). A run stopped on a NaN or
inf (:class:`trainer.errors.NonFiniteError`: ``fit``, a study's training) exits with code 3
(:data:`trainer.errors.EXIT_NONFINITE`), its checkpoints holding the last good weights.
``fit`` flags are derived from the config dataclasses (trainer.config) and from the chosen
method's ``options_class`` (``fit --method unsupervised --help`` lists that method's flags).
"""

from __future__ import annotations

import sys
from pathlib import Path

from stillbox_gen.boundary import OneLineParser, UsageError, guarded, one_line
from stillbox_gen.dataset.index import DatasetError

from .checkpoint import CheckpointError, load_checkpoint
from .config import ConfigError
from .errors import EXIT_NONFINITE, NonFiniteError
from .fit_args import build_fit_config
from .infer import InferError
from .usage import PROG, front_door


def _parser(command: str, description: str) -> OneLineParser:
    return OneLineParser(prog=f"{PROG} {command}", description=description, help_hint=True)


def cmd_fit(argv: list[str]) -> int:
    cfg, run, resume = build_fit_config(argv)
    from .loop import fit

    try:
        results = fit(cfg, run, resume=resume)
    except KeyboardInterrupt:
        print(f"interrupted: {run / 'last.pt'} holds the progress; continue with --resume",
              file=sys.stderr)
        return 130
    if results:
        print("validation: " + ", ".join(f"{k}={v:.4f}" for k, v in sorted(results.items())))
    return 0


def cmd_eval(argv: list[str]) -> int:
    p = _parser("eval", "Depth metrics under pose and GT scale.")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--data", required=True, help="resolution root")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--json", help="write the results here")
    p.add_argument("--frame-shift", type=int, help="pair gap (default: the run's frame_shift)")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--device", default="auto")
    p.add_argument("--workers", type=int, default=0)
    p.add_argument("--max-pairs", type=int, default=0, help="evaluate this many pairs (0 = all)")
    p.add_argument("--stabilize", default="auto", choices=("auto", "on", "off"),
                   help="warp the first frame by the GT rotation (auto: as trained)")
    p.add_argument("--rotation-bins", type=float, nargs="+",
                   help="angular-speed bin edges, rad/s (default 0 0.1 ... 0.5, then open)")
    a = p.parse_args(argv)
    if a.frame_shift is not None and a.frame_shift < 1:
        raise UsageError(f"--frame-shift {a.frame_shift} must be >= 1")
    if a.batch_size < 1 or a.workers < 0 or a.max_pairs < 0:
        raise UsageError("--batch-size must be >= 1, --workers and --max-pairs >= 0")
    if a.json and not Path(a.json).resolve().parent.is_dir():
        raise UsageError(f"--json {a.json}: folder does not exist")
    from .data.pairs import load_sequences
    from .eval.evaluate import DEFAULT_ROTATION_BINS, evaluate, format_table, write_json
    from .eval.posenet import evaluate_posenet_checkpoint, format_posenet_table

    bins = tuple(a.rotation_bins) + (float("inf"),) if a.rotation_bins else DEFAULT_ROTATION_BINS
    if any(b >= c for b, c in zip(bins, bins[1:], strict=False)):
        raise UsageError(f"--rotation-bins {a.rotation_bins} must increase")
    load_checkpoint(a.checkpoint)
    load_sequences(a.data, a.split)
    res = evaluate(a.checkpoint, a.data, a.split, a.frame_shift, a.batch_size, a.device,
                   a.stabilize, bins, a.workers, a.max_pairs)
    print(format_table(res))
    # Checkpoints with a pose network (the unsupervised method) also get depth stabilised with
    # its rotation vs the true rotation, and its own pose errors.
    pose = evaluate_posenet_checkpoint(a.checkpoint, a.data, a.split, batch_size=a.batch_size,
                                       device=a.device, workers=a.workers,
                                       max_samples=a.max_pairs)
    if pose is not None:
        res["posenet"] = pose
        print(format_posenet_table(pose))
    if a.json:
        write_json(a.json, res)
    return 0


def cmd_infer(argv: list[str]) -> int:
    p = _parser("infer", "Metric depth for a folder of frames. The frames must be stabilised "
                "(little rotation between the frames of a pair: DepthNet reads depth from "
                "translation only) and shot at the field of view the checkpoint was trained "
                "on (90 deg horizontal for Still Box data; crop or resize other footage to "
                "it): depth is scaled by --displacement, and a different field of view "
                "changes the disparity a depth gives.")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--images", required=True, help="folder of frames (name order)")
    p.add_argument("--displacement", type=float, required=True,
                   help="camera travel between consecutive frames, metres (speed / fps)")
    p.add_argument("--frame-shift", type=int, help="pair gap in frames (default: the run's)")
    p.add_argument("--out", required=True, help="output folder (new or empty)")
    p.add_argument("--device", default="auto")
    p.add_argument("--batch-size", type=int, default=8)
    a = p.parse_args(argv)
    from .infer import check_inputs, infer

    check_inputs(a.images, a.displacement, a.frame_shift, a.out)
    load_checkpoint(a.checkpoint)
    written = infer(a.checkpoint, a.images, a.displacement, a.out, a.frame_shift, a.device,
                    max(1, a.batch_size))
    print(f"wrote {len(written)} depth maps to {a.out}")
    return 0


def cmd_export_weights(argv: list[str]) -> int:
    p = _parser("export-weights", "Copy a checkpoint without its optimiser and schedule state: "
                "what eval, infer and --init need, about a third of a last.pt.")
    p.add_argument("checkpoint", help="a run's last.pt (or any checkpoint we can read)")
    p.add_argument("out", help="the weights file to write (e.g. depthnet_64.pt)")
    a = p.parse_args(argv)
    out = Path(a.out)
    if out.exists() and out.resolve() == Path(a.checkpoint).resolve():
        raise UsageError(f"{out}: choose another output file than the checkpoint")
    if not out.resolve().parent.is_dir():
        raise UsageError(f"{out}: folder does not exist")
    from .checkpoint import export_weights

    before, after = export_weights(a.checkpoint, out)
    print(f"wrote {out}: {after / 1e6:.1f} MB (from {before / 1e6:.1f} MB)")
    return 0


def cmd_study(argv: list[str]) -> int:
    if argv and argv[0] == "compare":  # the paper's table (docs/compare.md)
        from .studies.compare import main as compare_main

        return compare_main(argv[1:])
    if argv[:1] == ["transfer"]:  # pretraining before fine-tuning (docs/transfer.md)
        from .studies.transfer import main as transfer_main

        return transfer_main(argv[1:])
    from .studies.rotation import main as study_main  # study rotation ... (docs/studies.md)

    return study_main(argv)


COMMANDS = {"fit": cmd_fit, "eval": cmd_eval, "infer": cmd_infer, "study": cmd_study,
            "export-weights": cmd_export_weights}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    code = front_door(argv)  # --help, --version, no command
    if code is not None:
        return code
    cmd = COMMANDS.get(argv[0])

    def body() -> int:
        if cmd is None:
            raise UsageError(f"unknown command {argv[0]!r}: choose from {', '.join(COMMANDS)}")
        try:
            return cmd(argv[1:])
        except NonFiniteError as e:  # its own exit code: a diverged run, not bad input
            print(f"{PROG}: error: {one_line(e)}", file=sys.stderr)
            return EXIT_NONFINITE

    from stillbox_gen.core.config import ConfigError as GeneratorConfigError

    return guarded(PROG, argv, body,
                   expected=(UsageError, ConfigError, DatasetError, CheckpointError, InferError,
                             GeneratorConfigError),
                   interrupted="interrupted", failed_names=("WorkerDied",))
