"""Pose-error metrics: the paper's RE / TE and their "mAP", plus BOP's ADD(-S) for comparison.

Paper: Eq. 14 (the evaluation metrics, in the experiments section).

The registry that gives each :class:`PoseErrors` field a unit, summary keys and a Table 1 column is
its consumer's: :data:`minireg.results.METRICS`.

* ``RE = arccos((tr(R_hat^T R*) - 1) / 2)``, reported in degrees. The cosine is clamped to
  ``[-1, 1]`` so rounding never produces NaN.
* ``TE``: the paper writes the *squared* norm ``||t_hat - t*||^2`` and the reference code reports it
  in cm^2. minireg's default is the Euclidean norm in cm; ``squared=True`` gives the paper's form.
  The two share the 1 cm threshold (``TE^2 < 1 cm^2`` iff ``TE < 1 cm``) but not the 2 cm one:
  ``TE^2 < 2 cm^2`` means ``TE < sqrt(2) = 1.414 cm``, a stricter test than ``TE < 2 cm``.
* "mAP at a threshold" (as the paper uses the word): the fraction of test instances whose error is
  strictly below the threshold (the reference's ``np.histogram`` bins are half-open ``[0, 5)``).
  Non-finite errors (a failed method) count as misses.
* A prediction that is non-finite or whose rotation block is not a rotation
  (:func:`minireg.lie.is_rotation`: a scaling, a reflection) has undefined errors: NaN, a miss.
  Only predictions are checked; ground truth is taken to be a rotation (the data readers ensure it).
* ADD / ADD-S (Hinterstoisser et al. 2012; BOP): mean distance between the model points under the
  two poses, matched by index (ADD) or to the closest point (ADD-S, for symmetric objects). A pose
  is accepted when ADD(-S) < 0.1 d, ``d`` the model diameter.

Frames (see :mod:`minireg.frames`): the rotation error is the same for ``H0`` (source -> model) and
for BOP's ``cam_T_m2c`` (model -> camera): ``R_cam = R0^T`` and ``tr(R0_hat R0^T) = tr(R0_hat^T R0)``.
The translation errors differ: ``t_cam = c - R0^T t0``, so the camera-frame error is
``||R0^T t0 - R0_hat^T t0_hat||``. The reference code scores the inverse of H0 (model -> centred
source), so its TE is this camera-frame error, squared, in cm^2 (``te_cam2_cm2``).
"""

import math
from collections.abc import Iterable
from dataclasses import dataclass

import torch

from .frames import H0_to_cam_T_m2c
from .lie import so3_log, transform_points
from .lie_checks import is_rotation


def _as_tensor(x, name):
    if isinstance(x, torch.Tensor):
        return x
    try:
        return torch.as_tensor(x)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"argument '{name}' must be a tensor or array, got {type(x).__name__}") from err


def _float64(x, name):
    """``x`` as a float64 tensor; lists are read as float64 directly (not through float32)."""
    if isinstance(x, torch.Tensor):
        return x.double()
    try:
        return torch.as_tensor(x, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"argument '{name}' must be a tensor, array or list of numbers, "
                        f"got {type(x).__name__}") from err


def _thresholds(thresholds):
    """Thresholds as floats: one real number (Python, NumPy, 0-d array / tensor) or a sequence."""
    single = (not isinstance(thresholds, Iterable) or isinstance(thresholds, (str, bytes))
              or getattr(thresholds, "ndim", None) == 0)
    return [_threshold(x) for x in ([thresholds] if single else thresholds)]


def _threshold(x):
    """One threshold as a float; NaN, bools, complex and non-numbers raise."""
    try:
        kind = torch.as_tensor(x)  # only for the dtype and dimension: float(x) keeps every digit
    except (TypeError, ValueError, RuntimeError):
        kind = None
    if kind is None or kind.dim() != 0 or kind.dtype == torch.bool or kind.dtype.is_complex:
        raise TypeError(f"map_at: each of 'thresholds' must be a real number, got {x!r}")
    value = float(x)
    if math.isnan(value):
        raise ValueError("map_at: a threshold is NaN")
    return value


def _rotation_block(R, name):
    R = _as_tensor(R, name)
    if R.dim() < 2 or tuple(R.shape[-2:]) not in {(3, 3), (4, 4)}:
        raise ValueError(f"argument '{name}' must have shape (..., 3, 3) or (..., 4, 4), "
                         f"got {tuple(R.shape)}")
    return R[..., :3, :3]


def rotation_error_deg(R_hat, R):
    """Geodesic rotation error ``arccos((tr(R_hat^T R) - 1) / 2)`` in degrees (Eq. 14).

    Computed in float64 with the cosine clamped to ``[-1, 1]``; float32 rotations give errors
    accurate to about 0.01 deg near zero (``arccos`` is ill-conditioned there), ample for 5 deg.
    A prediction that is not a rotation (:func:`minireg.lie.is_rotation` at its default
    tolerance; non-finite, ``2 I``, a reflection) has no rotation error: NaN.

    Args:
        R_hat: ``(..., 3, 3)`` predicted rotations (or ``(..., 4, 4)`` transforms: the
            rotation block is used).
        R: ``(..., 3, 3)`` ground-truth rotations (or ``(..., 4, 4)``); leading shapes broadcast.
    Returns:
        ``(...)`` errors in degrees, in ``[0, 180]`` (NaN where ``R_hat`` is not a rotation),
        dtype of the (promoted) inputs.
    """
    R_hat, R = _rotation_block(R_hat, "R_hat"), _rotation_block(R, "R")
    dtype = torch.promote_types(R_hat.dtype, R.dtype)
    if not dtype.is_floating_point:
        dtype = torch.get_default_dtype()
    # tr(A^T B) = sum_ij A_ij B_ij: no matmul needed.
    trace = (R_hat.double() * R.to(R_hat.device).double()).sum(dim=(-1, -2))
    cos = ((trace - 1.0) / 2.0).clamp(-1.0, 1.0)
    deg = torch.where(is_rotation(R_hat), torch.rad2deg(torch.arccos(cos)), math.nan)
    return deg.to(dtype)


def rotation_error_axis(R_hat, R):
    """Unit axis of the error rotation ``R_hat R^T``, in the frame the rotations map *to*.

    For ``H0 = T_model_from_source`` that is the model frame: an error that is a turn about the
    object's own long axis gives that axis whatever the pose. Computed in float64 by
    :func:`~minireg.lie.so3_log`; the sign of the axis is that of the logarithm (angle in
    ``[0, 180]`` degrees), so compare axes up to sign (e.g. by ``a a^T``). Where the error is
    below about 1e-9 radians, or ``R_hat`` is not a rotation, the axis is NaN.

    Args:
        R_hat: ``(..., 3, 3)`` predicted rotations (or ``(..., 4, 4)`` transforms).
        R: ``(..., 3, 3)`` ground-truth rotations (or ``(..., 4, 4)``); leading shapes broadcast.
    Returns:
        ``(..., 3)`` float64 unit axes.
    """
    R_hat, R = _rotation_block(R_hat, "R_hat"), _rotation_block(R, "R")
    R_hat, R = torch.broadcast_tensors(R_hat.double(), R.to(R_hat.device).double())
    phi = so3_log(R_hat @ R.transpose(-1, -2))
    angle = phi.norm(dim=-1, keepdim=True)
    ok = (angle > 1e-9) & is_rotation(R_hat).unsqueeze(-1)
    return torch.where(ok, phi / angle.clamp(min=1e-300), math.nan)


def translation_error_cm(t_hat, t, squared=False):
    """Translation error ``||t_hat - t||`` in cm, or the paper's ``||t_hat - t||^2`` in cm^2.

    Args:
        t_hat: ``(..., 3)`` predicted translations, metres.
        t: ``(..., 3)`` ground truth, metres; leading shapes broadcast.
        squared: False (default) -> Euclidean norm in cm; True -> squared norm in cm^2 (Eq. 14 as
            printed, and the reference code). ``TE^2 < 2 cm^2`` is ``TE < 1.414 cm``.
    Returns:
        ``(...)`` errors in cm (or cm^2).
    """
    t_hat, t = _as_tensor(t_hat, "t_hat"), _as_tensor(t, "t")
    for x, name in ((t_hat, "t_hat"), (t, "t")):
        if x.dim() < 1 or x.shape[-1] != 3:
            raise ValueError(f"argument '{name}' must have shape (..., 3), got {tuple(x.shape)}")
    d2 = ((t_hat - t.to(t_hat.device)) * 100.0).square().sum(-1)  # metres -> cm
    return d2 if squared else d2.sqrt()


def map_at(errors, thresholds):
    """The paper's "mAP": fraction of instances with ``error < threshold``.

    Args:
        errors: ``(..., K)`` per-instance errors (tensor, array or list); the fraction is taken
            over the last axis. NaN / inf count as misses.
        thresholds: a real number (Python, NumPy or a 0-d array / tensor) or a sequence of them,
            in the units of ``errors``. The comparison is in float64.
    Returns:
        ``dict`` threshold (float) -> fraction. For 1-D ``errors`` the fractions are Python
        floats; with leading dimensions they are ``(...)`` float64 tensors. ``K = 0`` gives NaN.
    """
    errors = _float64(errors, "errors")
    if errors.dim() == 0:
        raise ValueError("argument 'errors' must have at least one dimension (instances)")
    out = {}
    for thr in _thresholds(thresholds):
        if errors.shape[-1] == 0:
            frac = torch.full(errors.shape[:-1], float("nan"), dtype=torch.float64)
        else:
            frac = (errors < thr).double().mean(-1)  # NaN < thr is False: a miss
        out[thr] = frac.item() if errors.dim() == 1 else frac
    return out


def paired_bootstrap(errors_a, errors_b, threshold, samples=2000, level=0.95, seed=0):
    """How much more often method ``b`` than method ``a`` gets below ``threshold``, with a
    percentile interval from resampling the instances (both methods' errors together: paired).

    Args:
        errors_a, errors_b: ``(K,)`` errors of two methods on the same ``K`` instances; NaN / inf
            count as misses, as in :func:`map_at`.
        threshold: in the units of the errors.
        samples: bootstrap resamples; ``level``: the interval's coverage.
    Returns:
        dict with ``diff`` (fraction of ``b`` minus fraction of ``a``), ``low`` and ``high`` (the
        interval), ``only_a`` and ``only_b`` (instances below the threshold for one method only).
    """
    a, b = _float64(errors_a, "errors_a"), _float64(errors_b, "errors_b")
    if a.dim() != 1 or a.shape != b.shape or a.numel() == 0:
        raise ValueError(f"paired_bootstrap: need two non-empty (K,) error vectors of one length, "
                         f"got {tuple(a.shape)} and {tuple(b.shape)}")
    gain = (b < threshold).double() - (a < threshold).double()  # +1 gained, -1 lost; NaN misses
    idx = torch.randint(0, a.numel(), (samples, a.numel()),
                        generator=torch.Generator().manual_seed(seed))
    q = torch.tensor([(1 - level) / 2, (1 + level) / 2], dtype=torch.float64)
    low, high = torch.quantile(gain[idx].mean(1), q).tolist()
    return {"diff": gain.mean().item(), "low": low, "high": high,
            "only_a": int((gain < 0).sum()), "only_b": int((gain > 0).sum())}


def map_per_object(errors, obj_ids, thresholds):
    """:func:`map_at` per object id.

    Args:
        errors: ``(K,)`` per-instance errors.
        obj_ids: ``(K,)`` object ids (ints), aligned with ``errors``.
        thresholds: as in :func:`map_at`.
    Returns:
        ``dict`` obj_id -> {threshold: fraction}, object ids in increasing order.
    """
    errors = _float64(errors, "errors").reshape(-1)
    ids = [int(i) for i in _as_tensor(obj_ids, "obj_ids").reshape(-1).tolist()]
    if len(ids) != errors.numel():
        raise ValueError(f"map_per_object: {errors.numel()} errors but {len(ids)} obj_ids")
    out = {}
    for obj in sorted(set(ids)):
        mask = torch.tensor([i == obj for i in ids], dtype=torch.bool)
        out[obj] = map_at(errors[mask], thresholds)
    return out


def add_error(H_hat, H, model_points, symmetric=False):
    """ADD (or ADD-S) between two poses of a model: mean point distance, in the points' units.

    ``ADD = mean_m ||H_hat m - H m||``; ``ADD-S = mean_m min_m' ||H_hat m - H m'||`` (closest
    point, for symmetric objects). ``H_hat`` and ``H`` must map *model points* (e.g. BOP's
    ``cam_T_m2c``, or ``se3_inverse(H0)``); applying H0 itself would measure distances in the
    model frame between mapped model points, which is not ADD.

    Args:
        H_hat: ``(..., 4, 4)`` predicted poses applied to the model points.
        H: ``(..., 4, 4)`` ground-truth poses.
        model_points: ``(..., M, 3)`` model points (model frame, metres).
        symmetric: False -> ADD, True -> ADD-S.
    Returns:
        ``(...)`` mean distances, metres. Compare with ``0.1 * diameter``.
    Raises:
        ValueError: naming ``model_points`` if it holds no points (``M = 0``), for ADD and ADD-S.
    """
    H_hat, H = _as_tensor(H_hat, "H_hat"), _as_tensor(H, "H")
    model_points = _as_tensor(model_points, "model_points").to(H_hat)
    if model_points.dim() >= 2 and model_points.shape[-2] == 0:
        raise ValueError(f"add_error: argument 'model_points' has no points (shape "
                         f"{tuple(model_points.shape)}); ADD(-S) is undefined")
    X_hat = transform_points(H_hat, model_points)  # (..., M, 3)
    X = transform_points(H.to(H_hat), model_points)
    if not symmetric:
        return torch.linalg.vector_norm(X_hat - X, dim=-1).mean(-1)
    X_hat, X = torch.broadcast_tensors(X_hat, X)
    return torch.cdist(X_hat, X).amin(-1).mean(-1)  # (..., M, M) -> closest ground-truth point


@dataclass(frozen=True)
class PoseErrors:
    """Errors of one (or a batch of) predicted ``H0`` against a sample; tensors of shape ``(...)``.

    Attributes:
        re_deg: rotation error, degrees (identical for H0 and cam_T_m2c).
        te_cm: Euclidean translation error of ``H0`` (source -> model), cm.
        te2_cm2: squared translation error of ``H0``, cm^2 (the paper's printed TE).
        te_cam_cm: Euclidean translation error of ``cam_T_m2c`` (model -> camera), cm; equal to the
            error of the translation of ``H0^-1`` (model -> centred source).
        te_cam2_cm2: its square, cm^2: exactly the reference code's TE (it scores ``H0^-1``).
        add_cm: ADD (or ADD-S if the sample is symmetric), cm; None without model points.
        add_pass: ``add < 0.1 * diameter``; None without ``model_diameter``.
        valid: ``H_hat`` is finite and its rotation block a rotation; where False every error
            above is NaN (and ``add_pass`` False): undefined, a miss.

    Every field but ``valid`` has its entry (unit, summary keys, column) in
    :data:`minireg.results.METRICS`.
    """

    re_deg: torch.Tensor
    te_cm: torch.Tensor
    te2_cm2: torch.Tensor
    te_cam_cm: torch.Tensor
    te_cam2_cm2: torch.Tensor
    add_cm: torch.Tensor | None = None
    add_pass: torch.Tensor | None = None
    valid: torch.Tensor | None = None


def pose_errors(H_hat, sample, add_fraction=0.1):
    """All errors of a predicted ``H0`` (``T_model_from_source``) for one sample (or a batch).

    Args:
        H_hat: ``(..., 4, 4)`` predicted ``H0``.
        sample: dict with ``H0 (..., 4, 4)`` and ``source_centroid (..., 3)`` (metres); optionally
            ``cam_T_m2c`` (derived from H0 when missing), ``model (..., M, 3)`` for ADD(-S),
            ``model_diameter`` (metres) for the pass test, and ``symmetric`` (bool, default False;
            for a batch also one bool per pair).
        add_fraction: ADD(-S) acceptance threshold as a fraction of the diameter (BOP: 0.1).
    Returns:
        :class:`PoseErrors`; every error is NaN where ``H_hat`` is non-finite or not a rotation.
    """
    for key in ("H0", "source_centroid"):
        if key not in sample:
            raise KeyError(f"pose_errors: sample has no '{key}' (keys: {sorted(sample)})")
    H_hat = _as_tensor(H_hat, "H_hat").double()
    valid = is_rotation(_rotation_block(H_hat, "H_hat")) & torch.isfinite(H_hat).flatten(-2).all(-1)
    H_hat = torch.where(valid[..., None, None], H_hat, math.nan)  # undefined errors: NaN
    H0 = _as_tensor(sample["H0"], "sample['H0']").double().to(H_hat.device)
    c = _as_tensor(sample["source_centroid"], "sample['source_centroid']").double().to(H0.device)
    T_hat = H0_to_cam_T_m2c(H_hat, c)
    if "cam_T_m2c" in sample:
        T = _as_tensor(sample["cam_T_m2c"], "sample['cam_T_m2c']").double().to(H0.device)
    else:
        T = H0_to_cam_T_m2c(H0, c)
    add_cm = add_pass = None
    if sample.get("model") is not None:
        model = _as_tensor(sample["model"], "sample['model']").double()
        sym = torch.as_tensor(sample.get("symmetric", False), dtype=torch.bool)  # () or per pair
        add = add_error(T_hat, T, model, False)
        if sym.any():  # ADD-S where the pair's object is symmetric (a batch may hold both kinds)
            add = torch.where(sym.to(add.device), add_error(T_hat, T, model, True), add)
        add_cm = add * 100.0
        if sample.get("model_diameter") is not None:
            diameter = _as_tensor(sample["model_diameter"], "sample['model_diameter']").double()
            add_pass = add < add_fraction * diameter.to(add.device)
    return PoseErrors(
        re_deg=rotation_error_deg(H_hat, H0),
        te_cm=translation_error_cm(H_hat[..., :3, 3], H0[..., :3, 3]),
        te2_cm2=translation_error_cm(H_hat[..., :3, 3], H0[..., :3, 3], squared=True),
        te_cam_cm=translation_error_cm(T_hat[..., :3, 3], T[..., :3, 3]),
        te_cam2_cm2=translation_error_cm(T_hat[..., :3, 3], T[..., :3, 3], squared=True),
        add_cm=add_cm,
        add_pass=add_pass,
        valid=valid,
    )

