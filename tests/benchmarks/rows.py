"""What the val benchmarks that compare rows (``bench_starts``, ``bench_refine``, ``bench_cascade``,
``bench_turns``, ``bench_regrow``, ``paired_runs``) keep and print: the four Table 1 columns."""

import numpy as np

from minireg.paper import TABLE2_KEYS

COLUMNS = TABLE2_KEYS  # the summary keys of the four Table 1 columns
#: Each column's per-pair error, its threshold (degrees, cm) and its label.
THRESHOLDS = dict(zip(COLUMNS, (("re_deg", 5.0, "5 deg"), ("re_deg", 10.0, "10 deg"),
                                ("te_cm", 1.0, "1 cm"), ("te_cm", 2.0, "2 cm")), strict=True))


def fractions(re_deg, te_cm, obj_ids):
    """The four Table 1 columns of per-pair errors ``(n,)`` (degrees, cm), and each object's
    5-degree fraction (``obj_ids``: ``(n,)``): the keys of :func:`row_record` without the time."""
    errors = {"re_deg": np.asarray(re_deg), "te_cm": np.asarray(te_cm)}
    obj_ids = np.asarray(obj_ids)
    per = {str(o): float(np.mean(errors["re_deg"][obj_ids == o] < 5)) for o in np.unique(obj_ids)}
    return {**{c: float(np.mean(errors[field] < thr)) for c, (field, thr, _) in THRESHOLDS.items()},
            "re_5deg_by_object": per}


def row_record(result, label):
    """The four columns, the mean time per pair and each object's fraction within 5 degrees of
    row ``label`` of an :class:`~minireg.results.EvalResult`."""
    s = result.summary(label)
    per = {str(o): v["re_5deg"] for o, v in result.per_object(label).items()}
    return {**{c: s[c] for c in COLUMNS}, "time_ms": s["time_ms"], "re_5deg_by_object": per}


def row_line(label, record, extra=None):
    """``label | 5deg 10deg 1cm 2cm | 5deg per object | [extra |] ms`` for a :func:`row_record`."""
    per = " ".join(f"{o}:{v:.2f}" for o, v in record["re_5deg_by_object"].items())
    columns = " ".join(f"{record[c]:.2f}" for c in COLUMNS)
    middle = f" | {extra}" if extra else ""
    return f"{label:22s} | {columns} | {per}{middle} | {record['time_ms']:.0f}"
