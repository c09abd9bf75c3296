"""Graders for notebook 09 (the evaluation: Table 1 with the classical baselines).

* 9.1 :func:`check_map_per_object`: the paper's "mAP" per object from per-instance errors.
* 9.2 :func:`check_add_s`: BOP's ADD-S (closest-point distance) for symmetric objects.
"""

import math

import torch

from .. import lie
from ..lie_sampling import random_se3
from ..metrics import add_error, map_per_object
from . import call_student, check, check_close, grader


def _error_cases(g):
    """``(name, errors (K,), obj_ids (K,), threshold)``: errors in any unit, objects interleaved."""
    K = 60
    obj_ids = torch.tensor([(5, 2, 9)[i % 3] for i in range(K)])
    errors = 10 * torch.rand(K, generator=g, dtype=torch.float64)
    ties = errors.clone()
    ties[::4] = 5.0                                      # exactly at the threshold: a miss
    failed = errors.clone()
    failed[1::7] = math.nan                              # a method that failed: a miss
    failed[2::9] = math.inf
    lone = torch.cat([errors[:10], torch.tensor([0.5], dtype=torch.float64)])
    lone_ids = torch.cat([obj_ids[:10], torch.tensor([7])])
    return (("three objects, interleaved", errors, obj_ids, 2.5),
            ("errors exactly at the threshold", ties, obj_ids, 5.0),
            ("NaN and inf errors (failed predictions)", failed, obj_ids, 6.0),
            ("an object with a single instance", lone, lone_ids, 1.0))


@grader("9.1 map_per_object",
        forbid=("minireg.metrics.map_per_object", "minireg.metrics.map_at"))
def check_map_per_object(student_fn, label, seed):
    """Grade ``student_fn(errors (K,), obj_ids (K,), threshold) -> {obj_id: fraction}``.

    ``errors`` is float64, ``obj_ids`` int64 and ``threshold`` a float; the answer maps every
    object id present (a Python ``int``) to the fraction of its instances with
    ``error < threshold``; NaN or inf errors are misses. The reference is
    :func:`minireg.metrics.map_per_object`.
    """
    g = torch.Generator().manual_seed(seed)
    hints = {
        "errors exactly at the threshold": "the test is strict: an error equal to the threshold "
                                           "is a miss",
        "NaN and inf errors (failed predictions)": "NaN and inf are misses, and they still "
                                                   "count in the denominator",
    }
    for name, errors, obj_ids, thr in _error_cases(g):
        got = call_student(student_fn, errors, obj_ids, thr)
        ref = {k: v[thr] for k, v in map_per_object(errors, obj_ids, thr).items()}
        check(f"{label} {name}: type", isinstance(got, dict),
              f"return a dict {{obj_id: fraction}}, not {type(got).__name__}")
        try:  # accept int or 0-d tensor keys and float or 0-d tensor values
            got = {int(k): float(v) for k, v in got.items()}
        except (TypeError, ValueError, RuntimeError):
            check(f"{label} {name}: entries", False, "keys must be object ids (ints) and values "
                  "single numbers (floats)")
        keys = sorted(got)
        check(f"{label} {name}: object ids", keys == sorted(ref),
              f"expected one entry per object id present ({len(ref)} objects), got "
              f"{len(keys)} entries; use the ids as keys, not their positions")
        worst = max(abs(got[k] - ref[k]) for k in ref)
        check(f"{label} {name}: fractions", worst < 1e-12,
              hints.get(name, "for each object: the number of its instances below the threshold "
                        "over the number of its instances") + f" (largest error {worst:.1e})")
    errors, obj_ids, thr = _error_cases(g)[0][1:]
    got = {int(k): float(v) for k, v in call_student(student_fn, errors, obj_ids, thr).items()}
    pooled = (errors < thr).double().mean().item()
    counts = {int(o): int((obj_ids == o).sum()) for o in obj_ids.unique()}
    weighted = sum(got[o] * n for o, n in counts.items()) / len(errors)
    check(f"{label} the instance-weighted mean of the objects is the pooled fraction",
          abs(weighted - pooled) < 1e-12, "weighting each object's fraction by its number of "
          "instances must give the fraction over all instances")


def _cylinder():
    """A cylinder (radius 4 cm, height 12 cm) sampled on a grid of 10 deg, ``(576, 3)`` metres.

    Side: 36 angles x 10 heights; caps: 36 angles x radii 1, 2, 3 cm at z = +-6 cm. A turn about
    the z axis by a multiple of 10 deg maps the point set onto itself.
    """
    theta = torch.arange(36, dtype=torch.float64) * math.pi / 18
    ring = torch.stack([theta.cos(), theta.sin()], dim=-1)  # (36, 2)
    side = [torch.cat([0.04 * ring, torch.full((36, 1), z, dtype=torch.float64)], -1)
            for z in torch.linspace(-0.06, 0.06, 10, dtype=torch.float64).tolist()]
    caps = [torch.cat([r * ring, torch.full((36, 1), z, dtype=torch.float64)], -1)
            for r in (0.01, 0.02, 0.03) for z in (-0.06, 0.06)]
    return torch.cat(side + caps)


def _about_z(angle_deg):
    H = torch.eye(4, dtype=torch.float64)
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    H[:2, :2] = torch.tensor([[c, -s], [s, c]], dtype=torch.float64)
    return H


@grader("9.2 add_s", forbid=("minireg.metrics.add_error", "minireg.metrics.pose_errors"))
def check_add_s(student_fn, label, seed):
    """Grade ``student_fn(H_hat (B, 4, 4), H (B, 4, 4), model_points (M, 3)) -> (B,)`` metres.

    ADD-S: for every model point moved by ``H_hat``, the distance to the closest model point
    moved by ``H``, averaged over the points. The reference is
    :func:`minireg.metrics.add_error` with ``symmetric=True``.
    """
    g = torch.Generator().manual_seed(seed)
    model = 0.05 * torch.randn(300, 3, generator=g, dtype=torch.float64)
    model[:, 0] *= 2.0                                   # an elongated, asymmetric blob
    H = random_se3(6, trans_scale=0.3, generator=g, dtype=torch.float64)
    H[:, 2, 3] += 0.8                                    # in front of a camera
    noise = lie.se3_exp(0.05 * torch.randn(6, 6, generator=g, dtype=torch.float64))
    H_hat = H @ noise                                    # nearby predictions
    got = call_student(student_fn, H_hat, H, model)
    check_close(f"{label} random poses", got, add_error(H_hat, H, model, symmetric=True),
                "for each point under the predicted pose take the closest point under the "
                "ground-truth pose (not the point with the same index), then average",
                atol=1e-7, rtol=1e-6)  # torch.cdist is accurate to ~1e-9 m here
    check_close(f"{label} zero for identical poses", call_student(student_fn, H, H, model),
                torch.zeros(6, dtype=torch.float64), "ADD-S of a pose with itself is 0",
                atol=1e-7, rtol=0)
    cylinder = _cylinder()
    spin = torch.stack([_about_z(a) for a in (30.0, 90.0, 170.0)])  # turns about the axis
    pose = random_se3(1, trans_scale=0.2, generator=g, dtype=torch.float64)
    got = call_student(student_fn, pose @ spin, pose.expand(3, 4, 4), cylinder)
    check_close(f"{label} a cylinder turned about its axis: 0", got,
                torch.zeros(3, dtype=torch.float64), "these turns map the cylinder's points onto "
                "each other: every moved point has a partner at distance 0", atol=1e-7, rtol=0)
    one = call_student(student_fn, H_hat[:1].float(), H[:1].float(), model.float())
    check_close(f"{label} float32 inputs, B = 1", one,
                add_error(H_hat[:1], H[:1], model, symmetric=True).float(),
                "compute in the dtype of the inputs", atol=1e-6, rtol=1e-4)
