"""The evaluation result: per-instance errors of several methods, their summaries and JSON.

:class:`EvalResult` holds what :func:`minireg.evaluate.evaluate` measured (one row of errors per
instance and method, the predicted poses, batch sizes and invalid counts), summarises it in the
paper's Table 1 numbers and saves to / loads from JSON.
"""

import json
import math
from dataclasses import dataclass, field

import torch

from .atomic import write_text_atomic
from .metrics import METRICS, paired_bootstrap, summary_metrics

ERROR_FIELDS = tuple(METRICS)  # the fields stored per instance, from the metrics registry
META_FIELDS = ("obj_id", "scene_id", "im_id", "visib_fract", "model_diameter", "symmetric")
#: The translation errors a summary / table may use, with their column label.
TE_FIELDS = {f: m.label for f, m in METRICS.items() if m.group == "te"}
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
        (:data:`minireg.metrics.METRICS`) defines them.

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
            text = json.dumps(_json_value(doc), allow_nan=False, separators=(",", ":"))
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
