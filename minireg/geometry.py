"""Rigid alignment from correspondences (weighted Procrustes / Kabsch), and an oracle surrogate.

The SVD head of both networks and the oracle share this one solve; its backward pass is written
out so that it stays finite when singular values coincide.
"""

import numbers

import torch

from .lie import se3_from_rt, se3_inverse, so3_hat, so3_vee


class _SpecialProcrustes(torch.autograd.Function):
    """``R = argmax_{R in SO(3)} <R, A>`` for ``(B, 3, 3)`` matrices ``A``, computed in float64.

    Forward: ``A = U S V^T``, ``R = U diag(1, 1, det(U V^T)) V^T``.
    Backward: optimality makes ``R^T A = P`` symmetric. Differentiating, with ``dR = R [w]_x``,
    gives ``(tr(P) I - P) w = vee(R^T dA - dA^T R)``, hence ``dL/dA = R [g]_x`` with
    ``g = (tr(P) I - P)^-1 vee(R^T G - G^T R)``, ``G = dL/dR``. The matrix inverted has the pairwise
    sums of ``P``'s eigenvalues as eigenvalues, so unlike the generic SVD backward (which divides
    by differences of singular values) it is singular only where the solution is not unique.
    """

    @staticmethod
    def forward(ctx, A):
        A64 = A.double()
        bad = ~torch.isfinite(A64).flatten(-2).all(-1)  # (B,) NaN weights, a diverged step
        if bad.any():  # the SVD would raise: those rows give NaN rotations (misses) instead
            A64 = torch.where(bad[..., None, None], torch.eye(3, dtype=A64.dtype,
                                                             device=A64.device), A64)
        U, _, Vh = torch.linalg.svd(A64)
        d = torch.linalg.det(U @ Vh)
        U = torch.cat([U[..., :2], U[..., 2:] * d[..., None, None]], dim=-1)
        R = U @ Vh
        R = torch.where(bad[..., None, None], torch.full_like(R, float("nan")), R)
        ctx.save_for_backward(R, R.transpose(-1, -2) @ A64)
        return R.to(A.dtype)

    @staticmethod
    def backward(ctx, grad_R):
        R, P = ctx.saved_tensors
        P = 0.5 * (P + P.transpose(-1, -2))
        eye = torch.eye(3, dtype=P.dtype, device=P.device)
        trace = P.diagonal(dim1=-2, dim2=-1).sum(-1)[..., None, None]
        scale = P.abs().amax(dim=(-1, -2), keepdim=True)
        K = trace * eye - P + (1e-9 * scale + 1e-30) * eye
        m = 2 * so3_vee(R.transpose(-1, -2) @ grad_R.double())  # vee(X - X^T)
        g = torch.linalg.solve(K, m.unsqueeze(-1)).squeeze(-1)
        return (R @ so3_hat(g)).to(grad_R.dtype)


def weighted_procrustes(source, target, weights=None, eps=1e-8):
    """Rigid ``H`` minimising ``sum_i w_i |R x_i + t - y_i|^2`` (weighted Kabsch, det-corrected).

    Args:
        source: ``(B, N, 3)`` points ``x_i``.
        target: ``(B, N, 3)`` corresponding points ``y_i``.
        weights: ``(B, N)`` non-negative weights, or ``None`` for uniform.
        eps: added to the weight sum.
    Returns:
        ``(B, 4, 4)`` transforms with ``transform_points(H, source) ~ target``.
    """
    if weights is None:
        weights = source.new_ones(source.shape[:2])
    w = (weights / (weights.sum(dim=1, keepdim=True) + eps)).unsqueeze(-1)  # (B, N, 1)
    mean_x = (w * source).sum(dim=1)  # (B, 3)
    mean_y = (w * target).sum(dim=1)
    A = (w * (target - mean_y.unsqueeze(1))).transpose(-1, -2) @ (source - mean_x.unsqueeze(1))
    R = _SpecialProcrustes.apply(A)  # (B, 3, 3)
    t = mean_y - (R @ mean_x.unsqueeze(-1)).squeeze(-1)
    return se3_from_rt(R, t)


class OracleSurrogate:
    """A perfect surrogate: knows the source ``X`` and ``H0``, returns ``H0 H_t^-1`` exactly.

    It recovers ``H_t`` from ``X_t = H_t X`` by Procrustes on the known correspondences, so it can
    stand in for a network anywhere the reverse process expects ``surrogate(X_t, M)``.
    """

    def __init__(self, source, H0):
        self.source, self.H0 = source, H0

    def __call__(self, X_t, model):
        H_t = weighted_procrustes(self.source, X_t)
        return self.H0 @ se3_inverse(H_t)


def check_cloud_shape(points, name, fn=None):
    """Raise unless ``points`` is a non-empty floating-point ``(B, N, 3)`` tensor; the message
    names ``name`` (and the calling function ``fn``, if given). The one shape check of a cloud:
    the reverse loop and the networks' fuller :func:`~minireg.nets.common.check_cloud` use it."""
    where = f"{fn}: " if fn else ""
    if not isinstance(points, torch.Tensor):
        raise TypeError(f"{where}'{name}' must be a torch.Tensor, got {type(points).__name__}")
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"{where}'{name}' must have shape (B, N, 3), got {tuple(points.shape)}")
    if points.shape[0] == 0 or points.shape[1] == 0:
        raise ValueError(f"{where}'{name}' is empty: shape {tuple(points.shape)}")
    if not points.is_floating_point():
        raise ValueError(f"{where}'{name}' must be a floating-point tensor, got {points.dtype}")
    return points


def check_cloud_pair(source, model, fn=None):
    """:func:`check_cloud_shape` on both clouds, and one batch size for the two."""
    check_cloud_shape(source, "source", fn)
    check_cloud_shape(model, "model", fn)
    if source.shape[0] != model.shape[0]:
        where = f"{fn}: " if fn else ""
        raise ValueError(f"{where}'source' and 'model' have different batch sizes: "
                         f"{source.shape[0]} and {model.shape[0]}")


def check_integer(value, name, minimum=None):
    """Raise ``ValueError`` naming ``name`` unless ``value`` is an integer (not a bool), and at
    least ``minimum`` if given: the one integer check of the library's settings."""
    at_least = "" if minimum is None else f" >= {minimum}"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or \
            (minimum is not None and value < minimum):
        raise ValueError(f"'{name}' must be an integer{at_least}, got {value!r}")


def check_count(value, name):
    """Raise ``ValueError`` naming ``name`` unless ``value`` is an integer >= 1."""
    check_integer(value, name, 1)
