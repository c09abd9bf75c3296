"""The flags of the ``minireg`` command line: value types, the parser, and the checks that run
before any data is built or any network trained.

:mod:`minireg.cli` runs the commands; this module only says which flags exist and which values they
accept. A bad value ends in one ``usage ... error: argument --flag: ...`` line (exit code 2), never
in a traceback. Each command's parser carries its check as ``args.check`` (flags that need each
other or the file system).
"""

import argparse
import functools
import inspect
import json
import math
import re
import tempfile
from pathlib import Path

from .data.datasets import DATASETS, RENDERS
from .nets import SURROGATE_NAMES
from .schedules import SCHEDULE_KINDS
from .starts import STARTS
from .train import MODES

# ---- argparse value types: each raises ArgumentTypeError saying what is allowed ---------------

def _number(text, convert, ok, allowed):
    """``convert(text)`` if it parses and passes ``ok``; else an error saying ``allowed``."""
    try:
        value = convert(text)
    except ValueError:
        value = None
    if value is None or not ok(value):
        raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
    return value


def row_checkpoint(text):
    """``ROW=PATH`` (``eval --checkpoint``) -> ``(row, path)``; both parts non-empty."""
    row, sep, path = str(text).partition("=")
    if not sep or not row.strip() or not path.strip():
        raise argparse.ArgumentTypeError(f"must be ROW=PATH (e.g. Diff-DCP=runs/x/epoch003.pt), "
                                         f"got {text!r}")
    return row.strip(), path.strip()


def positive_int(text):
    """An integer >= 1 (counts: epochs, pairs, points, steps, batch sizes)."""
    return _number(text, int, lambda v: v >= 1, "an integer >= 1")


def non_negative_int(text):
    """An integer >= 0 (seeds)."""
    return _number(text, int, lambda v: v >= 0, "an integer >= 0")


def positive_float(text):
    """A finite number > 0 (rates, scales, minutes); rejects nan and inf."""
    return _number(text, float, lambda v: math.isfinite(v) and v > 0, "a finite number > 0")


def non_negative_float(text):
    """A finite number >= 0 (per-component noise scales: 0 turns that component off)."""
    return _number(text, float, lambda v: math.isfinite(v) and v >= 0, "a finite number >= 0")


def unit_fraction(text):
    """A number in [0, 1]."""
    return _number(text, float, lambda v: 0.0 <= v <= 1.0, "a number in [0, 1]")


def object_copies(text):
    """``OBJ=K``: an object id >= 1 and a number of copies >= 1, as ``(obj, K)``."""
    obj, sep, copies = text.partition("=")
    try:
        pair = (int(obj), int(copies)) if sep else None
    except ValueError:
        pair = None
    if pair is None or min(pair) < 1:
        raise argparse.ArgumentTypeError(f"must be OBJ=K with an object id and a count >= 1, "
                                         f"e.g. 2=2, got {text!r}")
    return pair


def json_object(text):
    """A JSON object (``dict``), e.g. ``'{"emb_dims": 64}'``."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(
            f"must be a JSON object like '{{\"emb_dims\": 64}}', got {text!r} "
            f"({e.msg} at character {e.pos})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(
            f"must be a JSON object like '{{\"emb_dims\": 64}}', got a JSON "
            f"{type(value).__name__}: {text!r}")
    return value


# ---- checks that need several flags or the file system, run before any heavy work -----------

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
    (the defaults of its :class:`~minireg.data.pairs.PairConfig`)."""
    from .data.pairs import PairConfig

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
        known = ", ".join(inspect.signature(SURROGATES[model]).parameters)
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


def _check_export_command(parser, args):
    """``export RUN_STATE DEST``: the run state must be a file, DEST a writable ``.pt``."""
    if not Path(args.run_state).is_file():
        parser.error(f"argument run_state: no file at {args.run_state}")
    _check_export(parser, args.dest, Path(args.run_state).resolve().parent.name, args.force,
                  "argument dest")


#: The name the BOP toolkit's ``parse_result_filename`` accepts: ``METHOD_DATASET-SPLIT.csv``.
BOP_RESULT_NAME = re.compile(r"[A-Za-z0-9-]+_[A-Za-z0-9]+-[A-Za-z0-9]+(_[A-Za-z0-9]+)?\.csv")

#: What ``train --recipe`` takes besides itself: a recipe holds every other setting.
RECIPE_FLAGS = ("--recipe", "--out", "--limit")


def _check_train(parser, args):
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
    from .nets import surrogate_class

    if args.match_weight and not surrogate_class(args.surrogate).returns_matches:
        parser.error(f"argument --match-weight: {args.surrogate} returns no soft correspondences")
    if args.net_kwargs:
        _check_net_kwargs(parser, args.surrogate, args.net_kwargs)
    k = (args.net_kwargs or {}).get("k")
    fewest = min((n for n in (args.n_source, args.n_model) if n is not None), default=None)
    if isinstance(k, int) and fewest is not None and k > fewest:
        parser.error(f"argument --net-kwargs: k = {k} neighbours, more than the {fewest} points "
                     "per cloud (--n-source / --n-model)")
    from .train import run_in_folder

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


def _check_eval(parser, args):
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

def build_parser():
    """The ``minireg`` parser; ``args.command`` names the command, ``args.check`` (train, eval,
    export) validates the flags that need each other or the file system."""
    description = ("minireg: train the SE(3) diffusion registration networks (train), score them "
                   "beside the classical baselines (eval), turn a run state into a checkpoint "
                   "(export), generate minireg-synth (synth).")
    p = argparse.ArgumentParser(prog="minireg", description=description)
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train a surrogate (Alg. 1); see minireg.train")
    t.add_argument("--surrogate", "--model", dest="surrogate", choices=SURROGATE_NAMES,
                   default="dcp", help="the network (--model: the same flag, as older cards spell it)")
    t.add_argument("--mode", choices=MODES, default="diffusion")
    t.add_argument("--data", default="synth",
                   help="'synth' (minireg-synth), 'tudl-synth' / 'lmo-synth' (renders of the "
                        "benchmarks' objects) or a real BOP dataset folder (with --dataset)")
    t.add_argument("--dataset", choices=[d for d in DATASETS if d != "synth"], default="tudl",
                   help="which BOP dataset --data points at (chooses the training split)")
    t.add_argument("--split", default=None, help="override the training split folder")
    t.add_argument("--epochs", type=positive_int, default=20)
    t.add_argument("--batch-size", type=positive_int, default=32)
    t.add_argument("--lr", type=positive_float, default=1e-3)
    t.add_argument("--seed", type=non_negative_int, default=0)
    t.add_argument("--schedule", choices=SCHEDULE_KINDS, default="cosine")
    t.add_argument("--T", type=positive_int, default=200)
    t.add_argument("--gamma", type=positive_float, default=0.1)
    t.add_argument("--gamma-trans", type=non_negative_float, default=None)
    t.add_argument("--gamma-rot", type=non_negative_float, default=None)
    t.add_argument("--inference-steps", type=positive_int, default=5)
    t.add_argument("--net-kwargs", type=json_object, default=None,
                   help="JSON object of network constructor arguments")
    t.add_argument("--max-minutes", type=positive_float, default=None,
                   help="wall-time budget (default: no limit); under torchrun the processes stop "
                        "together, when the first of them reaches it")
    t.add_argument("--limit", type=positive_int, default=None, help="use only the first N pairs")
    t.add_argument("--n-source", type=positive_int, default=None,
                   help="source points per training pair (a fresh random subset each epoch)")
    t.add_argument("--n-model", type=positive_int, default=None,
                   help="model points per training pair")
    t.add_argument("--repeat-object", type=object_copies, action="append", default=None,
                   metavar="OBJ=K", help="list object OBJ's pairs K times per epoch (repeatable)")
    t.add_argument("--no-augment", action="store_true")
    t.add_argument("--share-models", action="store_true",
                   help="encode each object's model cloud once per batch (same gradients, faster)")
    t.add_argument("--checkpoint-minutes", type=positive_float, default=None,
                   help="also save last.pt every this many minutes inside an epoch (--resume)")
    t.add_argument("--keep-epochs", action="store_true",
                   help="also keep each complete epoch's state as epochNNN.pt in --out, to choose "
                        "the epoch to export on val")
    t.add_argument("--match-weight", type=non_negative_float, default=0.0,
                   help="weight of the auxiliary correspondence loss beside Eq. 13 (DCP)")
    t.add_argument("--first-step-fraction", type=unit_fraction, default=0.0,
                   help="fraction of diffused pairs drawn at t = T, the reverse process's first "
                        "step (default 0: the paper's uniform t)")
    t.add_argument("--init", default=None,
                   help="start from this checkpoint's weights (same network config), fresh "
                        "optimiser")
    t.add_argument("--recipe", default=None,
                   help="grow a shipped checkpoint again by its recipe (minireg.recipes): every "
                        "stage in order, resumable (run the same command again), exported with "
                        "its card; takes only --out (default runs/NAME) and --limit")
    t.add_argument("--list-recipes", action="store_true", help="print the recipes' names")
    t.add_argument("--out", default=None,
                   help="run folder (last.pt, log.json; default runs/latest, with --recipe "
                        "runs/NAME)")
    t.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last.pt (same settings; budgets may "
                        "grow)")
    t.add_argument("--export", default=None,
                   help="write the trained network at the end as this .pt checkpoint with its "
                        "card (a folder: FOLDER/<--out's name>.pt)")
    t.add_argument("--force", action="store_true",
                   help="let --export replace an existing checkpoint")
    t.set_defaults(check=functools.partial(_check_train, t))

    e = sub.add_parser("eval", help="evaluate shipped checkpoints and baselines (Table 1 layout)")
    e.add_argument("--dataset", choices=list(DATASETS), default="synth")
    e.add_argument("--root", default=None, help="BOP dataset folder for tudl/lm/lmo")
    e.add_argument("--split", choices=["test", "val"], default="test",
                   help="the pairs to score: test (default), or the render's val split, where "
                        "epochs and settings are chosen")
    e.add_argument("--methods", nargs="+", default=None, help="row names to run (default: all)")
    e.add_argument("--checkpoint", action="append", type=row_checkpoint, default=None,
                   metavar="ROW=PATH",
                   help="run this checkpoint, or a run state of minireg train (last.pt, "
                        "epochNNN.pt), as ROW instead of the shipped one; repeatable")
    e.add_argument("--starts", type=int, choices=STARTS, default=1,
                   help="registrations per pair for the learned rows, from the scan turned by a "
                        "rotation group; the best fit to the model is kept (default 1: the "
                        "paper's single start)")
    e.add_argument("--steps", type=positive_int, default=None,
                   help="reverse steps of the Diff- rows (default: each card's, the paper's 5); "
                        "choose it on --split val")
    e.add_argument("--inference-schedule", choices=SCHEDULE_KINDS, default=None,
                   help="kind of the Diff- rows' fresh inference schedule (default: each card's, "
                        "chosen on val; else the training kind); choose it on --split val")
    e.add_argument("--no-baselines", action="store_true")
    e.add_argument("--refine", action="store_true",
                   help="also run each learned row followed by point-to-plane ICP from its pose "
                        "('<row> + ICP' rows; not in the paper; needs Open3D)")
    e.add_argument("--limit", type=positive_int, default=None,
                   help="use only the first N pairs")
    e.add_argument("--batch-size", type=positive_int, default=1,
                   help="pairs per call for the learned methods (time per pair = throughput)")
    e.add_argument("--per-object", action="store_true")
    e.add_argument("--out", default=None, help="save per-instance results as JSON")
    e.add_argument("--bop-results", default=None, metavar="FILE.csv|DIR",
                   help="write the BOP toolkit's results CSV (eval_bop19_pose.py scores it): "
                        "FILE.csv for one method, else one METHOD_DATASET-test.csv per method "
                        "in DIR")
    e.add_argument("--quiet", action="store_true")
    e.add_argument("--update-cards", action="store_true",
                   help="write the shipped checkpoints' test metrics into their cards")
    e.set_defaults(check=functools.partial(_check_eval, e))

    x = sub.add_parser("export", help="write a run state (last.pt, or an epochNNN.pt of "
                       "--keep-epochs) as a checkpoint with its card")
    x.add_argument("run_state", help="a run state file of minireg train (in its --out folder)")
    x.add_argument("dest", help="the .pt checkpoint to write, with its card beside it (a "
                                "folder: FOLDER/<the run folder's name>.pt)")
    x.add_argument("--force", action="store_true", help="replace an existing checkpoint")
    x.add_argument("--net-options", type=json_object, default=None, metavar="JSON",
                   help="weightless network options to set in the checkpoint, chosen on val "
                        "after training, e.g. '{\"num_iter_reverse\": 5}' for RPMNet")
    x.add_argument("--inference-schedule", choices=SCHEDULE_KINDS, default=None,
                   help="record in the card the kind of inference schedule chosen on val "
                        "(minireg eval --split val --inference-schedule); default: the training "
                        "kind")
    x.set_defaults(check=functools.partial(_check_export_command, x))

    s = sub.add_parser("synth", help="generate the minireg-synth benchmark into the data directory")
    s.add_argument("--split", nargs="+", default=["test"], choices=["train", "test"])
    return p
