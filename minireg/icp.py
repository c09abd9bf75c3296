"""Point-to-plane ICP, batched: a local refinement after a registration (not in the paper).

A learned registration often ends in the right basin but short of its bottom (notebook 09 measures
the near misses; ``tests/benchmarks/bench_refine.py`` on val). ICP pulls such a pose down:

1. move the source by the current pose and match every point to its nearest model point;
2. keep the matches closer than a gate (``max_dist``, metres): the rest are outliers or the
   parts of the scan the model does not explain;
3. solve for the small motion ``(omega, v)`` that moves each kept point onto the tangent plane of
   its match. With the model normal ``n`` at the match ``q`` and the moved point ``p``, the
   residual ``n . (p - q)`` changes to first order by ``(p x n) . omega + n . v``: one linear
   least-squares problem in six unknowns per pair (Chen and Medioni's point-to-plane objective);
4. apply it, ``H <- [Exp(omega), v] H``, and repeat until the step is below ``tol`` or
   ``iters`` steps are done, each pair on its own (a pair that has converged costs nothing more).

The same objective and gate as the "+ ICP" rows of :mod:`minireg.baselines`, which run Open3D one
pair at a time; here the solve runs for a whole batch in torch, without Open3D, so
:class:`~minireg.inference.Registrar` can refine its own output (``refine_iters``). The nearest
neighbours come from one k-d tree per distinct model cloud (scipy's ``cKDTree``: 0.36 ms per step
for 512 scan and 1024 model points here, where a dense float32 distance matrix took 1.3 ms and
``torch.cdist`` in float64 2.4 ms); the copies of one model that a registrar's starts bring share
a tree and one query call. What differs from Open3D: the model normals come from the ``k`` nearest
model points (Open3D: a 1.5 cm radius, at most 30 points) and nothing is voxel down-sampled. A
pair with fewer than six matches keeps its pose.
"""

import numpy as np
import torch
from scipy.spatial import cKDTree

from .geometry import check_cloud_pair
from .lie import so3_exp, transform_points
from .nets.common import estimate_normals, gather

#: Model points per normal (PCA of the neighbourhood).
NORMAL_NEIGHBOURS = 16


def model_normals(model, k=NORMAL_NEIGHBOURS, trees=None):
    """``(B, M, 3)`` unit normals of ``model (B, M, 3)`` by PCA of each point's ``k`` nearest
    model points (the sign does not matter to point-to-plane ICP)."""
    idx = (trees or _Trees(model)).knn(min(k, model.shape[1]))
    return estimate_normals(model, idx.to(model.device))


class _Trees:
    """One k-d tree (scipy's ``cKDTree``) per distinct model cloud of a batch ``(B, M, 3)``:
    nearest neighbours in ``O(log M)`` per query, where a dense ``(N, M)`` distance matrix costs
    ``N M``. Equal clouds next to each other (the copies of one model that several starts or
    turns of a pair bring) share one tree, and their queries go to it in one call."""

    def __init__(self, model):
        self.points = model.detach().cpu().double().numpy()
        self.owner, self.trees = [], []  # owner[b]: the tree of cloud b
        for b, cloud in enumerate(self.points):
            if b and np.array_equal(cloud, self.points[b - 1]):
                self.owner.append(self.owner[-1])
            else:
                self.trees.append(cKDTree(cloud))
                self.owner.append(len(self.trees) - 1)
        self.owner = np.array(self.owner)

    def _query(self, points, owner, **kwargs):
        """``(distance, index)`` arrays ``(B', N, ...)`` of ``points (B', N, 3)`` (numpy), row
        ``r`` queried in tree ``owner[r]``, a tree's rows in one call."""
        B, N = points.shape[:2]
        dist, idx = None, None
        for t in np.unique(owner):
            tree, rows = self.trees[t], np.flatnonzero(owner == t)
            d, i = tree.query(points[rows].reshape(len(rows) * N, 3), **kwargs)
            if dist is None:
                dist = np.empty((B, N) + d.shape[1:], dtype=d.dtype)
                idx = np.empty((B, N) + i.shape[1:], dtype=np.int64)
            dist[rows], idx[rows] = d.reshape((len(rows), N) + d.shape[1:]), \
                i.reshape((len(rows), N) + i.shape[1:])
        return dist, idx

    def knn(self, k):
        """``(B, M, k)`` int64: each model point's ``k`` nearest model points, itself first."""
        return torch.from_numpy(self._query(self.points, self.owner, k=k)[1])

    def nearest(self, points, max_dist, rows=None):
        """Distance ``(B', N)`` (``inf`` beyond ``max_dist``) and index ``(B', N)`` of the nearest
        model point of each of ``points (B', N, 3)``: the points of clouds ``rows`` (``(B',)``
        int64; default: all ``B``)."""
        owner = self.owner if rows is None else self.owner[rows.cpu().numpy()]
        dist, idx = self._query(points.detach().cpu().double().numpy(), owner,
                                distance_upper_bound=max_dist)
        return torch.from_numpy(dist), \
            torch.from_numpy(idx).clamp(max=self.points.shape[1] - 1)  # a miss (index M) is not kept


def icp(source, model, H, iters=30, max_dist=0.1, normals=None, tol=1e-6):
    """Refine ``H`` by point-to-plane ICP (the module docstring).

    Args:
        source: ``(B, N, 3)`` scan, metres.
        model: ``(B, M, 3)`` model cloud, metres.
        H: ``(B, 4, 4)`` initial ``T_model_from_source``.
        iters: at most this many Gauss-Newton steps (an integer >= 0).
        max_dist: match gate in metres (> 0): a moved point farther from its nearest model
            point is left out of the step.
        normals: ``(B, M, 3)`` model normals; default :func:`model_normals`.
        tol: a pair stops once its step (``|omega|`` in radians plus ``|v|`` in metres) is below
            it, and is left out of the later steps (it would move by less than ``tol`` each).
    Returns:
        ``(B, 4, 4)`` refined poses in ``H``'s dtype; the solve runs in float64.
    """
    check_cloud_pair(source, model, "icp")
    if H.shape != (source.shape[0], 4, 4):
        raise ValueError(f"icp: 'H' must be ({source.shape[0]}, 4, 4) for {source.shape[0]} "
                         f"pairs, got {tuple(H.shape)}")
    if not max_dist > 0:
        raise ValueError(f"icp: 'max_dist' must be a distance in metres > 0, got {max_dist!r}")
    src, mdl = source.double(), model.double()
    trees = _Trees(model)
    n_model = (model_normals(mdl, trees=trees) if normals is None else normals).double()
    out = H.double().clone()
    rows = torch.arange(out.shape[0], device=out.device)  # (B',) the pairs still moving
    src_r, mdl_r, n_r = src, mdl, n_model  # their clouds, cut down only when a pair stops
    for _ in range(int(iters)):
        moved = transform_points(out[rows], src_r)  # (B', N, 3)
        dist, nearest = trees.nearest(moved, max_dist, rows)  # (B', N) each, on the CPU
        dist, nearest = dist.to(moved.device), nearest.to(moved.device)
        q = gather(mdl_r, nearest[..., None])[:, :, 0]  # (B', N, 3) the matched model points
        n = gather(n_r, nearest[..., None])[:, :, 0]  # (B', N, 3) their normals
        keep = (dist < max_dist).double()  # (B', N)
        residual = ((moved - q) * n).sum(-1)  # (B', N) signed point-to-plane distance
        J = torch.cat([torch.linalg.cross(moved, n), n], dim=-1)  # (B', N, 6): d residual / (w, v)
        Jw = J * keep[..., None]
        b = -(Jw * residual[..., None]).sum(1)  # (B, 6)
        A = Jw.transpose(1, 2) @ J  # (B, 6, 6), damped a little: a flat patch leaves a direction
        eye = torch.eye(6, dtype=A.dtype)  # free; a pair with too few matches solves I x = 0
        matched = keep.sum(1) >= 6  # (B,)
        A = torch.where(matched[:, None, None], A + 1e-9 * A.diagonal(dim1=1, dim2=2).sum(-1)
                        [:, None, None] * eye, eye)
        step = torch.linalg.solve(A, torch.where(matched[:, None], b, 0.0))  # (B, 6): (omega, v)
        delta = torch.eye(4, dtype=out.dtype).repeat(len(rows), 1, 1)
        delta[:, :3, :3] = so3_exp(step[:, :3])
        delta[:, :3, 3] = step[:, 3:]
        out[rows] = delta @ out[rows]
        moving = step[:, :3].norm(dim=1) + step[:, 3:].norm(dim=1) >= tol  # (B',) the others stop
        if not moving.any():
            break
        if not moving.all():
            rows, src_r, mdl_r, n_r = rows[moving], src_r[moving], mdl_r[moving], n_r[moving]
    return out.to(H.dtype)
