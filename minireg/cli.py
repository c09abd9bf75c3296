"""The ``minireg`` command line: ``train``, ``eval``, ``export`` and ``synth``.

Only this module, :mod:`minireg.cli_args` (the flags and their types) and
:mod:`minireg.cli_checks` (their checks) deal with flags;
everything a command does is a library call a notebook can make too. Every flag is checked before
any data is built or any network trained: a bad value ends in one ``usage ... error: argument
--flag: ...`` line (exit code 2), never in a traceback.
"""

import errno
import json
import os
import shlex
import sys
import time
from pathlib import Path

from .allocator import reexec_with_jemalloc
from .cli_args import build_parser
from .cli_checks import export_path, train_config_from_args
from .data.datasets import RENDERS, WIDE_RENDERS

# ---- commands ---------------------------------------------------------------------------------

def _samples(dataset, root, split, limit=None, seed=0, flag="--root", wide=False):
    """Pairs of ``split`` of ``dataset`` (a :data:`~minireg.data.datasets.DATASETS` name): from the
    BOP folder ``root`` (the value of ``flag``), or from the dataset's render when ``root`` is None
    (its widened copy with ``wide``).

    Exits with one line when the BOP files are unreadable, or when every pair was skipped (after
    printing the :class:`~minireg.data.pair_config.PairReport` that says why, to stderr).
    """
    from .data.bop_format import BopFormatError
    from .data.datasets import get_dataset

    entry = get_dataset(dataset)
    kwargs = {} if root is None else {"seed": seed}
    try:
        pairs = entry.pairs(split, root, wide=wide, **kwargs)
    except BopFormatError as e:
        source = f"{flag} {root}" if root is not None else f"the {entry.title(False)} render"
        raise SystemExit(f"minireg: error: {source}: {e}") from None
    folder = entry.real_train_split if split == "train" and root else split
    where = f"{flag} {root} split {folder}" if root else f"{entry.title(False)} split {split}"
    report = pairs.report
    if not pairs.samples:
        if not (report.skipped or report.filtered):
            raise SystemExit(f"minireg: error: no targets in {where}: nothing to use")
        print(report, file=sys.stderr)
        raise SystemExit(f"minireg: error: no usable pairs in {where}: every instance was "
                         "skipped or filtered (report above)")
    if report.skipped:  # never silently: the fractions are over what was kept
        print(report, file=sys.stderr)
        print(f"minireg: {sum(report.skipped.values())} targets of {where} skipped "
              f"({', '.join(f'{r}: {n}' for r, n in report.skipped.items())}; report above); "
              f"{len(pairs.samples)} pairs kept", file=sys.stderr)
    samples = list(pairs.samples)
    if limit is not None:
        samples = samples[:limit]
    return samples, pairs


def cmd_train(args):
    if args.list_recipes or args.recipe:
        return _cmd_recipe(args)
    from .train import train

    if args.export:  # load the card writer now: a run that spans a code edit (hours, resumed
        from . import checkpoint  # noqa: F401  across sessions) exports with the code it began with
    config = getattr(args, "train_config", None) or train_config_from_args(args)
    render = args.data in RENDERS
    dataset = RENDERS[args.data] if render else args.dataset
    split = args.split or "train"
    samples, _ = _samples(dataset, None if render else args.data, split, args.limit, args.seed,
                          flag="--data", wide=args.data in WIDE_RENDERS and split == "train")
    from .data.dataset import Augment, PairDataset
    from .data.datasets import repeat_objects

    listed = samples
    if args.repeat_object:
        try:
            listed = repeat_objects(samples, dict(args.repeat_object))
        except ValueError as e:
            raise SystemExit(f"--repeat-object: {e}") from None
        print(f"--repeat-object {dict(args.repeat_object)}: {len(samples)} pairs listed as "
              f"{len(listed)}")
    dataset = PairDataset(listed, n_source=args.n_source, n_model=args.n_model,
                          augment=None if args.no_augment else Augment(), seed=args.seed)
    print(f"training {args.surrogate} ({args.mode}) on {len(dataset)} pairs from {args.data}:{split}")
    provenance = _provenance(args, samples, split)
    try:
        net, log = train(config, dataset, out_dir=args.out, resume=args.resume,
                         provenance=provenance)
    except (ValueError, FileExistsError) as e:  # a resume that does not fit the run, bad weights
        raise SystemExit(f"minireg train: error: {e}") from None
    if args.export and int(os.environ.get("RANK", "0")) == 0:  # under torchrun: rank 0 writes
        from .checkpoint import export_checkpoint

        path = export_path(args.export, Path(args.out).resolve().name)  # the run's own
        # provenance makes the card: one card per state, as minireg export writes it
        export_checkpoint(path, net, log, **log.get("provenance", provenance))
        print(f"wrote {path} and its card {path.with_suffix('.json').name}")
    return 0


def _cmd_recipe(args):
    """``train --list-recipes`` and ``train --recipe NAME [--out DIR]``."""
    from .recipes import RECIPES, run_recipe

    if args.list_recipes:
        print("\n".join(RECIPES))
        return 0
    card = run_recipe(args.recipe, args.out, limit=args.limit)
    path = Path(args.out) / f"{Path(RECIPES[args.recipe].checkpoint).name}.pt"
    print(f"wrote {path} and its card {path.with_suffix('.json').name} (recipe {args.recipe}, "
          f"{len(card['recipe']['stages'])} stages)")
    return 0


def _provenance(args, samples, split):
    """What a checkpoint card records of the run: its data, points per pair and command."""
    data = {"dataset": args.data, "split": split, "pairs": len(samples),
            "augment": not args.no_augment}
    if args.repeat_object:
        data["repeat_objects"] = {str(o): k for o, k in args.repeat_object}
    return {"data": data, "points": {"n_source": args.n_source, "n_model": args.n_model},
            "command": shlex.join(["minireg", *getattr(args, "argv", sys.argv[1:])])}


def cmd_export(args):
    """``minireg export RUN_STATE DEST``: a kept epoch (or ``last.pt``) as a checkpoint + card."""
    from .checkpoint import export_run_state

    path = export_path(args.dest, Path(args.run_state).resolve().parent.name)
    try:
        inference = {"schedule": args.inference_schedule} if args.inference_schedule else None
        card = export_run_state(args.run_state, path, net_options=args.net_options,
                                inference=inference)
    except ValueError as e:
        raise SystemExit(f"minireg export: error: {e}") from None
    src = card["exported_from"]
    print(f"wrote {path} and its card {path.with_suffix('.json').name} (from {args.run_state}: "
          f"{src['epoch']} complete epochs + {src['batch']} batches)")
    if args.net_options:
        print(f"with net options {json.dumps(args.net_options)} (net_config; card: net_options)")
    if args.inference_schedule:
        print(f"with a {args.inference_schedule} inference schedule (card: inference.schedule)")
    return 0


def cmd_eval(args):
    from .data.datasets import get_dataset
    from .evaluate import evaluate
    from .experiments import paired_lines, table1_methods, update_cards
    from .tables import table

    entry = get_dataset(args.dataset)
    samples, pairs = _samples(args.dataset, args.root, args.split, args.limit)
    report = pairs.report
    chosen = dict(args.checkpoint or [])
    try:
        methods, notes = table1_methods(args.methods, entry.checkpoints, not args.no_baselines,
                                        args.starts, checkpoints=chosen, refine=args.refine,
                                        steps=args.steps,
                                        inference_schedule=args.inference_schedule,
                                        preset=args.preset)
    except (FileNotFoundError, TypeError, ValueError) as e:
        if not chosen:  # the shipped rows alone raise none of these: a bug, not a bad flag
            raise
        raise SystemExit(f"minireg: error: --checkpoint: {e}") from None
    for note in notes:
        print(note)
    for row, path in chosen.items():
        print(f"{row}: {path} (--checkpoint), not the shipped checkpoint")
    if not methods:
        raise SystemExit("nothing to evaluate: no checkpoints and no baselines")
    bop_paths = _bop_results_paths(args.bop_results, methods, args.dataset)  # before the minutes
    title = entry.title(real=args.root is not None)
    name = title if args.split == "test" else f"{title} {args.split}"  # the table's column
    print(f"evaluating {len(methods)} methods on {len(samples)} {title} {args.split} pairs")
    if args.steps is not None:
        print(f"Diff- rows: {args.steps} reverse steps each (--steps; the paper: 5)")
    if args.inference_schedule is not None:
        print(f"Diff- rows: a fresh {args.inference_schedule} inference schedule "
              "(--inference-schedule), not their cards'")
    if args.starts > 1:
        print(f"learned rows: {args.starts} starts per pair, the best fit kept (--starts; not in "
              "the paper, see minireg.starts)")
    t0 = time.perf_counter()
    result = evaluate(methods, samples, progress=not args.quiet, batch_size=args.batch_size)
    result.skipped = {reason: {"count": n, "examples": report.examples.get(reason, [])}
                      for reason, n in report.skipped.items()}
    print(table({name: result}))
    missing = sum(report.skipped.values()) + len(pairs.samples) - len(samples)
    if missing:
        print(f"fractions over the {len(samples)} pairs evaluated; {missing} targets are not "
              f"among them ({sum(report.skipped.values())} skipped, "
              f"{len(pairs.samples) - len(samples)} beyond --limit)")
    for line in paired_lines(result):
        print(line)
    if args.batch_size > 1:
        stacked = [m for m, b in result.batch_sizes.items() if b > 1]
        print(f"ms: time per pair; {', '.join(stacked)} ran {args.batch_size} pairs per call "
              "(throughput), the others one pair per call (latency)")
    if args.per_object:
        print(table({name: result}, per_object=True))
    if args.update_cards:
        for path in update_cards(result, name, len(samples), entry.checkpoints):
            print(f"updated {path.name}")
    if args.out:
        result.to_json(args.out)
        print(f"saved per-instance results to {args.out}")
    if bop_paths:
        from .bop_results import write_method_results

        for method, path in write_method_results(bop_paths, result, samples).items():
            print(f"saved BOP results of {method} to {path}")
        if missing:
            print(f"note: these files hold {len(samples)} of the targets; the BOP toolkit counts "
                  f"the {missing} others as misses")
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


def _bop_results_paths(dest, methods, dataset):
    """``eval --bop-results DEST``: where each method's BOP results CSV goes
    (:func:`~minireg.bop_results.bop_results_paths`), or ``None`` without the flag. Checked before
    the evaluation runs: a ``.csv`` for several methods is refused at once, not after it."""
    from .bop_results import bop_results_paths

    if not dest:
        return None
    try:
        return bop_results_paths(dest, list(methods), dataset)
    except ValueError as e:
        raise SystemExit(f"--bop-results {e} with --methods") from None


def cmd_synth(args):
    from .data.synthetic import ensure_minireg_synth

    for split in args.split:
        print(ensure_minireg_synth(split=split))
    return 0


#: What each command runs, by its name in :func:`~minireg.cli_args.build_parser`.
COMMANDS = {"train": cmd_train, "eval": cmd_eval, "export": cmd_export, "synth": cmd_synth}


def main(argv=None):
    from_shell = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv  # the command line a card records
    if from_shell and args.command == "train":  # not for a call from Python (tests, notebooks)
        reexec_with_jemalloc()
    if hasattr(args, "check"):  # flags that need each other or the file system
        args.check(args)
    try:
        return COMMANDS[args.command](args)
    except OSError as e:  # a full disk mid-run: one line (minireg.atomic left no partial file)
        if e.errno != errno.ENOSPC:
            raise
        where = f": {e.filename}" if e.filename else ""
        raise SystemExit(f"minireg {args.command}: error: {e.strerror}{where}") from None


if __name__ == "__main__":
    sys.exit(main())
