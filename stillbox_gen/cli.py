"""``stillbox-gen`` command line. Bad input exits 2 with one line on stderr, nothing written;
any other failure is one line too (:mod:`stillbox_gen.boundary`), never a traceback.

Subcommands register themselves in :data:`COMMANDS` (name -> (add_arguments, run, help)):
``generate`` (local workers or Ray, resumable), ``verify``, ``preview``, ``doctor``, ``export``
(SfMLearner folders or webdataset tars; see docs/scaling.md), ``stats`` (docs/scenes.md). Exit
codes: 0 done, 1 the work failed, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from .boundary import EXIT_FAILED, EXIT_OK, EXIT_USAGE, OneLineParser, UsageError, guarded
from .core.config import ConfigError
from .generate_args import add_generate_flags, resolve_config

__all__ = ["EXIT_FAILED", "EXIT_OK", "EXIT_USAGE", "main"]


# ----------------------------------------------------------------------------- generate


def _command_line(args: argparse.Namespace) -> str:
    """The command as typed (for the dataset card)."""
    import shlex

    return shlex.join(["stillbox-gen", *getattr(args, "argv", [])])


def _run_generate(args: argparse.Namespace) -> int:
    from .run import run_generation

    cfg = resolve_config(args)
    if args.print_config:
        print(cfg.to_json())
        return EXIT_OK
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"invalid --workers {args.workers}: must be >= 1")
    if args.progress_every < 0:
        raise UsageError(f"invalid --progress-every {args.progress_every}: must be >= 0")
    if not args.gpus_per_task >= 0 or args.gpus_per_task == float("inf"):
        raise UsageError(f"invalid --gpus-per-task {args.gpus_per_task}: must be >= 0")
    if not 0 < args.ray_timeout < float("inf"):
        raise UsageError(f"invalid --ray-timeout {args.ray_timeout}: must be > 0 seconds")
    executor = "ray" if args.ray_address else args.executor
    if executor == "local" and args.workers is not None:
        from .executors import MAX_WORKERS_PER_CORE, default_workers

        cap = MAX_WORKERS_PER_CORE * default_workers()
        if args.workers > cap:  # 100 000 processes would only hang the machine spawning
            raise UsageError(f"invalid --workers {args.workers}: at most {cap} local worker "
                             f"processes ({MAX_WORKERS_PER_CORE} per core, "
                             f"{default_workers()} core(s) here)")
    if args.gpus_per_task > 0 and executor != "ray":
        raise UsageError("--gpus-per-task needs --executor ray")
    if executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise UsageError("--executor ray needs Ray: pip install 'ray[default]'") from None
    summary = run_generation(cfg, args.out, workers=args.workers, overwrite=args.overwrite,
                             quiet=args.quiet, renderer_kind=args.renderer, executor=executor,
                             ray_address=args.ray_address, gpus_per_task=args.gpus_per_task,
                             space_check=not args.no_space_check,
                             progress_every=args.progress_every, command=_command_line(args),
                             ray_timeout=args.ray_timeout)
    print(summary.line())
    if not summary.complete:
        for shard, why in sorted(summary.failed.items()):
            print(f"shard {shard:04d} failed: {why}", file=sys.stderr)
        if summary.aborted:
            print(f"run stopped: {summary.aborted}", file=sys.stderr)
        print("dataset incomplete: rerun the same command to retry the failed shards",
              file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


# ----------------------------------------------------------------------------- verify


def _add_verify(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", type=Path, help="dataset folder (with dataset.json) or a resolution root")
    p.add_argument("--reproject", type=int, default=0, metavar="N",
                   help="also warp frame k+1 into k on N scenes and check the photometric error")
    p.add_argument("--workers", type=int, default=1, help="processes checking shards (default 1)")


def _run_verify(args: argparse.Namespace) -> int:
    from .tools.verify import verify

    if args.reproject < 0 or args.workers < 1:
        raise UsageError("--reproject must be >= 0 and --workers >= 1")
    report = verify(args.dir, reproject=args.reproject, workers=args.workers)
    for line in report.problems:
        print(line)
    print(report.line(), file=sys.stderr)
    return EXIT_OK if report.ok else EXIT_FAILED


# ----------------------------------------------------------------------------- preview


def _add_preview(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", type=Path, help="dataset folder or resolution root")
    p.add_argument("--out", type=Path, help="output folder (default: DIR/preview)")
    p.add_argument("--resolution", type=int, help="which resolution (default: the smallest)")
    p.add_argument("--scenes", type=int, default=4, help="scenes on the sheet (default 4)")
    p.add_argument("--frames", type=int, default=5, help="frames per scene (default 5)")
    p.add_argument("--no-gif", action="store_true", help="contact sheet only")


def _run_preview(args: argparse.Namespace) -> int:
    from .tools.preview import pick_root, preview

    if args.scenes < 1 or args.frames < 1:
        raise UsageError("--scenes and --frames must be >= 1")
    root = pick_root(args.dir, args.resolution).path  # bad DIR / resolution: exit 2 first
    out = args.out
    if out is None:  # DIR/preview, unless DIR is the resolution root itself: then beside it
        same = Path(args.dir).resolve() == Path(root).resolve()
        out = (Path(root).parent if same else args.dir) / "preview"
    if Path(out).resolve().is_relative_to(Path(root).resolve()):
        raise UsageError(f"--out {out} lies inside the resolution root {root}, where every "
                         "folder must be a shard (the original loaders read them all): choose "
                         "a folder outside it")
    _check_writable(out)
    for path in preview(args.dir, out, resolution=args.resolution, scenes=args.scenes,
                        frames=args.frames, gifs=not args.no_gif):
        print(path)
    return EXIT_OK


def _check_writable(out: Path) -> None:
    from .dataset.writer import output_dir_problem

    problem = output_dir_problem(out)
    if problem:
        raise UsageError(problem)


# ----------------------------------------------------------------------------- doctor


def _add_doctor(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-render", action="store_true", help="probe only, no test render")
    p.add_argument("--all-devices", action="store_true", help="test-render on every EGL device")


def _run_doctor(args: argparse.Namespace) -> int:
    from .tools.doctor import run_doctor

    return run_doctor(render=not args.no_render, all_devices=args.all_devices)


# ----------------------------------------------------------------------------- export


def _add_export(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", type=Path, help="dataset folder or resolution root")
    p.add_argument("--to", type=Path, required=True, help="destination folder (created)")
    p.add_argument("--format", choices=["sfmlearner", "webdataset", "gltf"],
                   default="sfmlearner",
                   help="sfmlearner: one folder per scene, cam.txt, poses.txt, .npy depth; "
                        "webdataset: tar shards of samples (RGB, depth, pose, K per frame); "
                        "gltf: one scene (box, textured primitives, camera path) as "
                        "scene_<I>.glb for a 3-D viewer")
    p.add_argument("--scene", type=int, metavar="I",
                   help="gltf: the global scene index to export (default: the first scene)")
    p.add_argument("--samples-per-tar", type=int, default=1000, metavar="N",
                   help="webdataset: frames per tar file (whole scenes; default 1000)")
    p.add_argument("--resolution", type=int, help="which resolution (default: the smallest)")
    p.add_argument("--link", choices=["copy", "hard", "symlink"], default="copy",
                   help="copy frames (default) or hard/symbolic-link them")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty destination")


def _run_export(args: argparse.Namespace) -> int:
    from .tools.export import export_sfmlearner

    if args.scene is not None and args.format != "gltf":
        raise UsageError(f"--scene {args.scene} is for --format gltf (one scene)")
    if args.format == "gltf":
        from .tools.export_gltf import export_gltf

        path = export_gltf(args.dir, args.to, resolution=args.resolution, scene=args.scene,
                           overwrite=args.overwrite)
        print(f"exported {path.name} to {args.to}")
        return EXIT_OK
    if args.format == "webdataset":
        from .tools.export_wds import export_webdataset

        counts = export_webdataset(args.dir, args.to, resolution=args.resolution,
                                   samples_per_tar=args.samples_per_tar,
                                   overwrite=args.overwrite)
        splits = ", ".join(f"{k} {v}" for k, v in counts.items() if k in ("train", "val",
                                                                           "test"))
        print(f"exported {counts['frames']} frames ({splits} samples) in {counts['tars']} tar "
              f"files to {args.to}")
        return EXIT_OK
    counts = export_sfmlearner(args.dir, args.to, resolution=args.resolution, link=args.link,
                               overwrite=args.overwrite)
    splits = ", ".join(f"{k} {v}" for k, v in counts.items() if k != "frames")
    print(f"exported {counts['frames']} frames ({splits} scenes) to {args.to}")
    return EXIT_OK


# ----------------------------------------------------------------------------- stats


def _add_stats(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", type=Path, help="dataset folder (one resolution) or a resolution root, "
                                          "ours or the original Still Box")
    p.add_argument("--split", choices=["train", "val", "test"], help="one split (default: all)")
    p.add_argument("--max-scenes", type=int, default=500, metavar="N",
                   help="measure at most N scenes, spread over the list (0 = all; default 500)")
    p.add_argument("--frame-step", type=int, default=1, metavar="K",
                   help="every K-th frame of each scene (default 1)")
    p.add_argument("--out", type=Path,
                   help="folder for stats.json and stats.png (default: print only)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _run_stats(args: argparse.Namespace) -> int:
    from .dataset.index import open_resolution_root
    from .tools.stats import dataset_stats, report_lines

    if args.max_scenes < 0:
        raise UsageError(f"invalid --max-scenes {args.max_scenes}: must be >= 0")
    if args.frame_step < 1:
        raise UsageError(f"invalid --frame-step {args.frame_step}: must be >= 1")
    root = open_resolution_root(args.dir)
    if args.out is not None:
        _check_writable(args.out)
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise UsageError("stats --out draws stats.png with matplotlib: "
                             "pip install matplotlib") from None
    from .core.progress import bar as progress_bar

    n = len(root.sequences(args.split))
    total = n if args.max_scenes == 0 else min(n, args.max_scenes)
    # a bar on a terminal only: a redirected log gets no carriage returns
    with progress_bar(total=total, unit="scene", desc="stats", quiet=args.quiet) as bar:
        try:
            stats = dataset_stats(root, split=args.split, max_scenes=args.max_scenes,
                                  frame_step=args.frame_step, progress=bar.update)
        except ValueError as e:
            raise UsageError(str(e)) from None
    print("\n".join(report_lines(stats)))
    if args.out is not None:
        from .dataset.writer import atomic_write_text
        from .tools.stats_figure import save_figure

        args.out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.out / "stats.json", json.dumps(stats, indent=1) + "\n")
        print(args.out / "stats.json")
        print(save_figure(stats, args.out / "stats.png"))
    return EXIT_OK


COMMANDS: dict[str, tuple[Callable, Callable, str]] = {
    "generate": (add_generate_flags, _run_generate, "generate a dataset"),
    "verify": (_add_verify, _run_verify, "check a dataset: files, shapes, lists, reprojection"),
    "preview": (_add_preview, _run_preview, "contact sheet PNG and GIFs of a few scenes"),
    "doctor": (_add_doctor, _run_doctor, "check OpenGL backends, render a test frame, print fixes"),
    "export": (_add_export, _run_export,
               "export to another layout (SfMLearner folders, webdataset tar shards)"),
    "stats": (_add_stats, _run_stats, "depth, disparity, object size and motion statistics, "
                                      "beside the original Still Box's"),
}


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = OneLineParser(prog="stillbox-gen",
                           description="Still Box-style synthetic depth-from-motion data.")
    parser.add_argument("--version", action="version", version=f"stillbox-gen {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    for name, (add, _run, help_text) in COMMANDS.items():
        add(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: list[str] | None = None) -> int:
    from .dataset.index import DatasetError
    from .executors import ExecutorError
    from .run import RunError
    from .world.scene import SceneError
    from .world.textures import TextureError

    argv = list(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        args = build_parser().parse_args(argv)
        args.argv = argv
        return COMMANDS[args.command][1](args)

    return guarded("stillbox-gen", argv, body,
                   expected=(UsageError, ConfigError, RunError, SceneError, TextureError,
                             DatasetError, ExecutorError),
                   interrupted="interrupted; rerun the same command to resume",
                   failed_names=("RendererUnavailable",))


if __name__ == "__main__":
    sys.exit(main())
