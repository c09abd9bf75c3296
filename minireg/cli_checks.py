"""The checks of the ``minireg`` command line that need several flags or the file system, run
before any data is built or any network trained.

Each command's parser (:func:`~minireg.cli_args.build_parser`) carries its check as
``args.check``: :func:`check_train`, :func:`check_eval`, :func:`check_export_command`. A failed
check ends in one ``usage ... error: argument --flag: ...`` line (exit code 2, through
``parser.error``), never in a traceback.
"""

import re
import tempfile
from dataclasses import fields
from pathlib import Path

from .data.datasets import RENDERS


def _folder_problem(path):
    """Why folder ``path`` can not be made or used (a part of it is a file, or its nearest
    existing folder takes no new files: read-only); None if it can."""
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                return f"{p} is a file, not a folder"
            try:  # a real file: os.access says yes to root on a read-only mount or /proc
                tempfile.TemporaryFile(dir=p).close()
            except OSError as e:
                return f"folder {p} is not writable ({e.strerror})"
            return None
    return None


def _check_root(parser, flag, root):
    """``root`` (the value of ``flag``) must be an existing folder."""
    root = Path(root).expanduser()
    if not root.is_dir():
        state = "is a file" if root.exists() else "does not exist"
        parser.error(f"argument {flag}: {root} {state}; expected a BOP dataset folder "
                     "(download one with data_scripts/download_bop.py)")


def _check_points(parser, args):
    """``--n-source`` / ``--n-model`` may not exceed the points ``build_pairs`` stores per pair
    (the defaults of its :class:`~minireg.data.pair_config.PairConfig`)."""
    from .data.pair_config import PairConfig

    stored = PairConfig()
    for flag, key in (("--n-source", "n_source"), ("--n-model", "n_model")):
        n, have = getattr(args, key), getattr(stored, key)
        if n is not None and n > have:
            parser.error(f"argument {flag}: at most {have} (the points stored per pair), got {n}")


def _check_net_kwargs(parser, model, net_kwargs):
    """Build the network once (milliseconds) so that a wrong argument fails before the data."""
    from .nets import SURROGATES, build_surrogate

    try:
        build_surrogate(model, **net_kwargs)
    except (TypeError, ValueError, RuntimeError) as e:
        known = ", ".join(f.name for f in fields(SURROGATES[model].config_type))
        parser.error(f"argument --net-kwargs: not valid for --surrogate {model} ({e}); "
                     f"its arguments: {known}")


def export_path(export, name):
    """``--export`` / ``export DEST`` as the ``.pt`` path to write: a ``.pt`` path as it is;
    anything without a suffix is a folder, written as ``FOLDER/{name}.pt`` (a bare name no longer
    writes into the installed package: give the package's path to ship a checkpoint)."""
    path = Path(export)
    return path / f"{name}.pt" if not path.suffix else path


def _check_export(parser, export, name, force, flag="argument --export"):
    """``--export`` must name a ``.pt`` file (or a folder) that can be written, and that holds no
    checkpoint yet unless ``force``."""
    path = export_path(export, name)
    if path.suffix != ".pt":
        parser.error(f"{flag}: a .pt path or a folder, got {export!r}")
    problem = f"{path} is a folder" if path.is_dir() else _folder_problem(path.parent)
    if problem:
        parser.error(f"{flag}: {problem}")
    existing = [p for p in (path, path.with_suffix(".json")) if p.exists()]
    if existing and not force:
        parser.error(f"{flag}: {existing[0]} exists (a checkpoint or its card); --force "
                     "replaces it")


def check_export_command(parser, args):
    """``export RUN_STATE DEST``: the run state must be a file, DEST a writable ``.pt``."""
    if not Path(args.run_state).is_file():
        parser.error(f"argument run_state: no file at {args.run_state}")
    _check_export(parser, args.dest, Path(args.run_state).resolve().parent.name, args.force,
                  "argument dest")


#: The name the BOP toolkit's ``parse_result_filename`` accepts: ``METHOD_DATASET-SPLIT.csv``.
BOP_RESULT_NAME = re.compile(r"[A-Za-z0-9-]+_[A-Za-z0-9]+-[A-Za-z0-9]+(_[A-Za-z0-9]+)?\.csv")

#: What ``train --recipe`` takes besides itself: a recipe holds every other setting.
RECIPE_FLAGS = ("--recipe", "--out", "--limit")


def config_from_args(cls, args, **given):
    """A config dataclass from the flags named as its fields (the rest keep their defaults):
    one place for the flag -> field copy, not a hand list of 17 fields."""
    values = {f.name: getattr(args, f.name) for f in fields(cls) if hasattr(args, f.name)}
    return cls(**{**values, **given})


def train_config_from_args(args):
    """The run's :class:`~minireg.train.TrainConfig` from the ``train`` flags."""
    from .diffusion import DiffusionConfig
    from .train import TrainConfig

    return config_from_args(TrainConfig, args, diffusion=config_from_args(DiffusionConfig, args),
                            net_kwargs=args.net_kwargs or {})


def check_train(parser, args):
    """``train`` flags that need each other or the file system."""
    if args.list_recipes:
        return
    if args.recipe:
        _check_recipe(parser, args)
        return
    args.out = args.out or "runs/latest"
    if args.data in RENDERS:
        if args.split not in (None, "train", "val", "test"):
            parser.error(f"argument --split: the render {args.data} has 'train', 'val' and "
                         f"'test', got {args.split!r}")
    else:
        _check_root(parser, "--data", args.data)  # any BOP folder: a new object trains too
    _check_points(parser, args)
    try:  # the settings' own checks, written once in TrainConfig and DiffusionConfig; cmd_train
        args.train_config = train_config_from_args(args)  # runs what was checked
    except (TypeError, ValueError) as e:
        parser.error(f"train: {e}")
    if args.net_kwargs:
        _check_net_kwargs(parser, args.surrogate, args.net_kwargs)
    k = (args.net_kwargs or {}).get("k")
    fewest = min((n for n in (args.n_source, args.n_model) if n is not None), default=None)
    if isinstance(k, int) and fewest is not None and k > fewest:
        parser.error(f"argument --net-kwargs: k = {k} neighbours, more than the {fewest} points "
                     "per cloud (--n-source / --n-model)")
    from .training_run import run_in_folder

    problem = _folder_problem(Path(args.out)) or run_in_folder(args.out, args.resume)
    if problem:
        parser.error(f"argument --out: {problem}")
    if args.init:
        _check_init(parser, args)
    if args.first_step_fraction and args.mode == "plain":
        parser.error("argument --first-step-fraction: plain mode draws no t")
    if args.export:
        _check_export(parser, args.export, Path(args.out).resolve().name, args.force)


def _check_init(parser, args):
    """``--init FILE``: a readable checkpoint or run state of this run's network and config,
    checked before any data is built (it was found only after the data had loaded)."""
    from .nets import build_surrogate
    from .train import load_init_weights

    if not Path(args.init).is_file():
        parser.error(f"argument --init: no checkpoint file at {args.init}")
    try:
        net = build_surrogate(args.surrogate, **(args.net_kwargs or {}))
        load_init_weights(net, args.surrogate, args.init)
    except ValueError as e:
        parser.error(f"argument --init: {e}")


def _check_recipe(parser, args):
    """``train --recipe NAME``: a known recipe, no other training flag, a writable ``--out``."""
    from .recipes import RECIPES

    if args.recipe not in RECIPES:
        parser.error(f"argument --recipe: no recipe {args.recipe!r}; choose from "
                     f"{', '.join(RECIPES)} (minireg train --list-recipes)")
    others = [a.split("=")[0] for a in args.argv[1:] if a.startswith("--")
              and a.split("=")[0] not in RECIPE_FLAGS]
    if others:
        parser.error(f"argument --recipe: the recipe holds every training setting; got "
                     f"{', '.join(others)} too (only {', '.join(RECIPE_FLAGS[1:])} go with it)")
    args.out = args.out or f"runs/{args.recipe}"
    problem = _folder_problem(Path(args.out))
    if problem:
        parser.error(f"argument --out: {problem}")


def _check_methods(parser, names, no_baselines):
    """Every ``--methods`` name must be a Table 1 row this command can run."""
    from .baselines import METHOD_NAMES
    from .experiments import SHIPPED

    unknown = [n for n in names if n not in SHIPPED and n not in METHOD_NAMES]
    if unknown:
        valid = ", ".join(repr(n) for n in (*SHIPPED, *METHOD_NAMES))
        parser.error(f"argument --methods: unknown {', '.join(map(repr, unknown))}; "
                     f"choose from {valid}")
    classical = [n for n in names if n in METHOD_NAMES]
    if no_baselines and classical:
        parser.error(f"argument --methods: classical baseline(s) {', '.join(map(repr, classical))} "
                     "can not run with --no-baselines")


def _check_models(parser, dataset, split="test"):
    """A render needs the dataset's object models (``MINIREG_BOP_MODELS`` or a download)."""
    from .data.models import bop_models_dir

    try:
        bop_models_dir(dataset)
    except FileNotFoundError as e:
        parser.error(f"argument --root: without --root, --dataset {dataset} renders its {split} "
                     f"split from the object models, and {e}")


def _check_checkpoints(parser, args):
    """``eval --checkpoint ROW=PATH``: a Table 1 learned row (once each) that this run scores,
    and a file; and no ``--update-cards``, whose cards describe the shipped files."""
    from .experiments import SHIPPED

    rows = [row for row, _ in args.checkpoint]
    for row, path in args.checkpoint:
        if row not in SHIPPED:
            parser.error(f"argument --checkpoint: unknown row {row!r}; choose from "
                         f"{', '.join(map(repr, SHIPPED))}")
        if rows.count(row) > 1:
            parser.error(f"argument --checkpoint: row {row!r} given more than once")
        if args.methods and row not in args.methods:
            parser.error(f"argument --checkpoint: row {row!r} is not among --methods")
        if not Path(path).is_file():
            parser.error(f"argument --checkpoint: no checkpoint file at {path} (row {row!r})")
    if args.update_cards:
        parser.error("argument --update-cards: the cards describe the shipped checkpoints; "
                     "run it without --checkpoint")


def check_eval(parser, args):
    """``eval`` flags that need each other or the file system."""
    from .data.datasets import get_dataset

    entry = get_dataset(args.dataset)
    if args.dataset == "synth":
        if args.root is not None:
            parser.error("argument --root: only for --dataset tudl/lm/lmo (minireg-synth is "
                         "generated into the data directory)")
    elif args.root is None:
        if entry.render is None:
            parser.error(f"argument --root: --dataset {args.dataset} needs --root DIR (the BOP "
                         f"dataset folder); download it with data_scripts/download_bop.py "
                         f"--dataset {args.dataset}")
        _check_models(parser, args.dataset, args.split)
    else:
        _check_root(parser, "--root", args.root)
        if problem := entry.folder_problem(args.root):
            parser.error(f"argument --root: {problem}")
        if args.split == "val":
            parser.error("argument --split: a BOP download has no val split; val is the "
                         "render's (run without --root)")
    if args.methods:
        _check_methods(parser, args.methods, args.no_baselines)
    if args.checkpoint:
        _check_checkpoints(parser, args)
    if args.split == "val" and (args.update_cards or args.bop_results):
        flag = "--update-cards" if args.update_cards else "--bop-results"
        parser.error(f"argument {flag}: only with the test split (it records test results); "
                     "run it without --split val")
    if args.starts > 1 and args.update_cards:
        parser.error("argument --update-cards: the cards hold the paper's single-start test "
                     "metrics; run it without --starts")
    for flag, value in (("--steps", args.steps), ("--inference-schedule", args.inference_schedule)):
        if value is not None and args.update_cards:
            parser.error("argument --update-cards: the cards hold the test metrics of their own "
                         f"inference settings; run it without {flag}")
    if args.out:
        out = Path(args.out)
        if out.is_dir():
            parser.error(f"argument --out: {out} is a folder; give a .json file path")
        _check_writable(parser, "--out", out.parent)
    if args.bop_results:
        dest = Path(args.bop_results)
        if dest.suffix == ".csv" and not BOP_RESULT_NAME.fullmatch(dest.name):
            parser.error(f"argument --bop-results: the BOP toolkit reads only files named "
                         f"METHOD_DATASET-SPLIT.csv (e.g. diff-dcp_{args.dataset}-test.csv), "
                         f"got {dest.name!r}; or give a folder")
        if dest.suffix not in ("", ".csv"):
            parser.error(f"argument --bop-results: a folder or a .csv file, got {dest}")
        _check_writable(parser, "--bop-results", dest.parent if dest.suffix else dest)


def _check_writable(parser, flag, folder):
    """``folder`` (a flag's destination folder) must exist and take new files: found before the
    evaluation runs, not after it."""
    if not folder.is_dir():
        state = "is a file, not a folder" if folder.exists() else "does not exist"
        parser.error(f"argument {flag}: folder {folder} {state}")
    if problem := _folder_problem(folder):
        parser.error(f"argument {flag}: {problem}")


# ---- the parser -------------------------------------------------------------------------------
