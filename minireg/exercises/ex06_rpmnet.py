"""Graders for notebook 06 (RPMNet).

* 6.1 :func:`check_point_pair_features`: RPMNet's point-pair features of a pair of oriented points.
* 6.2 :func:`check_annealed_affinity`: RPMNet's affinities ``-beta (|f_i - g_j|^2 - alpha)``.
"""

import torch
import torch.nn.functional as F

from .. import lie
from ..lie_sampling import random_se3
from ..nets.common import gather, knn, point_pair_features
from . import call_student, check, check_close, grader


def _oriented_cloud(g, B, N, k, dtype):
    """Random points ``(B, N, 3)`` (metres), unit normals and their ``k``-NN neighbourhoods."""
    points = 0.05 * torch.randn(B, N, 3, generator=g, dtype=dtype)
    normals = F.normalize(torch.randn(B, N, 3, generator=g, dtype=dtype), dim=-1)
    return points, normals, knn(points, k)


def _pairs(points, normals, idx):
    """``(p, n_p, q, n_q)``, each ``(B, N, k, 3)``, for every point and neighbour."""
    p = points.unsqueeze(2).expand(*idx.shape, 3)
    n_p = normals.unsqueeze(2).expand(*idx.shape, 3)
    return p, n_p, gather(points, idx), gather(normals, idx)


def _features(points, normals, idx):
    """The library's PPF ``(B, N, k, 4)`` of every point and neighbour (neighbour 0: the point)."""
    return point_pair_features(points, normals, idx)[1]


@grader("6.1 point_pair_features", forbid=("minireg.nets.common.point_pair_features",
                                           "minireg.nets.common._angle"))
def check_point_pair_features(student_fn, label, seed):
    """Grade ``student_fn(p, n_p, q, n_q) -> (..., 4)``; each input ``(..., 3)``, normals unit.

    The reference is :func:`minireg.nets.common.point_pair_features`:
    ``(angle(n_p, d), angle(n_q, d), angle(n_p, n_q), |d|)`` with ``d = q - p``, angles in
    ``[0, pi]`` radians and 0 for a zero vector.
    """
    g = torch.Generator().manual_seed(seed)
    points, normals, idx = _oriented_cloud(g, 2, 40, 8, torch.float64)
    p, n_p, q, n_q = _pairs(points, normals, idx)
    got = call_student(student_fn, p[:, :, 1:], n_p[:, :, 1:], q[:, :, 1:], n_q[:, :, 1:])
    check_close(f"{label} pairs of distinct points", got, _features(points, normals, idx)[:, :, 1:],
                "the order is (angle(n_p, d), angle(n_q, d), angle(n_p, n_q), |d|) with d = q - p; "
                "angles are unsigned, in radians", atol=1e-7, rtol=1e-6)
    got = call_student(student_fn, p[:, :, 0], n_p[:, :, 0], q[:, :, 0], n_q[:, :, 0])
    check_close(f"{label} a point paired with itself (d = 0)", got,
                _features(points, normals, idx)[:, :, 0],
                "every feature is 0 when q = p: angle(n, 0) must be 0, not 0 / 0; "
                "atan2(|a x b|, a . b) gives this for free", atol=1e-7, rtol=0)
    b, i, j = (int(torch.randint(n, (), generator=g)) for n in (2, 40, 8))
    one = call_student(student_fn, p[b, i, j], n_p[b, i, j], q[b, i, j], n_q[b, i, j])
    check_close(f"{label} a single pair, inputs of shape (3,)", one,
                _features(points, normals, idx)[b, i, j],
                "work on any leading shape: reduce over the last axis only", atol=1e-7, rtol=1e-6)
    H = random_se3(1, trans_scale=0.2, generator=g, dtype=torch.float64)[0]
    R = H[:3, :3]
    moved = call_student(student_fn, lie.transform_points(H, p[:, :, 1:]), n_p[:, :, 1:] @ R.T,
                         lie.transform_points(H, q[:, :, 1:]), n_q[:, :, 1:] @ R.T)
    check_close(f"{label} unchanged by a rigid motion", moved,
                _features(points, normals, idx)[:, :, 1:],
                "rotating and translating both points (and rotating the normals) must not "
                "change the features", atol=1e-7, rtol=1e-6)
    points32, normals32, idx32 = _oriented_cloud(g, 1, 30, 6, torch.float32)
    got = call_student(student_fn, *(x[:, :, 1:] for x in _pairs(points32, normals32, idx32)))
    check_close(f"{label} float32 inputs", got, _features(points32, normals32, idx32)[:, :, 1:],
                "compute in the dtype of the inputs (no float64-only constants)", atol=1e-4,
                rtol=0)


def _affinity(feat_x, feat_m, beta, alpha):
    diff2 = ((feat_x[:, :, None] - feat_m[:, None]) ** 2).sum(-1)  # (B, N, M)
    return -beta[:, None, None] * (diff2 - alpha[:, None, None])


@grader("6.2 annealed_affinity")
def check_annealed_affinity(student_fn, label, seed):
    """Grade ``student_fn(feat_x (B, N, F), feat_m (B, M, F), beta (B,), alpha (B,)) -> (B, N, M)``.

    Reference: ``log_alpha[b, i, j] = -beta[b] * (|feat_x[b, i] - feat_m[b, j]|^2 - alpha[b])``.
    """
    g = torch.Generator().manual_seed(seed)
    cases = (("unit features, as in RPMNet", 3, 20, 30, 16, True),
             ("features of any length", 2, 12, 9, 5, False),
             ("one pair, B = 1", 1, 7, 11, 8, True))
    for name, B, N, M, C, unit in cases:
        feat_x = torch.randn(B, N, C, generator=g, dtype=torch.float64)
        feat_m = torch.randn(B, M, C, generator=g, dtype=torch.float64)
        if unit:
            feat_x, feat_m = F.normalize(feat_x, dim=-1), F.normalize(feat_m, dim=-1)
        beta = 0.5 + 10 * torch.rand(B, generator=g, dtype=torch.float64)
        alpha = 2 * torch.rand(B, generator=g, dtype=torch.float64)
        got = call_student(student_fn, feat_x, feat_m, beta, alpha)
        hint = ("squared Euclidean distances between every feature pair, minus alpha, times "
                "-beta; beta and alpha hold one value per batch element")
        if not unit:
            hint += "; do not assume unit-length features here"
        check_close(f"{label} {name}", got, _affinity(feat_x, feat_m, beta, alpha), hint,
                    atol=1e-9, rtol=1e-9)
    # the slack wins exactly where the affinity is negative: |f - g|^2 > alpha (the last case)
    diff2 = ((feat_x[:, :, None] - feat_m[:, None]) ** 2).sum(-1)
    check(f"{label} pairs farther than alpha score below the slack's 0",
          torch.equal(got < 0, diff2 > alpha[:, None, None]),
          "a pair with |f - g|^2 > alpha must get a negative affinity")
