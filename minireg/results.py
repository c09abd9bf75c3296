"""The evaluation result: per-instance errors of several methods, their summaries and JSON.

:class:`EvalResult` holds what :func:`minireg.evaluate.evaluate` measured (one row of errors per
instance and method, the predicted poses, batch sizes and invalid counts), summarises it in the
paper's Table 1 numbers and saves to / loads from JSON.

What it stores and how it summarises each field is the metrics registry :data:`METRICS`
(:class:`Metric`: a field's unit, summary keys and Table 1 columns); the per-pair errors themselves
are computed in :mod:`minireg.metrics`.
"""

import json
import math
from dataclasses import dataclass, field

import torch

from .atomic import write_text_atomic
from .metrics import map_at, paired_bootstrap


@dataclass(frozen=True)
class Metric:
    """One per-instance field of the evaluation: its unit, summary keys and Table 1 columns.

    Attributes:
        field: the :class:`~minireg.metrics.PoseErrors` attribute and ``EvalResult.errors`` key;
            its unit is in its name (``_deg``, ``_cm``, ``_cm2``, ``_ms``).
        unit: unit of the values (``"deg"``, ``"cm"``, ``"cm^2"``, ``"ms"``; ``""`` for pass/fail).
        summary: how ``EvalResult.summary`` reduces it: ``"below"`` (the fraction under each
            threshold, :func:`~minireg.metrics.map_at`), ``"rate"`` (the mean of a pass/fail
            where defined; NaN where it is nowhere), ``"mean"``, or ``None`` (stored per instance
            only).
        key: summary key; for ``"below"`` a format of ``thr`` (``"re_{thr:g}deg"``).
        thresholds: the default thresholds of ``"below"``, in ``unit`` (Table 1's columns).
        label: column label; for ``"below"`` the text after the threshold (``"°"`` -> ``5°``).
            ``None``: no column.
        median: summary key of the median (NaN-ignoring), or ``None``.
        group: ``"te"`` for the interchangeable translation errors: a summary or table shows the
            one its ``te_field`` names.
    """

    field: str
    unit: str
    summary: str | None = None
    key: str | None = None
    thresholds: tuple = ()
    label: str | None = None
    median: str | None = None
    group: str | None = None

    def __post_init__(self):
        needs_key = self.summary is not None and not self.key
        if self.summary not in (None, "below", "rate", "mean") or needs_key:
            raise ValueError(f"Metric {self.field!r}: summary must be None, 'below', 'rate' or "
                             f"'mean' with a key, got {self.summary!r} and key {self.key!r}")
        if self.summary == "below" and ("{thr" not in self.key or not self.thresholds):
            raise ValueError(f"Metric {self.field!r}: a 'below' metric needs thresholds and a key "
                             f"formatting {{thr}}, got {self.thresholds!r} and {self.key!r}")

    def summarise(self, values, thresholds=None):
        """This metric's summary entries for ``(K,)`` float64 ``values`` (NaN: undefined, a miss).

        ``thresholds`` (in ``unit``) replaces the defaults of a ``"below"`` metric.
        """
        if self.summary == "below":
            thr = self.thresholds if thresholds is None else thresholds
            return {self.key.format(thr=t): v for t, v in map_at(values, thr).items()}
        if self.summary == "rate":
            return {self.key: values.nanmean().item() if values.isfinite().any() else math.nan}
        if self.summary == "mean":
            return {self.key: values.mean().item()}
        return {}

    def columns(self):
        """``[(column label, summary key)]`` of this metric's Table 1 columns (default thresholds)."""
        if self.label is None or self.summary is None:
            return []
        if self.summary == "below":
            return [(f"{t:g}{self.label}", self.key.format(thr=float(t))) for t in self.thresholds]
        return [(self.label, self.key)]


def _registry(*metrics):
    """``{field: Metric}``; a field registered twice raises ``ValueError`` naming it."""
    fields = [m.field for m in metrics]
    twice = sorted({f for f in fields if fields.count(f) > 1})
    if twice:
        raise ValueError(f"METRICS: field(s) {twice} registered more than once")
    return {m.field: m for m in metrics}


_TE = {"summary": "below", "key": "te_{thr:g}cm", "thresholds": (1, 2), "median": "te_median",
       "group": "te"}  # one key for every TE field: te_1cm is "TE^2 < 1 cm^2" on the cm^2 fields
#: The evaluation's metrics, ``{field: Metric}`` in the order of the stored fields, the summary
#: keys and the Table 1 columns. A new metric: a :class:`~minireg.metrics.PoseErrors` field and
#: one line here.
METRICS = _registry(
    Metric("re_deg", "deg", "below", "re_{thr:g}deg", (5, 10), "°", median="re_median_deg"),
    Metric("te_cm", "cm", label="cm", **_TE),
    Metric("te2_cm2", "cm^2", label="cm²", **_TE),
    Metric("te_cam_cm", "cm", label="cm (cam)", **_TE),
    Metric("te_cam2_cm2", "cm^2", label="cm² (cam)", **_TE),
    Metric("add_cm", "cm"),
    Metric("add_pass", "", "rate", "add_01d", label="ADD(-S)"),
    Metric("time_ms", "ms", "mean", "time_ms", label="ms"),  # the harness's timing, not PoseErrors
)


def summary_metrics(te_field="te_cm"):
    """The metrics a summary and a Table 1 block show, in order: every summarised metric, and of
    the ``"te"`` group only ``te_field``.

    Raises:
        ValueError: ``te_field`` is not a translation error of :data:`METRICS`.
    """
    te_fields = [f for f, m in METRICS.items() if m.group == "te"]
    if te_field not in te_fields:
        raise ValueError(f"te_field must be one of {te_fields}, got {te_field!r}")
    return [m for m in METRICS.values()
            if m.summary is not None and (m.group is None or m.field == te_field)]


ERROR_FIELDS = tuple(METRICS)  # the fields stored per instance, from the metrics registry
META_FIELDS = ("obj_id", "scene_id", "im_id", "visib_fract", "model_diameter", "symmetric")
#: The translation errors a summary / table may use, with their column label.
TE_FIELDS = {f: m.label for f, m in METRICS.items() if m.group == "te"}
_FORMAT = "minireg.EvalResult/1"


def to_scalar(x):
    """Tensor / numpy / Python scalar -> Python float, int or bool (None stays None)."""
    if x is None:
        return None
    if hasattr(x, "item"):
        x = x.item()
    return x


def json_value(x):
    """``x`` with every non-finite float, at any depth of dicts and lists, replaced by None."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: json_value(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_value(v) for v in x]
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
        name: dataset name (optional), used as the column block title by
            :func:`~minireg.tables.table`.
        batch_sizes: ``{method: pairs per call}`` (1 = per-pair latency; more = throughput).
        invalid: ``{method: number of predictions that were non-finite or not a rotation}``;
            their errors are ``None`` (misses). Empty for files written before it existed.
        skipped: ``{reason: {"count", "examples"}}``: the targets of the data that are not among
            ``instances`` because they could not be used (a bad camera, an unreadable depth
            image, ...; :class:`~minireg.data.pair_config.PairReport`), so the fractions are over
            ``len(instances)`` of ``len(instances) + sum of counts`` targets.
    """

    instances: list
    errors: dict = field(default_factory=dict)
    poses: dict = field(default_factory=dict)
    name: str | None = None
    batch_sizes: dict = field(default_factory=dict)
    invalid: dict = field(default_factory=dict)
    skipped: dict = field(default_factory=dict)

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

    def summary(self, method, te_field="te_cm", re_thresholds=None, te_thresholds=None,
                obj_id=None):
        """Table-1 numbers for one method (optionally one object), as the metrics registry
        (:data:`METRICS`) defines them.

        Args:
            method: method name.
            te_field: ``"te_cm"`` (H0, Euclidean; default), ``"te2_cm2"`` (the paper's squared
                form, thresholds then in cm^2), ``"te_cam_cm"`` (camera frame) or
                ``"te_cam2_cm2"`` (camera frame, squared: the reference code's scoring).
            re_thresholds: degrees; default the registry's ``(5, 10)``.
            te_thresholds: cm (or cm^2); default the registry's ``(1, 2)``.
            obj_id: restrict to one object.
        Returns:
            dict with ``n``, ``re_{thr}deg`` and ``te_{thr}cm`` fractions (e.g. ``re_5deg``,
            ``te_1cm``), ``add_01d`` (NaN without diameters), ``time_ms`` (mean per pair),
            ``re_median_deg`` and ``te_median``.

            Units: the ``te_{thr}cm`` keys keep their name for every ``te_field`` (notebooks,
            checkpoint cards and benchmark results use them): they are the fraction of
            ``te_field`` values below ``thr`` *in that field's unit*, i.e. cm for ``te_cm`` /
            ``te_cam_cm`` but cm^2 for ``te2_cm2`` / ``te_cam2_cm2`` (``te_1cm`` is then
            "TE^2 < 1 cm^2"). ``te_median`` is likewise in the unit of ``te_field``.
        """
        shown = summary_metrics(te_field)
        thresholds = {"re_deg": re_thresholds, te_field: te_thresholds}
        vals = {m.field: self.values(method, m.field, obj_id) for m in shown}
        out = {"n": int(vals[shown[0].field].numel())}
        for m in shown:
            out.update(m.summarise(vals[m.field], thresholds.get(m.field)))
        for m in (m for m in shown if m.median):
            v = vals[m.field]
            out[m.median] = v.nanmedian().item() if v.numel() else math.nan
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

        Written atomically (:func:`~minireg.atomic.write_text_atomic`): a failed write leaves any
        previous file in place.
        """
        poses = {m: [[round(v, 9) for v in H] for H in Hs]  # 1e-9: below float32
                 for m, Hs in self.poses.items()}
        doc = {"format": _FORMAT, "name": self.name, "instances": self.instances,
               "errors": self.errors, "poses": poses, "batch_sizes": self.batch_sizes,
               "invalid": self.invalid, "skipped": self.skipped}
        try:
            text = json.dumps(json_value(doc), allow_nan=False, separators=(",", ":"))
        except TypeError as err:
            raise TypeError(f"EvalResult.to_json({path}): {err}") from err
        write_text_atomic(path, text)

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
                   invalid=doc.get("invalid", {}), skipped=doc.get("skipped", {}))
