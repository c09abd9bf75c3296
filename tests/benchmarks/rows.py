"""What the val benchmarks that compare rows (``bench_starts``, ``bench_refine``, ``bench_cascade``,
``bench_turns``) keep and print."""

import numpy as np

COLUMNS = ("re_5deg", "re_10deg", "te_1cm", "te_2cm")


def fractions(re_deg, te_cm, obj_ids):
    """The four Table 1 columns of per-pair errors ``(n,)`` (degrees, cm), and each object's
    5-degree fraction (``obj_ids``: ``(n,)``): the keys of :func:`row_record` without the time."""
    re_deg, te_cm, obj_ids = np.asarray(re_deg), np.asarray(te_cm), np.asarray(obj_ids)
    columns = (re_deg < 5, re_deg < 10, te_cm < 1, te_cm < 2)
    per = {str(o): float(np.mean(re_deg[obj_ids == o] < 5)) for o in np.unique(obj_ids)}
    return {**{c: float(np.mean(v)) for c, v in zip(COLUMNS, columns, strict=True)},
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
