"""Pieces shared by the surrogate registration networks (DCP, RPMNet).

* input checks that raise ``ValueError`` naming the offending argument, and warn (once per cloud
  name) about clouds too large to be in metres;
* k-nearest-neighbour graphs (``torch.cdist`` + ``topk``) and neighbour gathering;
* PCA normals oriented away from the cloud's centroid, and point-pair features (PPF);
* a channel-last MLP block (``Linear -> LayerNorm -> ReLU``).

The weighted Procrustes solve both networks end with lives in :mod:`minireg.geometry`: import it
from there.

Shapes: ``B`` batch, ``N``/``M`` points, ``k`` neighbours, ``C`` channels; points in metres.
"""

import itertools
import math
import warnings
from collections.abc import Sequence

import torch
from torch import nn

from minireg.geometry import (
    check_cloud_pair,
    check_cloud_shape,
)

#: A cloud spanning more than this many metres (largest ``max - min`` over the axes) is probably
#: in millimetres: :func:`check_cloud` warns, once per process for each cloud name.
MAX_EXTENT_M = 5.0
_warned_extent = set()  # cloud names already warned about


def check_cloud(points, name, min_points=1, dtype=None):
    """Validate a batched point cloud ``(B, N, 3)``; raises ``ValueError`` naming ``name``.

    A cloud wider than :data:`MAX_EXTENT_M` (probably millimetres) gets a ``UserWarning`` naming
    ``name``, once per process for each name. The finite check and the extent share one
    ``aminmax`` pass.

    Args:
        points: the tensor to check, metres.
        name: argument name used in the error messages.
        min_points: smallest allowed ``N`` (e.g. the neighbourhood size ``k``).
        dtype: required dtype (the network's parameter dtype), or ``None`` for any float.
    Returns:
        ``points`` unchanged.
    """
    return _check_values(check_cloud_shape(points, name), name, min_points, dtype)


def _check_values(points, name, min_points, dtype):
    """:func:`check_cloud` past the shape check: dtype, point count, finite, extent."""
    if dtype is not None and points.dtype != dtype:
        raise ValueError(f"'{name}' has dtype {points.dtype}, but the network uses {dtype}")
    if points.shape[1] < min_points:
        raise ValueError(f"'{name}' has {points.shape[1]} points, fewer than the {min_points} "
                         "neighbours the network needs")
    lo, hi = torch.aminmax(points.detach(), dim=1)  # (B, 3) each; NaN and inf propagate
    extent = float((hi - lo).amax())
    # a non-finite extent from finite coordinates is a span that overflows: warned about below
    if not math.isfinite(extent) and not torch.isfinite(points).all():
        raise ValueError(f"'{name}' contains NaN or infinite coordinates")
    if extent > MAX_EXTENT_M and name not in _warned_extent:
        _warned_extent.add(name)
        warnings.warn(f"'{name}' spans {extent:.4g} (its largest max - min over the axes), more "
                      f"than {MAX_EXTENT_M:g} m: minireg expects metres; is '{name}' in "
                      "millimetres?", stacklevel=4)
    return points


def check_pair(source, model, k, dtype=None):
    """Validate a (source, model) pair of ``(B, N, 3)`` and ``(B, M, 3)`` clouds with ``k``-NN.

    The model's values (dtype, count, finite, extent) are left to the network's ``encode_model``,
    which checks them once per cache: every forward call either encodes the model or is handed a
    cache whose cloud must equal it, so the reverse loop does not re-scan the model each step.
    """
    check_cloud_pair(source, model)
    _check_values(source, "source", k, dtype)


def knn(points, k):
    """Indices of the ``k`` nearest neighbours of every point, itself included.

    Squared distances ``|x|^2 + |y|^2 - 2 x.y`` from one batched product (no square root: only the
    order matters), then ``topk``.

    Args:
        points: ``(B, N, C)`` points or features.
        k: neighbours per point, ``k <= N``.
    Returns:
        ``(B, N, k)`` int64 indices into ``N``, nearest first.
    """
    if k > points.shape[-2]:
        raise ValueError(f"knn: k = {k} neighbours asked of {points.shape[-2]} points; give the "
                         f"network a smaller 'k' or the pairs more points")
    sq = (points * points).sum(-1)  # (B, N)
    dist2 = torch.baddbmm(sq.unsqueeze(-1) + sq.unsqueeze(-2), points, points.transpose(-1, -2),
                          alpha=-2.0)  # (B, N, N)
    return dist2.topk(k, dim=-1, largest=False, sorted=True)[1]


def gather(values, idx):
    """``values[b, idx[b, i, j]]``: ``(B, N, C)`` and ``(B, Q, k)`` -> ``(B, Q, k, C)``."""
    B, N, C = values.shape
    offset = torch.arange(B, device=idx.device).view(B, 1, 1) * N
    flat = values.reshape(B * N, C).index_select(0, (idx + offset).reshape(-1))
    return flat.view(*idx.shape, C)


#: Above this many gathered entries (``B Q k C``, 8 MB of float32) the inference path of
#: :func:`neighbour_max` keeps a running max over the ``k`` neighbours instead of materialising them
#: (faster for large batches; slower for small ones, where the ``k`` extra calls dominate;
#: timings: ``tests/benchmarks/results/bench_nets.json``).
_GATHER_LIMIT = 1 << 21


def _running_max(values, idx):
    """``gather(values, idx).amax(2)`` one neighbour column at a time, in two ``(B Q, C)`` buffers."""
    B, N, C = values.shape
    flat = values.reshape(B * N, C)
    rows = (idx + torch.arange(B, device=idx.device).view(B, 1, 1) * N).reshape(-1, idx.shape[-1])
    rows = rows.t().contiguous()  # (k, B Q): one contiguous index list per neighbour rank
    out, buf = flat.index_select(0, rows[0]), flat.new_empty(rows.shape[1], C)
    for column in rows[1:]:
        torch.maximum(out, torch.index_select(flat, 0, column, out=buf), out=out)
    return out.view(*idx.shape[:2], C)


def neighbour_max(values, idx):
    """Channel-wise max over neighbourhoods, ``max_j values[b, idx[b, i, j], c]``.

    Without autograd (inference) this is ``gather(values, idx).amax(2)``, or for large inputs
    a running max over the neighbours (``_GATHER_LIMIT``). With autograd the
    ``(B, Q, k, C)`` tensor exists only inside ``no_grad`` to find the arg-max; the differentiable
    part gathers ``(B, Q, C)`` entries, so the backward pass is a small scatter instead of a pass
    over all edges. The gradient goes to one arg-max neighbour (``amax`` would split it between
    ties). ``amax`` is faster than ``max(...).indices`` on CPU, hence the two paths.

    Args:
        values: ``(B, N, C)``.
        idx: ``(B, Q, k)`` indices into ``N``.
    Returns:
        ``(B, Q, C)``.
    """
    if not (torch.is_grad_enabled() and values.requires_grad):
        if idx.numel() * values.shape[-1] >= _GATHER_LIMIT:
            return _running_max(values, idx)
        return gather(values, idx).amax(dim=2)
    with torch.no_grad():
        # ``max(...).indices``: ``argmax`` over a non-last dim is slower on CPU
        best = idx.gather(2, gather(values, idx).max(dim=2).indices)  # (B, Q, C) indices into N
    return values.gather(1, best)


@torch.no_grad()
def estimate_normals(points, idx):
    """Unit normals by PCA of each neighbourhood, oriented so that ``n . (p - mean) >= 0``.

    The normal is the eigenvector of the neighbourhood covariance with the smallest eigenvalue.
    Orienting it away from the cloud's centroid makes the map rotation-equivariant: rotating the
    cloud rotates the normals. Computed without gradients (normals are treated as data).

    Args:
        points: ``(B, N, 3)``.
        idx: ``(B, N, k)`` neighbourhoods from :func:`knn` (``k >= 3``).
    Returns:
        ``(B, N, 3)`` unit normals.
    """
    nbrs = gather(points, idx)  # (B, N, k, 3)
    centred = nbrs - nbrs.mean(dim=2, keepdim=True)
    cov = centred.transpose(-1, -2) @ centred  # (B, N, 3, 3)
    normals = torch.linalg.eigh(cov)[1][..., 0]  # eigenvalues ascending
    outward = ((points - points.mean(dim=1, keepdim=True)) * normals).sum(-1, keepdim=True)
    return torch.where(outward < 0, -normals, normals)


def _angle(a, b):
    """Unsigned angle between ``(..., 3)`` vectors, ``atan2(|a x b|, a . b)``; 0 for zero vectors."""
    return torch.atan2(torch.linalg.cross(a, b).norm(dim=-1), (a * b).sum(-1))


@torch.no_grad()
def point_pair_features(points, normals, idx, unsigned=False):
    """Offsets and point-pair features of every neighbourhood (RPMNet's early-fusion inputs).

    For a point ``p`` with normal ``n`` and neighbour ``q`` with normal ``n_q``, ``d = q - p``:
    ``PPF = (angle(n, d), angle(n_q, d), angle(n, n_q), |d|)``. The angles are invariant to rigid
    motions of the cloud; the offsets ``d`` rotate with it. Computed without gradients.

    Args:
        points: ``(B, N, 3)``.
        normals: ``(B, N, 3)`` unit normals.
        idx: ``(B, N, k)`` neighbourhoods.
        unsigned: fold each angle onto ``[0, pi/2]`` (``min(a, pi - a)``), so that flipping any
            normal changes nothing: a partial scan and a complete model orient their PCA normals
            differently where the surface is concave.
    Returns:
        offsets ``(B, N, k, 3)`` (units of ``points``) and PPF ``(B, N, k, 4)`` (radians, units).
    """
    offsets = gather(points, idx) - points.unsqueeze(2)
    n_p = normals.unsqueeze(2).expand_as(offsets)
    n_q = gather(normals, idx)
    angles = torch.stack([_angle(n_p, offsets), _angle(n_q, offsets), _angle(n_p, n_q)], dim=-1)
    if unsigned:
        angles = torch.minimum(angles, math.pi - angles)
    return offsets, torch.cat([angles, offsets.norm(dim=-1, keepdim=True)], dim=-1)


HIST_BINS = 8  # per PPF channel: 2 x 4 x 8 = 64 histogram channels per point


@torch.no_grad()
def ppf_histograms(points, normals, idx, bins=8, ppf=None):
    """Histograms of a neighbourhood's unsigned PPF: a fixed (not learned) invariant descriptor.

    Per point, each of the 4 unsigned PPF channels over its ``k`` neighbours (angles over
    ``[0, pi/2]``, distances over ``[0, the neighbourhood's largest]``) is binned into ``bins``
    bins with linear weights, and normalised by ``k``; then, as in FPFH (Rusu et al., 2009), each
    point's histogram is averaged with its neighbours' and both are kept. A rigid motion and the
    signs of the normals leave it unchanged; the distance bins adapt to the sampling density.

    Args:
        points: ``(B, N, 3)``.
        normals: ``(B, N, 3)`` unit normals.
        idx: ``(B, N, k)`` neighbourhoods.
        ppf: the unsigned PPF ``(B, N, k, 4)`` of these, if the caller has them already.
    Returns:
        ``(B, N, 8 bins)``: the point's own histograms, then their neighbourhood mean.
    """
    if ppf is None:
        ppf = point_pair_features(points, normals, idx, unsigned=True)[1]  # (B, N, k, 4)
    d = ppf[..., 3:]
    scaled = torch.cat([ppf[..., :3] / (math.pi / 2),
                        d / d.amax(dim=2, keepdim=True).clamp(min=1e-12)], dim=-1)
    pos = scaled.clamp(0, 1) * (bins - 1)  # (B, N, k, 4) positions on the bin axis
    lo = pos.floor().clamp(max=bins - 2)
    w = pos - lo
    B, N, k, C = pos.shape
    hist = points.new_zeros(B, N, C, bins)
    lo = lo.long().transpose(2, 3)  # (B, N, 4, k)
    w = w.transpose(2, 3)
    hist.scatter_add_(3, lo, 1 - w).scatter_add_(3, lo + 1, w)
    own = hist.reshape(B, N, C * bins) / k
    return torch.cat([own, gather(own, idx).mean(dim=2)], dim=-1)


def mlp(channels: Sequence[int], last_act=True, norm=True):
    """Channel-last ``Linear -> LayerNorm -> ReLU`` stack over ``channels`` (in, ..., out).

    With ``last_act=False`` the final layer is a plain ``Linear``; ``norm=False`` drops the
    ``LayerNorm`` layers (used per neighbourhood edge, where they would dominate the cost).
    """
    layers = []
    for i, (c_in, c_out) in enumerate(itertools.pairwise(channels)):
        layers.append(nn.Linear(c_in, c_out))
        if last_act or i < len(channels) - 2:
            layers += [nn.LayerNorm(c_out), nn.ReLU()] if norm else [nn.ReLU()]
    return nn.Sequential(*layers)


def check_model_radius(model_radius):
    """``model_radius`` as a float, or ``None``; ``ValueError`` unless ``None`` or > 0 metres."""
    if model_radius is None:
        return None
    if not float(model_radius) > 0:
        raise ValueError(f"'model_radius' must be None or > 0 metres, got {model_radius}")
    return float(model_radius)


def object_scale(model, coord_scale, model_radius=None):
    """``(B, 1, 1)`` factors (1/metres) for the clouds of each pair: ``coord_scale``, or with
    ``model_radius`` (metres) ``coord_scale * model_radius / r`` where ``r`` is the RMS distance of
    ``model (B, M, 3)`` from its centroid. The model alone sets it (the same for every scan of an
    object, whatever is visible); both clouds of a pair share it, so the weighted Procrustes head,
    which works in metres, is unchanged. TUD-L's RMS radii: dragon 0.10 m, frog 0.065, can 0.10.
    """
    ones = model.new_ones(model.shape[0], 1, 1)
    if model_radius is None:
        return ones * coord_scale
    centred = model - model.mean(dim=1, keepdim=True)
    rms = centred.square().sum(-1).mean(-1).sqrt().clamp(min=1e-9)
    return (coord_scale * model_radius / rms).view(-1, 1, 1)
