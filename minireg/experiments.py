"""The paper's experiments as recipes: the methods of Table 1 and Table 2, checkpoint cards, the
paired-bootstrap comparison line and the classical baselines' grid search.

Library layers below this one (:mod:`minireg.inference`, :mod:`minireg.baselines`,
:mod:`minireg.evaluate`) know nothing of tables; :mod:`minireg.cli` only parses flags and calls the
functions here, which a notebook can call too.
"""

import itertools
import json
from dataclasses import replace

import numpy as np
from tqdm.auto import tqdm

from .checkpoint import checkpoint_path
from .evaluate import evaluate
from .inference import Registrar
from .nets import surrogate_class
from .results import summary_metrics
from .tables import render_table  # the padded markdown of every Table 1 print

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


def preset_methods(rows, preset, folder=""):
    """The pipeline ``preset`` of each shipped row in ``rows`` whose card names it (its
    ``"presets"``, chosen on val: several starts, ICP, ...), as rows ``"<row> (<preset>)"``.

    Returns:
        ``(methods, missing)``: ``{"<row> (<preset>)": registrar}`` and the rows without it.
    """
    methods, missing = {}, []
    for row in rows:
        ckpt = f"{folder}/{SHIPPED[row]}" if folder else SHIPPED[row]
        card = json.loads(checkpoint_path(ckpt).with_suffix(".json").read_text())
        if preset in card.get("presets", {}):
            methods[f"{row} ({preset})"] = Registrar.from_checkpoint(ckpt, preset=preset,
                                                                     **_row_settings(row))
        else:
            missing.append(row)
    return methods, missing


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
        shipped = [row for row in methods if row not in (checkpoints or {})]
        extra, without = preset_methods(shipped, preset, folder)
        learned, methods = methods, {}
        for row, method in learned.items():  # each preset row right after its row
            methods[row] = method
            if f"{row} ({preset})" in extra:
                methods[f"{row} ({preset})"] = extra[f"{row} ({preset})"]
        if without:
            notes.append(f"note: no preset {preset!r} in the cards of {', '.join(without)}")
    if refine or baselines:
        from . import baselines as classical_rows  # imports Open3D, which prints in Jupyter
    if refine and classical_rows.open3d_available():
        learned, methods = methods, {}
        for row, method in learned.items():  # each "+ ICP" row right after its learned row
            methods[row] = method
            methods[f"{row} + ICP"] = classical_rows.refined(method, f"{row} + ICP")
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

#: The paper's Table 1 (real TUD-L, LINEMOD and Occluded-LINEMOD, BOP'19 test targets): row ->
#: dataset -> fractions of instances below (5 deg, 10 deg, 1 cm, 2 cm) of RE and of its TE (the
#: squared distance, so the cm columns are cm^2). The classical rows first, then the learned
#: baselines it compares with, then its four rows (DCP, Diff-DCP, RPMNet, Diff-RPMNet). A dataset a
#: row has no entry for (RIENet beyond TUD-L) is left out.
PAPER_TABLE1 = {
    "ICP": {"TUD-L": (0.02, 0.02, 0.01, 0.14), "LINEMOD": (0.00, 0.01, 0.04, 0.27),
            "Occluded-LINEMOD": (0.01, 0.01, 0.07, 0.36)},
    "FGR": {"TUD-L": (0.00, 0.01, 0.04, 0.25), "LINEMOD": (0.00, 0.00, 0.05, 0.31),
            "Occluded-LINEMOD": (0.00, 0.00, 0.08, 0.43)},
    "TEASER": {"TUD-L": (0.13, 0.17, 0.03, 0.22), "LINEMOD": (0.01, 0.03, 0.03, 0.21),
               "Occluded-LINEMOD": (0.01, 0.02, 0.04, 0.26)},
    "S4PCS": {"TUD-L": (0.30, 0.50, 0.05, 0.40), "LINEMOD": (0.02, 0.09, 0.04, 0.31),
              "Occluded-LINEMOD": (0.01, 0.03, 0.06, 0.31)},
    "IDAM": {"TUD-L": (0.03, 0.05, 0.02, 0.08), "LINEMOD": (0.00, 0.01, 0.03, 0.16),
             "Occluded-LINEMOD": (0.00, 0.02, 0.07, 0.26)},
    "FMR": {"TUD-L": (0.02, 0.09, 0.02, 0.06), "LINEMOD": (0.00, 0.01, 0.07, 0.17),
            "Occluded-LINEMOD": (0.00, 0.00, 0.09, 0.18)},
    "RGM": {"TUD-L": (0.00, 0.00, 0.02, 0.03), "LINEMOD": (0.00, 0.00, 0.07, 0.15),
            "Occluded-LINEMOD": (0.00, 0.00, 0.09, 0.22)},
    "RIENet": {"TUD-L": (0.00, 0.00, 0.06, 0.11)},
    "MN-IDAM": {"TUD-L": (0.36, 0.46, 0.23, 0.47), "LINEMOD": (0.01, 0.07, 0.13, 0.38),
                "Occluded-LINEMOD": (0.02, 0.08, 0.15, 0.44)},
    "MN-DCP": {"TUD-L": (0.70, 0.81, 0.71, 0.86), "LINEMOD": (0.10, 0.27, 0.26, 0.60),
               "Occluded-LINEMOD": (0.07, 0.19, 0.24, 0.57)},
    "DCP": {"TUD-L": (0.23, 0.62, 0.04, 0.26), "LINEMOD": (0.06, 0.22, 0.11, 0.27),
            "Occluded-LINEMOD": (0.03, 0.12, 0.11, 0.27)},
    "Diff-DCP": {"TUD-L": (0.65, 0.85, 0.73, 0.94), "LINEMOD": (0.22, 0.51, 0.65, 0.82),
                 "Occluded-LINEMOD": (0.10, 0.29, 0.38, 0.57)},
    "RPMNet": {"TUD-L": (0.73, 0.97, 0.89, 0.94), "LINEMOD": (0.05, 0.18, 0.22, 0.45),
               "Occluded-LINEMOD": (0.03, 0.13, 0.22, 0.40)},
    "Diff-RPMNet": {"TUD-L": (0.90, 0.98, 0.98, 0.99), "LINEMOD": (0.18, 0.47, 0.51, 0.72),
                    "Occluded-LINEMOD": (0.12, 0.29, 0.36, 0.52)},
}

#: The paper's Table 2 (Diff-DCP; real TUD-L, LINEMOD and Occluded-LINEMOD): row -> dataset ->
#: fractions below (5 deg, 10 deg, 1 cm, 2 cm). Its first and default rows are Table 1's DCP and
#: Diff-DCP (DCP+DiffAug+Rev.: cosine, T = 200, deterministic); the default is repeated in every
#: block, as the paper's starred rows.
PAPER_TABLE2 = {
    "DCP": PAPER_TABLE1["DCP"],
    "DCP+DiffAug": {"TUD-L": (0.48, 0.82, 0.56, 0.88), "LINEMOD": (0.16, 0.42, 0.52, 0.71),
                    "Occluded-LINEMOD": (0.07, 0.24, 0.33, 0.51)},
    "DCP+DiffAug+Rev.": PAPER_TABLE1["Diff-DCP"],
    "Linear schedule": {"TUD-L": (0.78, 0.93, 0.93, 0.97), "LINEMOD": (0.16, 0.44, 0.56, 0.75),
                        "Occluded-LINEMOD": (0.10, 0.26, 0.35, 0.54)},
    "Random infer.": {"TUD-L": (0.63, 0.86, 0.68, 0.92), "LINEMOD": (0.22, 0.50, 0.62, 0.80),
                      "Occluded-LINEMOD": (0.11, 0.29, 0.38, 0.55)},
    "Train. steps T=50": {"TUD-L": (0.61, 0.83, 0.65, 0.87), "LINEMOD": (0.19, 0.47, 0.54, 0.73),
                          "Occluded-LINEMOD": (0.10, 0.27, 0.35, 0.55)},
    "Train. steps T=100": {"TUD-L": (0.70, 0.92, 0.87, 0.95), "LINEMOD": (0.18, 0.46, 0.61, 0.80),
                           "Occluded-LINEMOD": (0.12, 0.28, 0.42, 0.57)},
}
for _default in ("Cosine schedule", "Deterministic infer.", "Train. steps T=200"):
    PAPER_TABLE2[_default] = PAPER_TABLE2["DCP+DiffAug+Rev."]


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
    net, diffusion, config = diff.net, diff.diffusion, diff.config  # the card's settings

    def run(**overrides):
        return Registrar(net, diffusion, config, **overrides)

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
        return {f"{label} inner x{k}": Registrar(net, diffusion, config,
                                                 surrogate_kwargs={"num_iter": k})
                for k in (1, 2, 3, 5)}
    raise ValueError(f"unknown block {block!r}: choose top, inference, steps, schedule, inner, "
                     f"{' or '.join(RETRAINED)}")


#: The summary keys of the columns of Tables 1 and 2, in the paper's order.
TABLE2_KEYS = ("re_5deg", "re_10deg", "te_1cm", "te_2cm")


def table2_beside_paper(rows):
    """Our Table 2 rows beside the paper's, as a markdown table.

    Args:
        rows: ``{row name: (summary, pairs)}``: a result's :meth:`~minireg.results.EvalResult.summary`
            (its fractions under :data:`TABLE2_KEYS`) and the number of pairs it was measured on.
    Returns:
        One line per row: our four fractions, then the paper's four on each of its three
        datasets (:data:`PAPER_TABLE2`; ``-`` where the paper has no such row).
    """
    datasets = (("TUD-L", "TUD-L"), ("LINEMOD", "LINEMOD"), ("Occluded-LINEMOD", "LM-O"))
    head = ["Method", "pairs", "5°", "10°", "1cm", "2cm",
            *(f"paper {short} (5° / 10° / 1cm / 2cm)" for _, short in datasets)]
    lines = ["| " + " | ".join(head) + " |",
             "|:--|--:|--:|--:|--:|--:|" + ":--|" * len(datasets)]
    for row, (summary, pairs) in rows.items():
        paper = PAPER_TABLE2.get(row)
        cells = [row, str(pairs), *(f"{summary[k]:.2f}" for k in TABLE2_KEYS)]
        cells += [" / ".join(f"{v:.2f}" for v in paper[name]) if paper else "-"
                  for name, _ in datasets]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


#: Table 1's datasets, as :data:`PAPER_TABLE1` names them, in the paper's order.
TABLE1_DATASETS = ("TUD-L", "LINEMOD", "Occluded-LINEMOD")


def table1_beside_paper(result, dataset, rows=None, te_field="te_cam2_cm2"):
    """One block of Table 1: each of our four fractions with the paper's beside it, as markdown.

    Args:
        result: an :class:`~minireg.results.EvalResult` with Table 1 row names (``None``: the
            block did not run, every row of ours is ``—``).
        dataset: the paper's block, one of :data:`TABLE1_DATASETS`.
        rows: the rows to show, in order (default: the result's methods). A row the result does
            not hold (a checkpoint not shipped) shows ``—`` for ours and still the paper's.
        te_field: our translation error (:meth:`~minireg.results.EvalResult.summary`); the
            default, squared and in the camera frame, is how the paper's code scores its TE.
    Returns:
        A markdown table: Method, pairs, then for 5 deg, 10 deg, 1 and 2 (cm or cm^2) our fraction
        and the paper's (:data:`PAPER_TABLE1`; ``—`` where the paper has no such entry).
    Raises:
        ValueError: ``dataset`` is not one of Table 1's.
    """
    if dataset not in TABLE1_DATASETS:
        raise ValueError(f"dataset must be one of {TABLE1_DATASETS}, got {dataset!r}")
    ran = list(result.methods) if result is not None else []
    rows = ran if rows is None else list(rows)
    label_of = {key: label for m in summary_metrics(te_field) for label, key in m.columns()}
    labels = [label_of[k] for k in TABLE2_KEYS]  # 5°, 10°, then the TE's: 1cm² (cam), ...
    head = ["Method", "pairs", *(h for label in labels for h in (label, "paper"))]
    body = []
    for row in rows:
        paper = PAPER_TABLE1.get(row, {}).get(dataset)
        paper = [f"{v:.2f}" for v in paper] if paper else ["—"] * len(TABLE2_KEYS)
        if row in ran:
            s = result.summary(row, te_field=te_field)
            pairs, ours = str(s["n"]), [f"{s[k]:.2f}" for k in TABLE2_KEYS]
        else:
            pairs, ours = "—", ["—"] * len(TABLE2_KEYS)
        body.append([row, pairs, *(c for pair in zip(ours, paper, strict=True) for c in pair)])
    return render_table(head, body, "markdown")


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


# ---- the classical baselines' defaults ----------------------------------------------------------

def _score(result):
    """Mean over methods of the mean of the four Table 1 fractions (5/10 deg, 1/2 cm)."""
    keys = ("re_5deg", "re_10deg", "te_1cm", "te_2cm")
    return float(np.mean([np.mean([s[k] for k in keys]) for s in result.summaries().values()]))


def tune_baselines(samples_val, stages=None, base=None, progress=False):
    """Grid-search the voxel / radius / gate parameters on a validation split.

    Each stage is ``(grid, methods)``: every combination of ``grid`` (``{field: values}`` over
    :class:`~minireg.baselines.BaselineConfig` fields) is scored by running ``methods`` (names
    from :func:`~minireg.baselines.classical_methods`) on ``samples_val``; the score is the mean,
    over the methods and the four Table 1 thresholds (5 and 10 deg, 1 and 2 cm, Euclidean TE of
    H0), of the fraction of samples below threshold. The best setting (ties: the earlier one)
    seeds the next stage.

    Args:
        samples_val: sequence of sample dicts (``source``, ``model``, ``H0``,
            ``source_centroid``, ...), a validation split (never the test split).
        stages: the search; ``None``: :data:`~minireg.baselines.TUNING_STAGES` (what chose the
            defaults).
        base: starting config (default ``BaselineConfig()``).
        progress: a progress bar over each stage's grid.
    Returns:
        ``(best_config, log)``; ``log`` lists ``{"stage", "settings", "score"}`` in search order.
    """
    from .baselines import TUNING_STAGES, BaselineConfig, classical_methods  # see table1_methods

    classical_methods()  # raises the ImportError that says how to install Open3D
    best = base or BaselineConfig()
    log = []
    for stage, (grid, methods) in enumerate(TUNING_STAGES if stages is None else stages):
        keys, top = list(grid), (-1.0, best)
        combos = list(itertools.product(*grid.values()))
        for values in tqdm(combos, desc=f"stage {stage}", leave=False, disable=not progress):
            settings = dict(zip(keys, values, strict=True))
            cfg = replace(best, **settings)
            chosen = {k: v for k, v in classical_methods(cfg).items() if k in methods}
            score = _score(evaluate(chosen, samples_val, progress=False, warmup=0))
            log.append({"stage": stage, "settings": settings, "score": score})
            if score > top[0]:
                top = (score, cfg)
        best = top[1]
    return best, log
