"""Table 1 rendering of :class:`~minireg.results.EvalResult` s: markdown or CSV.

``table(results)`` renders the paper's Table 1 layout: one row per method, one column block per
dataset with the fractions below 5 and 10 deg, 1 and 2 cm, and the mean time per pair in ms (the
columns of the metrics registry, :data:`minireg.results.METRICS`).
"""

import csv
import io
import math

from .results import EvalResult, summary_metrics


def _columns(te_field, show_add, show_time):
    """``[(label, summary key)]`` of one block, from the metrics registry; two are optional."""
    shown = {"add_pass": show_add, "time_ms": show_time}
    return [col for m in summary_metrics(te_field) if shown.get(m.field, True)
            for col in m.columns()]


def _fmt(v):
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}"


def render_table(header, rows, fmt, n_text=1):
    """CSV, or a padded markdown table whose first ``n_text`` columns are left-aligned."""
    if fmt == "csv":
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)
        return buf.getvalue()
    if fmt != "markdown":
        raise ValueError(f"table: fmt must be 'markdown' or 'csv', got {fmt!r}")
    widths = [max(len(str(r[j])) for r in [header, *rows]) for j in range(len(header))]
    lines = ["| " + " | ".join(str(c).ljust(w) for c, w in zip(header, widths, strict=True)) + " |"]
    lines.append("|" + "|".join(":" + "-" * (w + 1) if j < n_text else "-" * (w + 1) + ":"
                                for j, w in enumerate(widths)) + "|")
    for r in rows:
        cells = [str(c).ljust(w) if j < n_text else str(c).rjust(w)
                 for j, (c, w) in enumerate(zip(r, widths, strict=True))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table(results, dataset_names=None, fmt="markdown", per_object=False, te_field="te_cm",
          show_time=True, show_add=False):
    """Render results in the paper's Table 1 layout, numbers with 2 decimals.

    Args:
        results: an :class:`EvalResult` or ``{dataset: EvalResult}``.
        dataset_names: datasets (keys of ``results``) to show, in order; for a single result,
            a one-element list (or string) naming its block. Default: all, insertion order
            (a single result uses its ``name``).
        fmt: ``"markdown"`` or ``"csv"``.
        per_object: one row per (dataset, method, object) with the instance count ``N``.
        te_field: translation error: ``"te_cm"`` (default), ``"te2_cm2"`` (paper's squared
            form, columns ``1cm²`` / ``2cm²``), ``"te_cam_cm"``, ``"te_cam2_cm2"`` (reference).
        show_time: include the ``ms`` (mean time per pair) column; off for reproducible text.
        show_add: include the ADD(-S) < 0.1 d fraction.
    Returns:
        The table as a string (ends with a newline). Missing entries print as ``-``.
    """
    if isinstance(results, EvalResult):
        label = dataset_names if isinstance(dataset_names, str) else (
            dataset_names[0] if dataset_names else results.name or "")
        results, dataset_names = {label: results}, [label]
    if isinstance(dataset_names, str):
        dataset_names = [dataset_names]
    names = list(results) if dataset_names is None else list(dataset_names)
    for ds in names:
        if ds not in results:
            raise KeyError(f"table: no results for dataset {ds!r} (have {list(results)})")
    methods = list(dict.fromkeys(m for ds in names for m in results[ds].methods))
    cols = _columns(te_field, show_add, show_time)
    if per_object:
        lead = ["Dataset"] if any(names) else []
        header = [*lead, "Method", "Object", "N", *(c for c, _ in cols)]
        rows = []
        for ds in names:
            res = results[ds]
            for m in (m for m in methods if m in res.methods):
                for obj, s in res.per_object(m, te_field=te_field).items():
                    row = [m, obj, s["n"], *(_fmt(s[k]) for _, k in cols)]
                    rows.append([ds, *row] if lead else row)
        return render_table(header, rows, fmt, n_text=1 + len(lead))
    header = ["Method"]
    for ds in names:
        header += [f"{ds} {c}" if ds else c for c, _ in cols]
    rows = []
    for m in methods:
        row = [m]
        for ds in names:
            res = results[ds]
            s = res.summary(m, te_field=te_field) if m in res.methods else {}
            row += [_fmt(s.get(k)) for _, k in cols]
        rows.append(row)
    return render_table(header, rows, fmt)
