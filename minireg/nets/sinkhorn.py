"""Sinkhorn matching with slack (RPM-Net): ``P @ values`` without forming ``P``, with its own
backward pass. Used by :class:`minireg.nets.rpmnet.RPMNet`; checked against the padded log-domain
loop in ``tests/test_nets.py``."""

import torch

_LOG_FLOOR = -60.0  # smallest exponent kept in the Sinkhorn kernel (see _SinkhornMatch)


def _times(K, x):
    """``K @ x`` for ``K (B, N, M)``, ``x (B, M, C)``, computed as ``(x^T K^T)^T``: for a thin
    ``x`` PyTorch's CPU batched product is up to 5x faster this way round (32 x 512 x 1024, one
    thread: 22 -> 4 ms at C = 1; ``tests/benchmarks/bench_sinkhorn.py``)."""
    return (x.transpose(-1, -2) @ K.transpose(-1, -2)).transpose(-1, -2)


def _t_times(K, y):
    """``K^T @ y`` for ``K (B, N, M)``, ``y (B, N, C)``, as ``(y^T K)^T``: the product reads ``K``
    row by row (72 -> 4 ms at C = 1, as :func:`_times`)."""
    return (y.transpose(-1, -2) @ K).transpose(-1, -2)


class _SinkhornMatch(torch.autograd.Function):
    """``P V`` for the slack-Sinkhorn matrix ``P`` of ``log_alpha`` (see :func:`sinkhorn_match`).

    Forward: ``K = exp(log_alpha - r)``, rounds ``a_t = 1 / (K b_{t-1} + s)``,
    ``b_t = 1 / (K^T a_t + 1)`` from ``b_0 = 1``, output ``Y = a_T * K (b_T * V)``.
    Backward with ``G = dL/dY``: ``dL/dP = G V^T`` has rank ``C``, so ``dL/da_T`` and ``dL/db_T`` are
    two thin products. Walking the rounds in reverse, ``g_z = -b_t^2 g_b`` (``b_t = 1 / z``) feeds
    ``g_a = K g_z`` and ``g_y = -a_t^2 g_a`` feeds ``g_b = K^T g_y``; every round adds a rank-one
    term to ``dL/dK``, so all terms are summed in a single product of ``(N, C + 2T)`` by
    ``(C + 2T, M)`` factors. The ``(N, M)`` matrices are read about a dozen times in total.
    """

    @staticmethod
    def forward(ctx, log_alpha, values, n_iters):
        shift = log_alpha.amax(dim=2, keepdim=True).clamp(min=0.0)  # (B, N, 1), cancels exactly
        # floor at exp(-60) ~ 1e-26 of the row's largest entry: below about exp(-87) float32
        # stores denormals, whose exp and products are much slower on x86 CPUs
        K = (log_alpha - shift).clamp_(min=_LOG_FLOOR).exp_()
        slack = torch.exp(-shift)
        b = log_alpha.new_ones(log_alpha.shape[0], log_alpha.shape[2], 1)
        As, Bs = [], [b]
        for _ in range(n_iters):
            a = 1.0 / (_times(K, b) + slack)  # (B, N, 1), row normalisation
            b = 1.0 / (_t_times(K, a) + 1.0)  # (B, M, 1), column normalisation
            As.append(a)
            Bs.append(b)
        KbV = _times(K, b * values)  # (B, N, C)
        ctx.save_for_backward(K, values, torch.cat(As, -1), torch.cat(Bs, -1), KbV)
        return a * KbV

    @staticmethod
    def backward(ctx, G):
        K, V, A, Bv, KbV = ctx.saved_tensors  # A (B, N, T), Bv (B, M, T + 1)
        a, b = A[..., -1:], Bv[..., -1:]
        aG = a * G  # (B, N, C)
        KT_aG = _t_times(K, aG)  # (B, M, C)
        grad_values = b * KT_aG  # P^T G
        g_a = (G * KbV).sum(-1, keepdim=True)  # ((G V^T) * K) b
        g_b = (V * KT_aG).sum(-1, keepdim=True)  # ((G V^T) * K)^T a
        left, right = [aG], [b * V]  # direct term (G V^T) * a b^T
        for t in range(A.shape[-1] - 1, -1, -1):
            g_z = -Bv[..., t + 1:t + 2] ** 2 * g_b
            g_a = g_a + _times(K, g_z)
            g_y = -A[..., t:t + 1] ** 2 * g_a
            g_b = _t_times(K, g_y)
            left += [A[..., t:t + 1], g_y]
            right += [g_z, Bv[..., t:t + 1]]
            g_a = 0.0
        grad_K = torch.cat(left, -1) @ torch.cat(right, -1).transpose(-1, -2)
        return grad_K.mul_(K), grad_values, None


def sinkhorn_match(log_alpha, values, n_iters):
    """``P @ values`` for the Sinkhorn match matrix ``P`` of ``exp(log_alpha)`` with slack.

    ``exp(log_alpha)`` is padded with a slack row and column of ones and the rows and columns of
    its real block are normalised in turn (not the slack row and column), as in RPM-Net, so a
    point without a partner can send its mass to the slack; ``P`` is the real block after the last
    column normalisation. Instead of padding and iterating on the log matrix, the scalings are
    kept as vectors: the padded matrix is ``[[diag(a) K diag(b), a s], [b^T, 1]]`` with
    ``K = exp(log_alpha - r)``, ``s = exp(-r)``; a row round sets ``a_i = 1 / ((K b)_i + s_i)``, a
    column round ``b_j = 1 / ((K^T a)_j + 1)``. The per-row shift ``r_i = max(0, max_j
    log_alpha_ij)`` keeps ``K <= 1`` and cancels exactly (a row's scale is undone by its next
    normalisation), so each round is a matrix-vector product instead of a logsumexp, and ``P``
    itself is never formed (``values = I`` returns it). Entries of ``K`` below ``exp(-60)`` are
    raised to it: float32 would store them as denormals, which slow the whole match down.

    Args:
        log_alpha: ``(B, N, M)`` affinities.
        values: ``(B, M, C)`` per-model-point values (e.g. ``[xyz, 1]``).
        n_iters: row + column normalisation rounds (RPM-Net: 5), ``>= 1``.
    Returns:
        ``(B, N, C)``: ``sum_j P_ij values_j``.
    """
    if n_iters < 1:
        raise ValueError(f"'n_iters' must be >= 1, got {n_iters}")
    return _SinkhornMatch.apply(log_alpha, values, int(n_iters))
