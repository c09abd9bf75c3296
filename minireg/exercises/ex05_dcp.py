"""Graders for notebook 05 (the surrogate's job, and DCP block by block).

* 5.1 :func:`check_edgeconv_max`: EdgeConv's pooled term from per-point projections, without
  building the ``(B, N, k, C)`` tensor of edges (the linearity trick of ``minireg.nets.dcp``).
"""

import torch

from ..nets.common import knn
from . import call_student, check_close, grader

_FORBID = ("minireg.nets.common.neighbour_max", "minireg.nets.common.gather",
           "minireg.nets.common._running_max")


def _edges_reference(x, W, phi_x, idx):
    """``max_j W (x_j - x_i) + phi_x_i`` edge by edge: ``x (B, N, C_in)``, ``W (C, C_in)``."""
    x_j = torch.stack([x[b, idx[b]] for b in range(x.shape[0])])  # (B, N, k, C_in)
    return ((x_j - x[:, :, None]) @ W.T).amax(dim=2) + phi_x


def _case(seed, B, N, k, C_in, C, dtype, shuffle=False):
    """Points (a different cloud per batch element), their kNN, ``Theta``, ``Phi x`` and the
    edge-by-edge reference, all from ``seed``: ``(theta_x, phi_x, idx), reference``."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(B, N, C_in, generator=g, dtype=dtype)
    idx = knn(x, k)
    if shuffle:  # the neighbours in any order: the max does not care
        idx = idx[..., torch.randperm(k, generator=g)]
    W = torch.randn(C, C_in, generator=g, dtype=dtype) / C_in**0.5
    phi_x = torch.randn(B, N, C, generator=g, dtype=dtype)
    return (x @ W.T, phi_x, idx), lambda: _edges_reference(x, W, phi_x, idx)


def _inputs(seed, *args):
    return _case(seed, *args)[0]


def _reference(seed, *args):
    """Drawn again after the student's call: ``x`` and ``Theta`` exist only while it is computed."""
    return _case(seed, *args)[1]()


@grader("5.1 edgeconv_max", forbid=_FORBID)
def check_edgeconv_max(student_fn, label, seed):
    """Grade ``student_fn(theta_x (B, N, C), phi_x (B, N, C), idx (B, N, k)) -> (B, N, C)``.

    Reference, built edge by edge: ``h[b, i] = max_j Theta (x[b, idx[b, i, j]] - x[b, i]) +
    phi_x[b, i]`` with ``theta_x = Theta x``, channel by channel (before EdgeConv's LayerNorm).
    """
    cases = (("a batch of two clouds", (2, 40, 6, 3, 8, torch.float64)),
             ("neighbours listed in any order", (3, 25, 5, 3, 4, torch.float64, True)),
             ("k = 1: a point's only neighbour is itself", (2, 15, 1, 3, 5, torch.float64)),
             ("features as inputs (a later layer)", (1, 30, 8, 16, 12, torch.float64)),
             ("float32", (2, 50, 10, 3, 8, torch.float32)))
    for i, (name, args) in enumerate(cases):
        got = call_student(student_fn, *_inputs(seed + i, *args))
        hint = ("take, for each point i, the channel-wise max of theta_x over its neighbours, "
                "subtract theta_x of i itself and add phi_x of i; each batch element indexes its "
                "own points (idx[b] points into batch element b)")
        if name.startswith("k = 1"):
            hint = "with the point as its only neighbour the max term is Theta (x_i - x_i) = 0"
        atol = 1e-4 if args[5] is torch.float32 else 1e-10
        check_close(f"{label} {name}", got, _reference(seed + i, *args), hint, atol=atol, rtol=1e-5)
