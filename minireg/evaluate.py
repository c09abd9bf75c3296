"""Evaluation harness: run registration methods on samples, collect errors, render Table 1.

``evaluate(methods, samples)`` runs every method on every sample, one pair at a time (or, with
``batch_size``, stacks of pairs for methods that take them), times each call with
``time.perf_counter`` and stores per-instance errors (:func:`minireg.metrics.pose_errors`)
in an :class:`EvalResult`, which saves to / loads from JSON. ``table(results)`` renders the paper's
Table 1 layout: one row per method, one column block per dataset with the fractions below 5 and
10 deg, 1 and 2 cm, and the mean time per pair in ms.

This is the one loop behind ``minireg eval`` and the notebooks.
"""

import csv
import io
import json
import math
import os
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from tqdm.auto import tqdm

from .metrics import map_at, paired_bootstrap, pose_errors

ERROR_FIELDS = ("re_deg", "te_cm", "te2_cm2", "te_cam_cm", "te_cam2_cm2", "add_cm", "add_pass",
                "time_ms")
META_FIELDS = ("obj_id", "scene_id", "im_id", "visib_fract", "model_diameter", "symmetric")
TE_FIELDS = {"te_cm": "cm", "te2_cm2": "cm²", "te_cam_cm": "cm (cam)", "te_cam2_cm2": "cm² (cam)"}
_FORMAT = "minireg.EvalResult/1"


def _scalar(x):
    """Tensor / numpy / Python scalar -> Python float, int or bool (None stays None)."""
    if x is None:
        return None
    if hasattr(x, "item"):
        x = x.item()
    return x


def _json_value(x):
    """``x`` with every non-finite float, at any depth of dicts and lists, replaced by None."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _json_value(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_value(v) for v in x]
    return x


def _check_doc(doc, path):
    """Raise a ``ValueError`` naming ``path`` unless ``doc`` is a complete EvalResult document."""
    if not isinstance(doc, dict) or doc.get("format") != _FORMAT:
        found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"{path}: not a minireg EvalResult file (format {found!r}, "
                         f"expected {_FORMAT!r})")
    kinds = {"instances": list, "errors": dict, "poses": dict}
    missing = [k for k in kinds if k not in doc]
    if missing:
        raise ValueError(f"{path}: minireg EvalResult file without key(s) {missing}")
    wrong = [f"'{k}' must be a JSON {kind.__name__}, got {type(doc[k]).__name__}"
             for k, kind in kinds.items() if not isinstance(doc[k], kind)]
    if wrong:
        raise ValueError(f"{path}: " + "; ".join(wrong))
    n = len(doc["instances"])
    for method, fields in doc["errors"].items():
        wrong = (type(fields).__name__ if not isinstance(fields, dict) else
                 {k: len(v) if isinstance(v, list) else type(v).__name__
                  for k, v in fields.items() if not isinstance(v, list) or len(v) != n})
        if wrong:
            raise ValueError(f"{path}: errors of method {method!r} must be lists of {n} values "
                             f"(one per instance), got {wrong}")


@dataclass
class EvalResult:
    """Per-instance errors of several methods on one list of samples.

    Attributes:
        instances: per-sample metadata dicts (``META_FIELDS``), in sample order.
        errors: ``{method: {field: [value per instance]}}`` with the fields of ``ERROR_FIELDS``:
            ``re_deg``, ``te_cm`` (H0), ``te2_cm2`` (H0, squared), ``te_cam_cm`` (cam_T_m2c),
            ``te_cam2_cm2`` (its square: the reference code's TE), ``add_cm`` (ADD or ADD-S), ``add_pass`` (ADD(-S) < 0.1 d) and ``time_ms``; ``None``
            where an error is undefined (no diameter; a prediction non-finite or not a rotation).
        poses: ``{method: [H_hat as 16 row-major floats per instance]}``.
        name: dataset name (optional), used as the column block title by :func:`table`.
        batch_sizes: ``{method: pairs per call}`` (1 = per-pair latency; more = throughput).
        invalid: ``{method: number of predictions that were non-finite or not a rotation}``;
            their errors are ``None`` (misses). Empty for files written before it existed.
    """

    instances: list
    errors: dict = field(default_factory=dict)
    poses: dict = field(default_factory=dict)
    name: str | None = None
    batch_sizes: dict = field(default_factory=dict)
    invalid: dict = field(default_factory=dict)

    @property
    def methods(self):
        """Method names, in evaluation order."""
        return list(self.errors)

    def values(self, method, name, obj_id=None):
        """One error field of one method as a float64 ``(K,)`` tensor (``None`` -> NaN)."""
        if method not in self.errors:
            raise KeyError(f"EvalResult: no method {method!r} (have {self.methods})")
        if name not in self.errors[method]:
            raise KeyError(f"EvalResult: no field {name!r} (have {list(self.errors[method])})")
        vals = self.errors[method][name]
        if obj_id is not None:
            vals = [v for v, inst in zip(vals, self.instances, strict=True)
                    if inst["obj_id"] == obj_id]
        return torch.tensor([math.nan if v is None else float(v) for v in vals],
                            dtype=torch.float64)

    def summary(self, method, te_field="te_cm", re_thresholds=(5, 10), te_thresholds=(1, 2),
                obj_id=None):
        """Table-1 numbers for one method (optionally one object).

        Args:
            method: method name.
            te_field: ``"te_cm"`` (H0, Euclidean; default), ``"te2_cm2"`` (the paper's squared
                form, thresholds then in cm^2), ``"te_cam_cm"`` (camera frame) or
                ``"te_cam2_cm2"`` (camera frame, squared: the reference code's scoring).
            re_thresholds: degrees.
            te_thresholds: cm (or cm^2).
            obj_id: restrict to one object.
        Returns:
            dict with ``n``, ``re_{thr}deg`` and ``te_{thr}cm`` fractions (e.g. ``re_5deg``,
            ``te_1cm``), ``add_01d`` (NaN without diameters), ``time_ms`` (mean per pair),
            ``re_median_deg`` and ``te_median``.
        """
        if te_field not in TE_FIELDS:
            raise ValueError(f"te_field must be one of {list(TE_FIELDS)}, got {te_field!r}")
        re = self.values(method, "re_deg", obj_id)
        te = self.values(method, te_field, obj_id)
        out = {"n": int(re.numel())}
        out.update({f"re_{t:g}deg": v for t, v in map_at(re, re_thresholds).items()})
        out.update({f"te_{t:g}cm": v for t, v in map_at(te, te_thresholds).items()})
        add = self.values(method, "add_pass", obj_id)
        out["add_01d"] = add.nanmean().item() if add.isfinite().any() else math.nan
        out["time_ms"] = self.values(method, "time_ms", obj_id).mean().item()
        out["re_median_deg"] = re.nanmedian().item() if re.numel() else math.nan
        out["te_median"] = te.nanmedian().item() if te.numel() else math.nan
        return out

    def paired_bootstrap(self, a, b, name="re_deg", threshold=5.0, **kwargs):
        """:func:`minireg.metrics.paired_bootstrap` of method ``b`` against ``a`` on one field."""
        return paired_bootstrap(self.values(a, name), self.values(b, name), threshold, **kwargs)

    def summaries(self, **kwargs):
        """``{method: summary(method, **kwargs)}`` in evaluation order."""
        return {m: self.summary(m, **kwargs) for m in self.methods}

    def object_ids(self):
        """Sorted distinct object ids."""
        return sorted({inst["obj_id"] for inst in self.instances})

    def per_object(self, method, **kwargs):
        """``{obj_id: summary(method, obj_id=obj_id, **kwargs)}``, ids increasing."""
        return {o: self.summary(method, obj_id=o, **kwargs) for o in self.object_ids()}

    def to_json(self, path):
        """Write compact JSON to ``path`` (NaN and inf anywhere become ``null``; poses to 1e-9).

        Written to a temporary file in the same folder, then moved over ``path``: a failed write
        leaves any previous file in place.
        """
        poses = {m: [[round(v, 9) for v in H] for H in Hs]  # 1e-9: below float32
                 for m, Hs in self.poses.items()}
        doc = {"format": _FORMAT, "name": self.name, "instances": self.instances,
               "errors": self.errors, "poses": poses, "batch_sizes": self.batch_sizes,
               "invalid": self.invalid}
        try:
            text = json.dumps(_json_value(doc), allow_nan=False, separators=(",", ":"))
        except TypeError as err:
            raise TypeError(f"EvalResult.to_json({path}): {err}") from err
        tmp = f"{path}.{os.getpid()}.tmp"
        try:
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(text)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)

    @classmethod
    def from_json(cls, path):
        """Read a file written by :meth:`to_json`.

        Raises:
            ValueError: naming ``path`` if it is not JSON (e.g. truncated), not an EvalResult
                file, or lacks a key.
        """
        try:
            with open(path, encoding="utf-8") as f:
                doc = json.load(f)
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"{path}: not JSON (truncated or another format?): {err}") from err
        _check_doc(doc, path)
        return cls(instances=doc["instances"], errors=doc["errors"],
                   poses={m: [[math.nan if v is None else v for v in H] for H in Hs]
                          for m, Hs in doc["poses"].items()},
                   name=doc.get("name"), batch_sizes=doc.get("batch_sizes", {}),
                   invalid=doc.get("invalid", {}))


def _sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _run_one(method, sample, device):
    src, mdl = sample["source"].to(device), sample["model"].to(device)
    _sync(src.device)
    start = time.perf_counter()
    H = method(src, mdl)
    _sync(src.device)
    return H, (time.perf_counter() - start) * 1e3


def _run_batch(method, chunk, device):
    """One call on a stack of pairs; each pair's time is the call's time over the batch size."""
    for key in ("source", "model"):
        shapes = {tuple(s[key].shape) for s in chunk}
        if len(shapes) > 1:
            raise ValueError(f"evaluate: batch_size > 1 needs equal '{key}' shapes, got {shapes}")
    src = torch.stack([s["source"] for s in chunk]).to(device)
    mdl = torch.stack([s["model"] for s in chunk]).to(device)
    _sync(src.device)
    start = time.perf_counter()
    H = method(src, mdl)
    _sync(src.device)
    return list(H), (time.perf_counter() - start) * 1e3 / len(chunk)


def evaluate(methods, samples, progress=True, device=None, warmup=1, name=None, batch_size=1):
    """Run each method on each sample (one pair per call by default) and collect the errors.

    Args:
        methods: ``{name: method}``, ``method(source (N, 3), model (M, 3)) -> H (4, 4)``
            (``T_model_from_source``); called under ``torch.no_grad()``.
        samples: sequence of sample dicts (``source``, ``model``, ``H0``, ``source_centroid``,
            ``obj_id``, ...; ``model_diameter`` and ``symmetric`` enable ADD(-S)).
        progress: show a tqdm bar per method (``leave=False``).
        device: move ``source`` and ``model`` there before the call (default: leave them).
        warmup: untimed calls on the first sample before timing each method (CUDA start-up,
            caches); 0 disables.
        name: dataset name stored in the result.
        batch_size: pairs per call for methods that take batches (``method.batched`` true, e.g.
            :class:`~minireg.inference.Registrar`); a pair's time is then its batch's time divided
            by the pairs in it (throughput, not latency). Other methods run one pair per call.
            The batch size each method ran with is stored in ``EvalResult.batch_sizes``.
    Returns:
        :class:`EvalResult`. A prediction that is non-finite or not a rotation gets ``None``
        errors (a miss); ``EvalResult.invalid`` counts them per method, and a warning names each
        method with any.
    """
    if not isinstance(samples, Sequence):
        samples = list(samples)
    if not samples:
        raise ValueError("evaluate: no samples")
    device = torch.device(device) if device is not None else None
    instances = [{k: _scalar(s.get(k)) for k in META_FIELDS} for s in samples]
    result = EvalResult(instances=instances, name=name)
    if batch_size < 1:
        raise ValueError(f"evaluate: batch_size must be >= 1, got {batch_size}")
    for mname, method in methods.items():
        rows, poses, invalid = {k: [] for k in ERROR_FIELDS}, [], 0
        dev = device or samples[0]["source"].device
        b = batch_size if getattr(method, "batched", False) else 1
        result.batch_sizes[mname] = b
        with torch.no_grad():
            for _ in range(warmup):  # on the path that is timed
                if b == 1:
                    _run_one(method, samples[0], dev)
                else:
                    _run_batch(method, samples[:b], dev)
            bar = tqdm(total=len(samples), desc=mname, leave=False, disable=not progress)
            for start in range(0, len(samples), b):
                chunk = samples[start:start + b]
                if b == 1:
                    H, ms = _run_one(method, chunk[0], dev)
                    outs = [H]
                else:
                    outs, ms = _run_batch(method, chunk, dev)
                bar.update(len(chunk))
                for i, (sample, H) in enumerate(zip(chunk, outs, strict=True), start):
                    if not _record(rows, poses, mname, i, sample, H, ms):
                        invalid += 1
            bar.close()
        result.errors[mname], result.poses[mname] = rows, poses
        result.invalid[mname] = invalid
        if invalid:
            warnings.warn(f"evaluate: method {mname!r} returned {invalid} of {len(samples)} "
                          "predictions non-finite or not a rotation; counted as misses",
                          stacklevel=2)
    return result


def _record(rows, poses, mname, i, sample, H, ms):
    """Check one prediction and append its errors, time and pose; returns whether it is valid."""
    if not isinstance(H, torch.Tensor) or tuple(H.shape) != (4, 4):
        shape = tuple(H.shape) if hasattr(H, "shape") else type(H).__name__
        raise ValueError(f"evaluate: method {mname!r} returned {shape} for sample {i}"
                         ", expected a (4, 4) tensor")
    H = H.detach().cpu().double()
    err = pose_errors(H, sample)
    for k in (k for k in ERROR_FIELDS if k != "time_ms"):
        v = getattr(err, k)
        rows[k].append(None if v is None else _json_value(_scalar(v)))
    rows["time_ms"].append(ms)
    poses.append(H.reshape(-1).tolist())
    return bool(err.valid)


def _columns(te_field, show_add, show_time):
    unit = TE_FIELDS[te_field]
    cols = [("5°", "re_5deg"), ("10°", "re_10deg"), (f"1{unit}", "te_1cm"),
            (f"2{unit}", "te_2cm")]
    if show_add:
        cols.append(("ADD(-S)", "add_01d"))
    if show_time:
        cols.append(("ms", "time_ms"))
    return cols


def _fmt(v):
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}"


def _render(header, rows, fmt, n_text=1):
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
        return _render(header, rows, fmt, n_text=1 + len(lead))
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
    return _render(header, rows, fmt)
