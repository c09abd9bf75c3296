"""The flags of the ``minireg`` command line: value types and the parser.

:mod:`minireg.cli` runs the commands; this module only says which flags exist and which values they
accept. A bad value ends in one ``usage ... error: argument --flag: ...`` line (exit code 2), never
in a traceback. Each command's parser carries its check as ``args.check``, from
:mod:`minireg.cli_checks` (flags that need each other or the file system).
"""

import argparse
import functools
import json
import math
from dataclasses import MISSING, fields

from .cli_checks import check_eval, check_export_command, check_train
from .data.datasets import DATASETS
from .diffusion import DiffusionConfig
from .nets import SURROGATE_NAMES
from .schedules import SCHEDULE_KINDS
from .starts import STARTS
from .train import MODES, TrainConfig

# ---- argparse value types: each raises ArgumentTypeError saying what is allowed ---------------

def _defaults(cls):
    """``{field: default}`` of a config dataclass: a flag's default is read here, never written
    a second time."""
    return {f.name: f.default for f in fields(cls) if f.default is not MISSING}


TRAIN, DIFFUSION = _defaults(TrainConfig), _defaults(DiffusionConfig)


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


def build_parser():
    """The ``minireg`` parser; ``args.command`` names the command, ``args.check`` (train, eval,
    export) validates the flags that need each other or the file system."""
    description = ("minireg: train the SE(3) diffusion registration networks (train), score them "
                   "beside the classical baselines (eval), turn a run state into a checkpoint "
                   "(export), generate minireg-synth (synth).")
    p = argparse.ArgumentParser(prog="minireg", description=description)
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train a surrogate (Alg. 1); see minireg.train")
    t.add_argument("--surrogate", choices=SURROGATE_NAMES, default=TRAIN["surrogate"],
                   help="the network")
    t.add_argument("--mode", choices=MODES, default=TRAIN["mode"])
    t.add_argument("--data", default="synth",
                   help="'synth' (minireg-synth), 'tudl-synth' / 'lmo-synth' (renders of the "
                        "benchmarks' objects), 'tudl-synth-wide' / 'lmo-synth-wide' (the same, "
                        "each training image perturbed its own way: sensor noise, mask errors, "
                        "occluders in the mask) or a real BOP dataset folder (with --dataset)")
    t.add_argument("--dataset", choices=[d for d in DATASETS if d != "synth"], default="tudl",
                   help="which BOP dataset --data points at (chooses the training split)")
    t.add_argument("--split", default=None, help="override the training split folder")
    t.add_argument("--epochs", type=positive_int, default=TRAIN["epochs"])
    t.add_argument("--batch-size", type=positive_int, default=TRAIN["batch_size"])
    t.add_argument("--lr", type=positive_float, default=TRAIN["lr"])
    t.add_argument("--seed", type=non_negative_int, default=TRAIN["seed"])
    t.add_argument("--schedule", choices=SCHEDULE_KINDS, default=DIFFUSION["schedule"])
    t.add_argument("--T", type=positive_int, default=DIFFUSION["T"])
    t.add_argument("--gamma", type=positive_float, default=DIFFUSION["gamma"])
    t.add_argument("--gamma-trans", type=non_negative_float, default=DIFFUSION["gamma_trans"])
    t.add_argument("--gamma-rot", type=non_negative_float, default=DIFFUSION["gamma_rot"])
    t.add_argument("--inference-steps", type=positive_int,
                   default=DIFFUSION["inference_steps"])
    t.add_argument("--net-kwargs", type=json_object, default=None,
                   help="JSON object of network constructor arguments")
    t.add_argument("--max-minutes", type=positive_float, default=TRAIN["max_minutes"],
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
    t.add_argument("--checkpoint-minutes", type=positive_float,
                   default=TRAIN["checkpoint_minutes"],
                   help="also save last.pt every this many minutes inside an epoch (--resume)")
    t.add_argument("--keep-epochs", action="store_true",
                   help="also keep each complete epoch's state as epochNNN.pt in --out, to choose "
                        "the epoch to export on val")
    t.add_argument("--match-weight", type=non_negative_float, default=TRAIN["match_weight"],
                   help="weight of the auxiliary correspondence loss beside Eq. 13 (DCP)")
    t.add_argument("--first-step-fraction", type=unit_fraction,
                   default=TRAIN["first_step_fraction"],
                   help="fraction of diffused pairs drawn at t = T, the reverse process's first "
                        "step (default 0: the paper's uniform t)")
    t.add_argument("--init", default=TRAIN["init"],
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
    t.set_defaults(check=functools.partial(check_train, t))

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
    e.add_argument("--preset", default=None, metavar="NAME",
                   help="also run the pipeline NAME that a learned row's card holds (its "
                        "'presets', chosen on val, e.g. 'best': starts and ICP), as '<row> (NAME)'")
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
    e.set_defaults(check=functools.partial(check_eval, e))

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
    x.set_defaults(check=functools.partial(check_export_command, x))

    s = sub.add_parser("synth", help="generate the minireg-synth benchmark into the data directory")
    s.add_argument("--split", nargs="+", default=["test"], choices=["train", "test"])
    return p
