"""Training losses for the surrogate (Eq. 10 and Eq. 13)."""

import torch

from .diffusion import posterior_twist
from .lie import transform_points


def surrogate_l1_loss(H_pred, H_true, points):
    """The L1 point loss of Eq. 13: ``mean_i || H_true x_i - H_pred x_i ||_1``, averaged over the batch.

    Args:
        H_pred: ``(B, 4, 4)`` predicted ``H_{t->0}``.
        H_true: ``(B, 4, 4)`` target ``H_0 H_t^-1``.
        points: ``(B, N, 3)`` the moved source ``X_t`` (metres).
    Returns:
        scalar loss, metres.
    """
    diff = transform_points(H_true, points) - transform_points(H_pred, points)
    return diff.abs().sum(-1).mean()


def denoising_matching_loss(H_pred, H0, H_t, t, schedule):
    """The denoising matching term in the Lie algebra (Eq. 10), with ``mu_theta`` from Eq. 12.

    ``|| (lambda_0 Log H_0 + lambda_1 Log H_t) - (lambda_0 Log(f_theta H_t) + lambda_1 Log H_t) ||_1``,
    which is ``lambda_0 || Log H_0 - Log(f_theta H_t) ||_1``: zero exactly when
    ``f_theta = H_0 H_t^-1`` (Eq. 11), the target of :func:`surrogate_l1_loss`.

    Args:
        H_pred: ``(B, 4, 4)`` the surrogate's ``H_{t->0}``.
        H0, H_t: ``(B, 4, 4)``.
        t: ``(B,)`` or int times.
    """
    t = torch.as_tensor(t).long().expand(H_t.shape[:-2])
    target = posterior_twist(H0, H_t, t, schedule)  # Eq. 8's mean
    mean = posterior_twist(H_pred @ H_t, H_t, t, schedule)  # Log(mu_theta), Eq. 12
    return (target - mean).abs().sum(-1).mean()


def correspondence_loss(log_matches, H_true, source, model, radius):
    """Cross-entropy of soft correspondences against the true nearest model points.

    For each source point ``x_i`` the true partner is the model point nearest to ``H_true x_i``;
    points with no model point within ``radius`` (occluders, noise, the model's sampling) are left
    out. Not in the paper: an auxiliary term that supervises every match, not only the pose the
    matches produce (which Eq. 13 sees through the Procrustes solve).

    Args:
        log_matches: ``(B, N, M)`` log-probabilities over the model points per source point.
        H_true: ``(B, 4, 4)`` target ``H_{t->0}``.
        source: ``(B, N, 3)`` the moved source ``X_t`` (metres).
        model: ``(B, M, 3)`` metres.
        radius: metres.
    Returns:
        scalar loss (nats per matched point; 0 when nothing matches).
    """
    with torch.no_grad():
        dist, nearest = torch.cdist(transform_points(H_true, source), model).min(dim=-1)
        valid = dist < radius  # (B, N)
    picked = log_matches.gather(-1, nearest.unsqueeze(-1)).squeeze(-1)  # (B, N)
    return -(picked * valid).sum() / valid.sum().clamp(min=1)
