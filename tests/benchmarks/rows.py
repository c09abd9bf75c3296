"""What the val benchmarks that compare rows (``bench_starts``, ``bench_refine``) keep and print."""

COLUMNS = ("re_5deg", "re_10deg", "te_1cm", "te_2cm")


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
