"""The paper's own numbers (Tables 1 and 2, real BOP test targets) and our rows beside them.

Nothing here runs a registrar: :mod:`minireg.experiments` builds the rows, this module holds what
the paper printed and lays a result of ours next to it, as markdown.
"""

from .results import summary_metrics
from .tables import render_table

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


#: The summary keys of the columns of Tables 1 and 2, in the paper's order.
TABLE2_KEYS = ("re_5deg", "re_10deg", "te_1cm", "te_2cm")


def table2_beside_paper(rows):
    """Our Table 2 rows beside the paper's, as a padded markdown table.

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
    body = []
    for row, (summary, pairs) in rows.items():
        paper = PAPER_TABLE2.get(row)
        body.append([row, pairs, *(f"{summary[k]:.2f}" for k in TABLE2_KEYS),
                     *(" / ".join(f"{v:.2f}" for v in paper[name]) if paper else "-"
                       for name, _ in datasets)])
    return render_table(head, body, "markdown")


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
