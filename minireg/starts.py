"""Several starts of a registration, and the one whose pose fits the model best.

Not in the paper. Its reverse process starts at ``H_T``, near the identity, and a scan turned far
from the model may end in the wrong basin: on the TUD-L render, half of Diff-DCP's frog scans land
more than 30 degrees off after the first step. A rotation of the scan is a free second try: run
the registration from the scan turned by each of ``K`` rotations ``R_k`` spread over SO(3), map
each estimate back (``H_k R_k`` is a pose of the unturned scan) and keep the one whose moved scan
lies closest to the model (:func:`fit_error`). That needs no ground truth, only the two clouds, as
RANSAC's hypothesis scores do; it costs ``K`` registrations (run as one batch).

The rotations are the finite rotation groups of the cube, so that they are spread evenly and
repeatable: 1 (the identity: the paper's single start), 4 (the identity and the half-turns about
x, y and z), 12 (the tetrahedral group) and 24 (all rotations of the cube onto itself). Any
rotation is then within 180 / 120 / 90 / 63 degrees of a start (median 132 / 79 / 54 / 42:
measured on 200k uniform rotations, ``tests/test_starts.py`` checks the bounds).
"""

import itertools
import math

import torch

from .geometry import check_integer
from .lie import so3_exp, transform_points

#: Numbers of starts there are rotation sets for (the identity, D2, T and O).
STARTS = (1, 4, 12, 24)


def check_starts(starts):
    """Raise ``ValueError`` unless ``starts`` is an integer in :data:`STARTS` (4.0 is not)."""
    try:
        check_integer(starts, "starts")
    except ValueError:
        starts_ok = False
    else:
        starts_ok = starts in STARTS
    if not starts_ok:
        raise ValueError(f"'starts' must be one of {STARTS}, got {starts!r}")


def start_rotations(starts, dtype=torch.float32, device=None):
    """``(starts, 3, 3)`` rotations, the identity first: see the module docstring.

    Args:
        starts: one of :data:`STARTS`.
    Returns:
        the rotation matrices of the cube's rotation group (24), its tetrahedral subgroup (12),
        its half-turns about the axes with the identity (4) or the identity alone (1).
    """
    check_starts(starts)
    mats = []
    for perm in itertools.permutations(range(3)):  # signed permutation matrices with det +1
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = torch.zeros(3, 3, dtype=torch.float64)
            m[range(3), perm] = torch.tensor(signs, dtype=torch.float64)
            if torch.linalg.det(m) > 0:
                mats.append((perm, m))
    even = {(0, 1, 2), (1, 2, 0), (2, 0, 1)}  # the cyclic permutations: the tetrahedral group
    keep = {1: lambda p, m: torch.equal(m, torch.eye(3, dtype=m.dtype)),
            4: lambda p, m: p == (0, 1, 2),
            12: lambda p, m: p in even,
            24: lambda p, m: True}[starts]
    chosen = [m for p, m in mats if keep(p, m)]
    chosen.sort(key=lambda m: -float(torch.trace(m)))  # the identity (trace 3) first
    return torch.stack(chosen).to(dtype=dtype, device=device)


def fit_error(moved, model, truncation=0.02):
    """How far a moved scan lies from the model: ``(B,)`` metres.

    The mean over the scan's points of the distance to the nearest model point, each capped at
    ``truncation`` (metres), so that occluders and background in the scan count once and do not
    swamp the rest. One-sided, from scan to model: the scan is partial, the model complete.
    Distances come from ``torch.cdist``'s matrix-product form: exact to about a micrometre.

    Args:
        moved: ``(B, N, 3)`` the scan in model coordinates (metres).
        model: ``(B, M, 3)`` the model cloud (metres).
        truncation: the cap, metres (> 0).
    """
    if not truncation > 0:
        raise ValueError(f"'truncation' must be > 0 metres, got {truncation}")
    return torch.cdist(moved, model).amin(dim=-1).clamp(max=truncation).mean(dim=-1)


def local_turns(H, source, degrees):
    """``(B, 6, 4, 4)``: each pose of ``H (B, 4, 4)`` turned by ``+degrees`` and ``-degrees`` about
    the model frame's x, y and z axes through the centroid of the scan it moves.

    The second search of :class:`~minireg.inference.Registrar` (``refine_turns_deg``): ICP stops
    in the nearest minimum of its objective, and on a box-like object (LM-O's holepuncher) that
    is often 5-15 degrees from the true one, which fits a little better. Turning about the moved
    scan's centroid keeps the scan where it lies on the model, so ICP from each turned pose
    explores the neighbouring minima only.

    Args:
        H: ``(B, 4, 4)`` ``T_model_from_source``.
        source: ``(B, N, 3)`` the scans, metres.
        degrees: the turn, in degrees.
    """
    R = so3_exp(torch.cat([torch.eye(3), -torch.eye(3)]).to(H) * math.radians(degrees))  # (6, 3, 3)
    c = transform_points(H, source.to(H)).mean(1)  # (B, 3): the moved scan's centroid
    turn = torch.eye(4, dtype=H.dtype, device=H.device).repeat(H.shape[0], 6, 1, 1)
    turn[..., :3, :3] = R
    turn[..., :3, 3] = c[:, None] - torch.einsum("kij,bj->bki", R, c)  # x -> R (x - c) + c
    return turn @ H[:, None]
