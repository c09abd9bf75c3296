"""Evaluation harness: run registration methods on samples and collect their errors.

``evaluate(methods, samples)`` runs every method on every sample, one pair at a time (or, with
``batch_size``, stacks of pairs for methods that take them), times each call with
``time.perf_counter`` and stores per-instance errors (:func:`minireg.metrics.pose_errors`)
in an :class:`~minireg.results.EvalResult` (import it from :mod:`minireg.results`);
:func:`~minireg.tables.table` (in :mod:`minireg.tables`) renders results in the paper's Table 1
layout.

This is the one loop behind ``minireg eval`` and the notebooks.
"""

import time
import warnings
from collections.abc import Mapping, Sequence

import torch
from tqdm.auto import tqdm

from .methods import RegistrationMethod
from .metrics import pose_errors
from .results import ERROR_FIELDS, META_FIELDS, EvalResult, json_value, to_scalar

__all__ = ["evaluate"]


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


def _check_methods(methods):
    """Raise ``TypeError`` unless ``methods`` maps names to callables, naming any that is not."""
    if not isinstance(methods, Mapping):
        raise TypeError(f"evaluate: 'methods' must be a dict {{name: method}}, "
                        f"got {type(methods).__name__}")
    for mname, method in methods.items():
        if isinstance(method, type):  # callable, but calling it would build an instance
            raise TypeError(f"evaluate: method {mname!r} is the class {method.__name__}; "
                            "pass an instance of it")
        if not isinstance(method, RegistrationMethod):
            raise TypeError(f"evaluate: method {mname!r} is a {type(method).__name__}, not a "
                            "registration method (a callable method(source, model) -> (4, 4))")


def evaluate(methods: Mapping[str, RegistrationMethod], samples: Sequence[dict], progress=True,
             device=None, warmup=1, name=None, batch_size=1):
    """Run each method on each sample (one pair per call by default) and collect the errors.

    Args:
        methods: ``{name: method}``, each a :class:`~minireg.methods.RegistrationMethod`:
            ``method(source (N, 3), model (M, 3)) -> H (4, 4)`` (``T_model_from_source``,
            metres); called under ``torch.no_grad()``. Checked before any method runs.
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
    Raises:
        TypeError: ``methods`` is not a dict, or one of its methods (named) is not callable or
            is a class rather than an instance.
        ValueError: no samples, ``batch_size < 1``, or a method returned something other than a
            ``(4, 4)`` tensor (named, with the sample index).
    """
    _check_methods(methods)
    if not isinstance(samples, Sequence):
        samples = list(samples)
    if not samples:
        raise ValueError("evaluate: no samples")
    device = torch.device(device) if device is not None else None
    instances = [{k: to_scalar(s.get(k)) for k in META_FIELDS} for s in samples]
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
        rows[k].append(None if v is None else json_value(to_scalar(v)))
    rows["time_ms"].append(ms)
    poses.append(H.reshape(-1).tolist())
    return bool(err.valid)
