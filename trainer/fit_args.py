"""``stillbox-train fit``'s command line -> a validated :class:`trainer.config.RunConfig`.

Flags are derived from the config dataclasses and from the chosen method's options class
(:func:`stillbox_gen.core.dataclass_io.add_flags`: ``--field-name``; ``fit --method unsupervised
--help`` lists that method's flags). Where the settings start from, before the flags given:

- ``--resume``: ``RUN/config.json`` (the run in ``--out`` continues);
  its paths (data root, ``--init``) are found from any current folder and after the run and
  its data moved together (:mod:`trainer.run_paths`);
- ``--config FILE``: a run config (a run's ``config.json``, or any RunConfig JSON): a new run
  with the same settings, so ``fit --config A/config.json --out B`` repeats run A and
  ``B/config.json`` equals ``A/config.json``;
- otherwise the defaults of ``--method`` (:data:`trainer.methods.DEFAULT_METHOD`) with that
  method's default recipe (:data:`trainer.recipes.DEFAULT_RECIPES`).

``--recipe NAME`` (:mod:`trainer.recipes`) applies a named recipe on top of that start (a new
run only), under the flags given.

Used by ``fit`` (:mod:`trainer.cli`) and by the rotation study's ``--train``
(:mod:`trainer.studies.rotation`).
Bad input is one line (UsageError, ConfigError, DatasetError), before anything is written.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from stillbox_gen.boundary import OneLineParser, UsageError
from stillbox_gen.core.dataclass_io import add_flags, flag_values, read_json_object

from .checkpoint import load_checkpoint
from .config import ConfigError, DataConfig, ModelConfig, OptimConfig, RunConfig, TrainConfig
from .data.pairs import load_sequences
from .data.sequences import is_footage_folder
from .data.streaming import resolve_data_arg
from .methods import DEFAULT_METHOD, METHODS, config_from_dict, options_class, run_config
from .recipes import RECIPES, apply_recipe, default_recipe, recipe_names
from .resources import check_resources, check_writable
from .run_paths import resolve_saved

PROG = "stillbox-train"
#: ``--max-steps`` of a ``--time-budget`` run that gives none: no cap that a budget reaches.
BUDGET_STEP_CAP = 10**9
SECTIONS = {"data": DataConfig, "model": ModelConfig, "optim": OptimConfig, "train": TrainConfig}


def fit_parser(method: str) -> argparse.ArgumentParser:
    """The parser of ``fit`` with the flags of every config section and of ``method``."""
    p = OneLineParser(prog=f"{PROG} fit", help_hint=True,
                      description="Train DepthNet (supervised) or another method.")
    p.add_argument("--out", required=True, help="run folder (config.json, last.pt, best.pt, ...)")
    p.add_argument("--method", default=DEFAULT_METHOD, choices=sorted(METHODS))
    p.add_argument("--resume", action="store_true",
                   help="continue RUN/last.pt with RUN/config.json (+ flags given here)")
    p.add_argument("--config", metavar="RUN_CONFIG",
                   help="start from a run's saved config.json (flags given here override): "
                   "fit --config A/config.json --out B repeats run A")
    names = recipe_names(method)
    if names:
        # the flags' own defaults below are the config's; say what the default recipe changes
        sets = ", ".join(f"--{k.replace('_', '-')} {v}" for section in
                         RECIPES[method].get(default_recipe(method), {}).values()
                         for k, v in section.items())
        p.add_argument("--recipe", choices=names,
                       help=f"named training recipe applied under the flags given (default "
                       f"{default_recipe(method)}{': ' + sets if sets else ''}, over the "
                       "defaults shown below; original = the published recipe, "
                       "docs/speedrun.md)")
    p.add_argument("--init", help="checkpoint whose weights initialise the models "
                   "(progressive resolution: fine-tune a 64 px run at 128 px)")
    p.add_argument("--fp32", action="store_true",
                   help="fp32: no bf16 autocast, no channels_last (= --no-bf16 "
                   "--no-channels-last; by default the device and method decide, "
                   "docs/training.md: bf16 only where it was measured faster, e.g. supervised "
                   "on a CUDA GPU or a CPU with native bf16)")
    for title, cls in SECTIONS.items():
        add_flags(p, cls, title, rename={"root": "--data"} if title == "data" else None)
    budget = p._option_string_actions["--time-budget-min"]  # also --time-budget MIN
    budget.option_strings.append("--time-budget")
    p._option_string_actions["--time-budget"] = budget
    workers = p._option_string_actions["--workers"]  # the data.workers flag: auto or N
    workers.type, workers.metavar = workers_value, "auto|N"
    workers.help = workers.help.replace("(default: None)", "(default: auto)")
    add_flags(p, options_class(method), "options")
    return p


def workers_value(text: str) -> int | str:
    """``--workers``: ``auto`` (kept as the word until :func:`build_fit_config`) or an
    integer >= 0; anything else is argparse's one-line error (exit 2)."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not auto or an integer >= 0")
    return n


def build_fit_config(argv: list[str]) -> tuple[RunConfig, Path, bool]:
    """``(config, run folder, resume)`` of a ``fit`` command line (see the module docstring)."""
    pre = OneLineParser(add_help=False, help_hint=True, prog=f"{PROG} fit")
    pre.add_argument("--method", default=None)
    pre.add_argument("--config", default=None)
    pre.add_argument("--recipe", default=None)
    known, _ = pre.parse_known_args(argv)
    run_dir = None
    for i, a in enumerate(argv):  # --out is needed to find a run to resume, before parsing
        if a == "--out" and i + 1 < len(argv):
            run_dir = Path(argv[i + 1])
        elif a.startswith("--out="):
            run_dir = Path(a.split("=", 1)[1])
    saved = run_dir / "config.json" if run_dir else None
    resume = "--resume" in argv and saved is not None and saved.is_file()
    if "--resume" in argv and saved is not None and not resume:
        raise UsageError(f"--resume: {run_dir} holds no run (no config.json); drop --resume "
                         "to start one")
    if resume and known.recipe:
        raise UsageError(f"--recipe starts a new run; --resume continues {run_dir} with its "
                         "own recipe (its config.json): drop --recipe")
    if resume and known.config:
        raise UsageError("--config starts a new run from a saved config; --resume continues "
                         f"{run_dir} with its own config.json: give one of them")
    source = saved if resume else (Path(known.config) if known.config else None)
    if source is not None:
        saved_cfg = read_json_object(source, "the run config", ConfigError)
        base = config_from_dict(resolve_saved(saved_cfg, source.parent))
        if known.method and known.method != base.method:
            what = f"{run_dir} is a {base.method} run" if resume else \
                f"{source} is a {base.method} config"
            raise UsageError(f"--method {known.method} but {what}")
    else:
        base = run_config(method=known.method or DEFAULT_METHOD)
    args = fit_parser(base.method).parse_args(argv)
    cfg = base
    recipe = args.recipe if "recipe" in args else None
    if recipe is None and source is None:
        recipe = default_recipe(cfg.method) or None
    if recipe is not None:
        cfg = apply_recipe(cfg, recipe)
    for title, cls in SECTIONS.items():
        given = flag_values(args, cls, title)
        if title == "train" and args.fp32:
            if given.get("bf16") or given.get("channels_last"):
                raise UsageError("--fp32 turns bf16 and channels_last off: drop --bf16 / "
                                 "--channels-last or --fp32")
            given.update(bf16=False, channels_last=False)
        if title == "train" and given.get("time_budget_min") and "max_steps" not in given:
            given["max_steps"] = BUDGET_STEP_CAP  # the budget ends the run, not the steps
        if title == "data" and given.get("workers") == "auto":
            given["workers"] = None  # decided when the run starts (trainer.feed)
        cfg = cfg.replace(**{title: dataclasses.replace(getattr(cfg, title), **given)})
    cfg = cfg.replace(options=dataclasses.replace(
        cfg.options, **flag_values(args, type(cfg.options), "options")))
    if args.init:
        load_checkpoint(args.init)  # fail now (one line) rather than after setup
        cfg = cfg.replace(init=str(args.init))
    cfg.validate()
    if resume and cfg.data.workers is None and resolve_data_arg(cfg.data.root) is not None:
        raise UsageError(f"--workers auto: {run_dir} streams with the worker count it started "
                         "with (its batch order depends on it); drop --workers to keep it")
    run = Path(args.out)
    check_resources(cfg)  # threads / workers within this machine's cores
    check_writable(run)  # a read-only --out is one line now, not an [Errno 30] after setup
    if not resume and (run / "last.pt").exists():
        raise UsageError(f"{run} already holds a run: pass --resume or choose another --out")
    if not cfg.data.root:
        raise UsageError("--data RES_ROOT is required")
    if resolve_data_arg(cfg.data.root) is None:  # a stream:PRESET spec is checked by parsing
        for split in {cfg.data.train_split, cfg.data.val_split}:
            if is_footage_folder(cfg.data.root, split):
                continue  # footage (SfMLearner layout): its reader checks it before fit writes
            load_sequences(cfg.data.root, split)  # DatasetError (one line) if missing / empty
    return cfg, run, resume


#: ``fit`` flags a study sets itself for every run it trains: given again through a study's
#: ``--fit-args`` they would move a row's run out of the study folder (``--out``) or change
#: which run it continues.
STUDY_OWNED = ("--out", "--resume", "--config")


def check_extra_fit_args(text: str, methods: tuple[str, ...], flag: str,
                         error=ConfigError) -> list[str]:
    """The tokens of a study's extra ``fit`` flags (``--fit-args '...'``), checked before the
    study generates or trains anything: every flag must be one ``fit`` takes for each of
    ``methods`` (with a valid value), and none of :data:`STUDY_OWNED`. Raises ``error`` with
    one line naming ``flag`` and the bad token."""
    import shlex

    try:
        tokens = shlex.split(text)
    except ValueError as e:
        raise error(f"{flag}: {e}") from None
    for tok in tokens:
        name = tok.split("=", 1)[0]
        if name in STUDY_OWNED:
            raise error(f"{flag}: {name} is set by the study for every run it trains (its "
                        "runs stay in the study folder): drop it")
    for method in methods:
        try:
            fit_parser(method).parse_args([*tokens, "--out", "study-check"])
        except UsageError as e:
            raise error(f"{flag} {text!r} ({method} rows): {e}") from None
    return tokens
