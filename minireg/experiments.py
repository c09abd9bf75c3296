"""The paper's experiments as recipes: the methods of Table 1 and Table 2, checkpoint cards and the
paired-bootstrap comparison line (the paper's own numbers are in :mod:`minireg.paper`).

Library layers below this one (:mod:`minireg.inference`, :mod:`minireg.baselines`,
:mod:`minireg.evaluate`) know nothing of tables; :mod:`minireg.cli` only parses flags and calls the
functions here, which a notebook can call too.
"""

import json

from .checkpoint import checkpoint_path
from .inference import Registrar
from .nets import surrogate_class

#: Shipped checkpoints, by the row names of the paper's Table 1.
SHIPPED = {"DCP": "dcp", "Diff-DCP": "diff-dcp", "RPMNet": "rpmnet", "Diff-RPMNet": "diff-rpmnet"}


# ---- Table 1 and Table 2: which registrars run ------------------------------------------------

def shipped_methods(names=None, steps=None, folder="", starts=1, checkpoints=None,
                    inference_schedule=None):
    """Methods for the shipped checkpoints present, keyed by Table 1 row name.

    Each row runs with the settings its card stores (:meth:`Registrar.from_checkpoint
    <minireg.inference.Registrar.from_checkpoint>`): ``Diff-*`` rows the reverse process (the
    paper's 5 steps), plain rows one network call. Missing checkpoints are skipped and listed in
    the returned ``missing`` list.

    Args:
        steps: reverse steps of the ``Diff-*`` rows instead of their cards' (an integer >= 1);
            the plain rows still make one call.
        inference_schedule: the kind of the ``Diff-*`` rows' inference schedule (``"cosine"``,
            ``"linear"``) instead of their cards'.
        folder: the dataset's checkpoint folder under :data:`~minireg.checkpoint.CHECKPOINT_DIR` (a
            :class:`~minireg.data.datasets.DatasetEntry`'s ``checkpoints``; ``""``: minireg-synth).
        starts: registrations per pair, best fit kept (:class:`~minireg.inference.Registrar`).
        checkpoints: optional ``{row: path}``: run that checkpoint or training run state
            (``epochNNN.pt``, to choose an epoch on val) as the row instead of the shipped one.
    Raises:
        ValueError: a ``checkpoints`` row that is not in :data:`SHIPPED`.
        TypeError: a ``checkpoints`` file that holds another network than its row's (a DCP for
            ``"Diff-RPMNet"``).
    """
    checkpoints = dict(checkpoints or {})
    unknown = sorted(set(checkpoints) - set(SHIPPED))
    if unknown:
        raise ValueError(f"checkpoints: unknown row(s) {unknown}; rows are {list(SHIPPED)}")
    methods, missing = {}, []
    for row, stem in SHIPPED.items():
        if names and row not in names:
            continue
        ckpt = f"{folder}/{stem}" if folder else stem
        if row in checkpoints:
            ckpt = checkpoints[row]
        elif not checkpoint_path(ckpt).exists():
            missing.append(row)
            continue
        overrides = {"starts": starts, **_row_settings(row, steps, inference_schedule)}
        method = Registrar.from_checkpoint(ckpt, **overrides)
        network = surrogate_class(stem.removeprefix("diff-"))
        if not isinstance(method.net, network):
            raise TypeError(f"checkpoints: {ckpt} holds {type(method.net).__name__} weights, not "
                             f"the {row} row's {network.__name__}")
        methods[row] = method
    return methods, missing


def _row_settings(row, steps=None, inference_schedule=None):
    """The registrar settings a row fixes: ``Diff-*`` rows the given steps and schedule kind (if
    any), plain rows one call, whatever a run state's mode says (DiffAug trains as diffusion)."""
    if not row.startswith("Diff-"):
        return {"steps": 1, "schedule": None}
    return {**({"steps": steps} if steps else {}),
            **({"schedule": inference_schedule} if inference_schedule else {})}


def preset_methods(methods, preset):
    """The pipeline ``preset`` of each learned row in ``methods`` whose card names it (its
    ``"presets"``, chosen on val: several starts, ICP, ...), as rows ``"<row> (<preset>)"`` on
    the same network (:meth:`~minireg.inference.Registrar.with_preset`).

    Returns:
        ``(methods, missing)``: ``{"<row> (<preset>)": registrar}`` and the rows without it.
    """
    found, missing = {}, []
    for row, method in methods.items():
        if preset in (method.card or {}).get("presets", {}):
            found[f"{row} ({preset})"] = method.with_preset(preset, **_row_settings(row))
        else:
            missing.append(row)
    return found, missing


def _after_each_row(methods, extra, name_of):
    """``methods`` with ``extra[name_of(row)]``, where there is one, right after each ``row``."""
    out = {}
    for row, method in methods.items():
        out[row] = method
        if name_of(row) in extra:
            out[name_of(row)] = extra[name_of(row)]
    return out


def table1_methods(names=None, folder="", baselines=True, starts=1, checkpoints=None,
                   refine=False, steps=None, inference_schedule=None, preset=None):
    """The rows of Table 1 that can run here: the shipped checkpoints, then the classical rows.

    Args:
        names: row names to keep (``None``: all).
        folder: the dataset's checkpoint folder (see :func:`shipped_methods`).
        baselines: add the classical rows (skipped, with a note, when Open3D is missing).
        starts: each learned row's registrations per pair (:mod:`minireg.starts`; 1: the paper's).
        checkpoints: ``{row: path}`` run in place of the shipped ones (see :func:`shipped_methods`).
        refine: also run each learned row followed by point-to-plane ICP from its pose, as a row
            ``"<row> + ICP"`` after it (:func:`~minireg.baselines.refined`; not in the paper).
        steps: reverse steps of the ``Diff-*`` rows (``None``: their cards', the paper's 5).
        inference_schedule: the kind of their inference schedule (``None``: their cards').
        preset: also run the pipeline of this name that a shipped row's card holds
            (:func:`preset_methods`), as a row ``"<row> (<preset>)"`` after the row.
    Returns:
        ``(methods, notes)``: ``{row: method}`` and the lines saying what was left out and why.
    """
    methods, missing = shipped_methods(names, steps=steps, folder=folder, starts=starts,
                                       checkpoints=checkpoints,
                                       inference_schedule=inference_schedule)
    notes = [f"note: no shipped checkpoint for {', '.join(missing)}"] if missing else []
    if preset is not None:
        shipped = {row: m for row, m in methods.items() if row not in (checkpoints or {})}
        extra, without = preset_methods(shipped, preset)
        methods = _after_each_row(methods, extra, lambda row: f"{row} ({preset})")
        if without:
            notes.append(f"note: no preset {preset!r} in the cards of {', '.join(without)}")
    if refine or baselines:
        from . import baselines as classical_rows  # imports Open3D, which prints in Jupyter
    if refine and classical_rows.open3d_available():
        extra = {f"{row} + ICP": classical_rows.refined(m, f"{row} + ICP")
                 for row, m in methods.items()}
        methods = _after_each_row(methods, extra, lambda row: f"{row} + ICP")
    elif refine:
        notes.append("note: the '+ ICP' rows (refine) skipped: Open3D is not available")
    if baselines:
        try:
            classical = classical_rows.classical_methods()
        except ImportError as e:
            notes.append(f"note: classical baselines skipped: {e}")
            classical = {}
        methods.update({k: v for k, v in classical.items() if not names or k in names})
    return methods, notes


#: Table 2's retrained blocks: Diff-DCP trained on minireg-synth by the shipped recipe with one
#: setting changed (``tests/benchmarks/bench_ablation.py`` gives the commands), row -> checkpoint.
#: Each block's default row (the paper's ``*``) is the shipped Diff-DCP itself (cosine, T = 200).
RETRAINED = {
    "trained-schedule": {"Linear schedule": "ablation/diff-dcp-linear-T200",
                         "Cosine schedule": "diff-dcp"},
    "T": {"Train. steps T=50": "ablation/diff-dcp-cosine-T50",
          "Train. steps T=100": "ablation/diff-dcp-cosine-T100",
          "Train. steps T=200": "diff-dcp"},
}

def retrained_methods(block, seed=0):
    """``{row: Registrar}`` of a retrained Table 2 block (:data:`RETRAINED`), each checkpoint with
    the reverse process of its own card (a fresh 5-step schedule of the kind it was trained with).

    Raises:
        FileNotFoundError: a checkpoint of the block is missing (the message names it and the
            benchmark that trains it).
    """
    methods = {}
    for row, ckpt in RETRAINED[block].items():
        if not checkpoint_path(ckpt).exists():
            raise FileNotFoundError(
                f"Table 2 block {block!r}, row {row!r}: no checkpoint {ckpt!r} under "
                f"{checkpoint_path(ckpt).parent}; tests/benchmarks/bench_ablation.py --help gives the command "
                "that trains it")
        methods[row] = Registrar.from_checkpoint(ckpt, seed=seed)
    return methods


def ablation_methods(model="dcp", block="top", seed=0):
    """Methods for one block of the paper's Table 2, from the shipped checkpoints.

    Blocks: ``"top"`` (plain / +DiffAug (one step) / +DiffAug+Rev. (reverse process)),
    ``"inference"`` (random vs deterministic reverse process), ``"steps"`` (1..5 reverse steps,
    the paper's Fig. 3), ``"schedule"`` (a fresh cosine vs linear inference schedule, the same
    network), for RPMNet ``"inner"`` (its inner iterations per reverse step), and for DCP the
    retrained blocks ``"trained-schedule"`` and ``"T"`` (:func:`retrained_methods`; the paper
    retrains Diff-DCP only).
    """
    label = {"dcp": "DCP", "rpmnet": "RPMNet"}[model]
    if block in RETRAINED:
        if model != "dcp":
            raise ValueError(f"block {block!r} retrains Diff-DCP only (as the paper does), "
                             f"not {model!r}")
        return retrained_methods(block, seed)
    diff = Registrar.from_checkpoint(f"diff-{model}", seed=seed)
    run, config = diff.replace, diff.config  # the card's settings, fields changed by name

    if block == "top":
        return {label: Registrar.from_checkpoint(model),
                f"{label}+DiffAug": run(steps=1), f"{label}+DiffAug+Rev.": diff}
    if block == "inference":
        return {"Random infer.": run(deterministic=False), "Deterministic infer.": diff}
    if block == "steps":
        return {f"{n} step{'s' * (n > 1)}": run(steps=n) for n in range(1, config.steps + 1)}
    if block == "schedule":
        return {f"{s.capitalize()} schedule": run(schedule=s) for s in ("linear", "cosine")}
    if block == "inner":
        return {f"{label} inner x{k}": Registrar(diff.net, diff.diffusion, config,
                                                 surrogate_kwargs={"num_iter": k})
                for k in (1, 2, 3, 5)}
    raise ValueError(f"unknown block {block!r}: choose top, inference, steps, schedule, inner, "
                     f"{' or '.join(RETRAINED)}")


# ---- reading a Table 1 result -----------------------------------------------------------------

def paired_line(result, plain, diff):
    """How the ``Diff-`` row differs from its plain row at 5 deg and 1 cm, on the same pairs."""
    parts = []
    for field, threshold, unit in (("re_deg", 5, " deg"), ("te_cm", 1, " cm")):
        b = result.paired_bootstrap(plain, diff, field, threshold)
        parts.append(f"{threshold}{unit} {b['diff']:+.2f} ({b['low']:+.2f}..{b['high']:+.2f}; "
                     f"{b['only_b']} pairs gained, {b['only_a']} lost)")
    return f"{diff} vs {plain}, 95% paired-bootstrap interval: " + ", ".join(parts)


def paired_lines(result):
    """:func:`paired_line` for each plain row whose ``Diff-`` row ran too (DCP, then RPMNet)."""
    return [paired_line(result, plain, f"Diff-{plain}") for plain in ("DCP", "RPMNet")
            if {plain, f"Diff-{plain}"} <= set(result.methods)]


# ---- checkpoint cards ---------------------------------------------------------------------------

def update_cards(result, dataset, n_pairs, folder="", rows=None):
    """Write each shipped checkpoint's test metrics from ``result`` into its JSON card.

    Args:
        result: an :class:`~minireg.results.EvalResult` with Table 1 row names.
        dataset: the test set, in words.
        n_pairs: how many test pairs ran.
        folder: the dataset's checkpoint folder (see :func:`shipped_methods`).
        rows: ``{row: checkpoint name}`` to write instead of Table 1's (e.g. a block of
            :data:`RETRAINED`); names are relative to :data:`~minireg.checkpoint.CHECKPOINT_DIR`, ``folder`` unused.
    Returns:
        the paths of the cards written.
    """
    written = []
    if rows is None:
        rows = {row: f"{folder}/{stem}" if folder else stem for row, stem in SHIPPED.items()}
    for row, ckpt in rows.items():
        if row not in result.methods:
            continue
        path = checkpoint_path(ckpt).with_suffix(".json")
        card = json.loads(path.read_text())
        s = result.summary(row)
        card["test_metrics"] = {"dataset": dataset, "split": "test", "pairs": n_pairs,
                                **{k: round(v, 4) for k, v in s.items() if isinstance(v, float)}}
        path.write_text(json.dumps(card, indent=1) + "\n")
        written.append(path)
    return written
