"""RPM-Net (Yew & Lee, CVPR 2020), compact, as a surrogate ``f_theta(X_t, M)`` (paper Eq. 12).

Each inner iteration: hybrid features of the (moved) source and of the model -> affinities
``-beta (|f_x_i - f_m_j|^2 - alpha)`` -> Sinkhorn normalisation with a slack row and column (points
without a partner send their mass there) -> weighted Procrustes from the match weights. ``beta``
(inverse temperature) and ``alpha`` (outlier threshold) are predicted from both clouds by a small
PointNet at every iteration, which anneals the matching as the clouds come together.

Features (early fusion): per neighbour ``(x_i, x_j - x_i, PPF_ij)``, a shared MLP, max pooling over
the neighbourhood, another MLP, L2-normalised. Normals are estimated here by PCA. For poses far
from the identity, ``features="hist+xyz"`` adds each point's fixed PPF histograms
(:func:`~minireg.nets.common.ppf_histograms`, as DCP's ``hist`` inputs) after the pooling: an invariant descriptor that recognises a part at any rotation, beside the
coordinates that let later iterations and reverse steps refine.

Attention (``context_heads > 0``, not in RPM-Net): DCP's Transformer block between the features
and the matching, so that each feature attends to both clouds, as in DCP-v2 (the TUD-L
Diff-RPMNet uses it; why is in ``docs/training-log.md``).

The source moves rigidly between iterations, so its neighbourhoods and point-pair features never
change and the offsets and normals simply rotate; they are computed once per call. Earlier
iterations run without gradients (RPM-Net detaches the transform between iterations, and the
returned transform is the last one), which halves training memory.

Differences from the reference code: normals by PCA instead of given ones; ``LayerNorm`` (after
pooling) instead of ``GroupNorm``, and no normalisation per neighbourhood edge; Sinkhorn on scaling
vectors with its own backward (same result as the padded log-domain loop, see ``sinkhorn_match``);
only the last iteration's transform is returned (RPM-Net's loss also weighs earlier iterations).
"""

import dataclasses
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from minireg.geometry import weighted_procrustes
from minireg.lie import transform_points
from minireg.nets.attention import Transformer
from minireg.nets.base import ModelCache, SourceGraph, Surrogate, int_list, optional, set_json_types
from minireg.nets.common import (
    HIST_BINS,
    check_cloud,
    check_model_radius,
    check_pair,
    estimate_normals,
    gather,
    knn,
    mlp,
    object_scale,
    point_pair_features,
    ppf_histograms,
)
from minireg.nets.sinkhorn import sinkhorn_match

FEATURES = ("ppf+xyz", "hist+xyz")


@dataclass(frozen=True)
class RPMNetModelCache(ModelCache):
    """``features (B, M, F)`` (unit, or before the attention block with ``context_heads``), the
    annealing net's pooled model half ``pool (B, C)`` and, with attention, the model's encoder
    ``memory`` and decoder ``self_attended`` stage ``(B, M, F)`` (as :class:`DCPModelCache`)."""

    features: torch.Tensor
    pool: torch.Tensor
    memory: torch.Tensor | None = None
    self_attended: torch.Tensor | None = None
    #: ``(B, 1, 1)``: the factor (1/metres) of the pair's coordinates (see ``model_radius``)
    scale: torch.Tensor | None = None


@dataclass(frozen=True)
class RPMNetSourceGraph(SourceGraph):
    """kNN ``idx (B, N, k)``, ``ppf (B, N, k, 4)``, the mask ``far (B, N, k, 1)`` of neighbours
    beyond the radius and, for ``"hist+xyz"``, the PPF histograms ``hist (B, N, 64)`` (see
    :meth:`RPMNet._geometry`)."""

    ppf: torch.Tensor
    far: torch.Tensor
    hist: torch.Tensor | None = None
class PPFFeatures(nn.Module):
    """Early-fusion features: MLP over ``(xyz, offset, PPF)`` (10 channels), max over ``k``, MLP.

    With ``hist_dim > 0`` a per-point descriptor ``(B, N, hist_dim)`` joins the pooled features.
    The output is not normalised: :class:`RPMNet` L2-normalises it, after its optional attention.
    """

    def __init__(self, feat_dim, hist_dim=0):
        super().__init__()
        # per edge, no norm; the last ReLU is applied after the max (same result, max(relu) =
        # relu(max)), saving a pass over the widest per-edge tensor
        self.prepool = mlp([10, feat_dim, feat_dim, 2 * feat_dim],
                           last_act=False, norm=False)
        self.postpool = mlp([2 * feat_dim + hist_dim, 2 * feat_dim, feat_dim, feat_dim],
                            last_act=False)

    def forward(self, xyz, offsets, ppf, hist=None):
        """``xyz (B, N, 3)``, ``offsets (B, N, k, 3)``, ``ppf (B, N, k, 4)``, ``hist (B, N, H)``
        or None -> ``(B, N, F)``."""
        x = torch.cat([xyz.unsqueeze(2).expand_as(offsets), offsets, ppf], dim=-1)
        pooled = F.relu(self.prepool(x).max(dim=2).values)  # (B, N, 2F)
        if hist is not None:
            pooled = torch.cat([pooled, hist], dim=-1)
        return self.postpool(pooled)


class AnnealingNet(nn.Module):
    """PointNet over source and model points (flag channel 0/1) -> ``beta > 0``, ``alpha > 0``.

    Per-point features are max-pooled over both clouds; since the per-point MLP has no
    cross-point normalisation, the pool splits as ``max(pool(source), pool(model))`` and the
    model's half is cached.
    """

    def __init__(self, channels):
        super().__init__()
        self.point_mlp = mlp([4, *channels])
        self.head = nn.Sequential(nn.Linear(channels[-1], channels[-1] // 2), nn.ReLU(),
                                  nn.Linear(channels[-1] // 2, 2))

    def pool(self, points, flag):
        """``points (B, N, 3)`` scaled, ``flag`` 0 (source) or 1 (model) -> ``(B, C)``."""
        marker = points.new_full((*points.shape[:2], 1), float(flag))
        return self.point_mlp(torch.cat([points, marker], dim=-1)).amax(dim=1)

    def forward(self, source_pool, model_pool):
        """Pooled ``(B, C)`` features -> ``beta (B,)``, ``alpha (B,)``."""
        raw = self.head(torch.maximum(source_pool, model_pool))
        beta, alpha = F.softplus(raw).unbind(-1)
        return beta, alpha


@dataclass(frozen=True)
class RPMNetConfig:
    """The settings of an :class:`RPMNet` (its ``config()``, stored with its weights).

    Args:
        k: neighbours per point (features and PCA normals); paper: 64 within the radius.
        radius: neighbourhood radius in metres (``None``: plain kNN); farther neighbours are dropped.
        feat_dim: feature size ``F`` (paper: 96); the MLPs are ``10-F-F-2F | max | 2F-2F-F-F``.
        annealing_channels: per-point widths of the annealing PointNet (paper: 64, 64, 64, 128,
            1024); its head is ``C - C/2 - 2`` (paper: ``1024-512-256-2``).
        sinkhorn_iters: Sinkhorn rounds per inner iteration (paper: 5).
        num_iter_train: inner iterations in training mode (paper: 2).
        num_iter_eval: inner iterations in eval mode (paper: 5).
        num_iter_reverse: inner iterations per call inside a reverse process of several steps
            (``None``: ``num_iter_train``); see :meth:`reverse_kwargs`.
        coord_scale: factor (1/metres) applied to coordinates before the feature networks.
        features: ``"ppf+xyz"`` (RPM-Net's early fusion) or ``"hist+xyz"`` (unsigned PPF with
            coordinates, plus fixed PPF histograms over the ``k`` nearest neighbours, whatever
            the radius). A PPF-only mode was tried and dropped: its reverse steps ended where one
            call ends (``docs/training-log.md``).
        context_heads: 0 (RPM-Net's local features) or the heads of one attention block, DCP's
            Transformer of width ``F``, between the features and the matching: every point's
            feature then sees the whole of its own cloud and of the other (not in RPM-Net; see
            the module docstring).
        model_radius: ``None``, or metres: scale each pair's coordinates, offsets and PPF
            distances by ``coord_scale * model_radius / rms_radius(M)`` instead of ``coord_scale``
            (as :class:`~minireg.nets.dcp.DCP`'s); ``radius`` stays in metres.
    """

    k: int = 16
    radius: float | None = 0.03
    feat_dim: int = 32
    annealing_channels: list = (32, 64, 128)
    sinkhorn_iters: int = 5
    num_iter_train: int = 2
    num_iter_eval: int = 5
    coord_scale: float = 10.0
    features: str = "ppf+xyz"
    context_heads: int = 0
    num_iter_reverse: int | None = None
    model_radius: float | None = None

    def __post_init__(self):
        if self.features not in FEATURES:
            raise ValueError(f"'features' must be one of {FEATURES}, got {self.features!r}")
        if self.num_iter_reverse is not None and int(self.num_iter_reverse) < 1:
            raise ValueError(f"'num_iter_reverse' must be None or >= 1, got {self.num_iter_reverse}")
        if min(int(self.num_iter_train), int(self.num_iter_eval)) < 1:
            raise ValueError("'num_iter_train' and 'num_iter_eval' must be >= 1")
        heads = int(self.context_heads)
        if heads < 0 or (heads and int(self.feat_dim) % heads):
            raise ValueError(f"'context_heads' must be 0 or a divisor of 'feat_dim' "
                             f"({self.feat_dim}), got {self.context_heads}")
        if int(self.k) < 3:
            raise ValueError(f"'k' must be >= 3 for PCA normals, got {self.k}")
        set_json_types(self, k=int, radius=optional(float), feat_dim=int,
                       annealing_channels=int_list, sinkhorn_iters=int, num_iter_train=int,
                       num_iter_eval=int, coord_scale=float, context_heads=int,
                       num_iter_reverse=optional(int), model_radius=check_model_radius)


class RPMNet(Surrogate):
    """RPM-Net with learned annealing, slack Sinkhorn and weighted SVD, iterated.

    ``RPMNet(**settings)`` takes the fields of :class:`RPMNetConfig` by name (an unknown one is a
    ``TypeError`` naming it); ``RPMNet(**net.config())`` rebuilds a network.
    """

    config_type = RPMNetConfig
    model_cache_type = RPMNetModelCache
    source_graph_type = RPMNetSourceGraph
    returns_matches = True
    weightless_options = ("num_iter_train", "num_iter_eval", "num_iter_reverse", "model_radius")

    def __init__(self, **settings):
        super().__init__()
        self.cfg = cfg = RPMNetConfig(**settings)
        self.model_radius, self.k, self.coord_scale = cfg.model_radius, cfg.k, cfg.coord_scale
        self.hist = cfg.features == "hist+xyz"
        self.unsigned = self.hist  # PCA normals have no sign: the histograms ignore it
        self.features = PPFFeatures(cfg.feat_dim, hist_dim=8 * HIST_BINS if self.hist else 0)
        self.annealing = AnnealingNet(cfg.annealing_channels)
        self.context = Transformer(cfg.feat_dim, cfg.context_heads, 2 * cfg.feat_dim) \
            if cfg.context_heads else None

    def reverse_kwargs(self, steps):
        """Inner iterations per call inside a ``steps``-step reverse process.

        RPM-Net iterates internally (``num_iter_eval`` times at test time). Inside the reverse
        process, whose steps already iterate, it runs ``num_iter_reverse`` per step, by default
        ``num_iter_train``: chosen on minireg-synth's validation render (``bench_ablation.py
        --split val``; results in ``tests/benchmarks/results/``). A checkpoint may store its own,
        chosen on its dataset's val split and set with ``minireg export --net-options`` (the
        TUD-L Diff-RPMNet stores 5: ``choose_tudl_diff_rpmnet_val.md``). A one-step
        registration keeps ``num_iter_eval``.
        """
        if steps <= 1:
            return {}
        return {"num_iter": self.cfg.num_iter_reverse or self.cfg.num_iter_train}

    def _dtype(self):
        return self.features.prepool[0].weight.dtype

    def _geometry(self, points, graph=None):
        """Scaled neighbourhood offsets ``(B, N, k, 3)`` and the cloud's rigid-invariant graph.

        The graph is a dict with the kNN ``idx`` ``(B, N, k)``, the PPF ``(B, N, k, 4)`` and the
        mask ``far`` ``(B, N, k, 1)`` of neighbours beyond ``radius``, which are replaced by the
        point itself (zero offset and PPF: a ball query in kNN order; max pooling ignores the
        duplicates). Given a ``graph`` (of this cloud or a rigidly moved copy) only the offsets
        are computed.
        """
        scaled = points * self.coord_scale
        if graph is not None:
            offsets = gather(scaled, graph.idx) - scaled.unsqueeze(2)
            return offsets.masked_fill(graph.far, 0.0), graph
        idx = knn(scaled, self.k)
        normals = estimate_normals(scaled, idx)
        offsets, ppf = point_pair_features(scaled, normals, idx, unsigned=self.unsigned)
        hist = ppf_histograms(scaled, normals, idx, HIST_BINS, ppf=ppf) if self.hist else None
        if self.cfg.radius is None:
            far = torch.zeros_like(ppf[..., 3:], dtype=torch.bool)
        else:
            far = ppf[..., 3:] > self.cfg.radius * self.coord_scale
            offsets, ppf = offsets.masked_fill(far, 0.0), ppf.masked_fill(far, 0.0)
        return offsets, RPMNetSourceGraph(idx=idx, ppf=ppf, far=far, hist=hist)

    def encode_source(self, source):
        """What a rigid motion of ``source (B, N, 3)`` leaves unchanged, for every ``X_t`` of the
        reverse process (``source_graph=``): the :class:`RPMNetSourceGraph` of :meth:`_geometry`."""
        check_cloud(source, "source", self.k, self._dtype())
        return self._geometry(source)[1]

    def encode_model(self, model):
        """Everything that depends only on the model cloud.

        Runs in the caller's grad mode: in training let :meth:`forward` call it (gradients reach
        the model branch); cache it under ``torch.no_grad()`` for inference.

        Args:
            model: ``(B, M, 3)`` metres.
        Returns:
            a :class:`RPMNetModelCache`.
        """
        check_cloud(model, "model", self.k, self._dtype())
        scale = object_scale(model, self.coord_scale, self.model_radius)
        scaled = model * scale
        offsets, graph = self._resized(*self._geometry(model), scale)
        features = self.features(scaled, offsets, graph.ppf, graph.hist)
        pool = self.annealing.pool(scaled, 1)
        if self.context is None:
            return RPMNetModelCache(model=model, features=F.normalize(features, dim=-1), pool=pool,
                                    scale=scale)
        return RPMNetModelCache(model=model, features=features, pool=pool,
                                memory=self.context.encode(features),
                                self_attended=self.context.decode_self(features), scale=scale)

    def _resized(self, offsets, graph, scale):
        """With ``model_radius``: offsets and PPF distances of :meth:`_geometry` (at
        ``coord_scale``) brought to the pair's ``scale (B, 1, 1)``; else unchanged."""
        if self.model_radius is None:
            return offsets, graph
        ratio = (scale / self.coord_scale).unsqueeze(-1)  # (B, 1, 1, 1)
        ppf = torch.cat([graph.ppf[..., :3], graph.ppf[..., 3:] * ratio], dim=-1)
        return offsets * ratio, dataclasses.replace(graph, ppf=ppf)

    def forward(self, source, model, model_features=None, num_iter=None, source_graph=None,
                return_matches=False):
        """Predict ``H`` with ``transform_points(H, source) ~ model``.

        Args:
            source: ``(B, N, 3)`` metres (the moving cloud ``X_t``).
            model: ``(B, M, 3)`` metres.
            model_features: optional output of :meth:`encode_model` for this ``model``.
            num_iter: inner iterations; default ``num_iter_train`` in training mode, else
                ``num_iter_eval``.
            source_graph: optional output of :meth:`encode_source` for this cloud or a rigidly
                moved copy of it.
            return_matches: also return the last iteration's log soft-correspondences
                ``(B, N, M)``: its affinities ``log_alpha`` normalised over the model points
                (before Sinkhorn and its slack), for a matching loss.
        Returns:
            ``(B, 4, 4)`` rigid transforms, the estimate of the last iteration (each iteration
            solves for the full transform from the original source, i.e. the composition), or
            ``(H, log_matches)``.
        """
        check_pair(source, model, self.k, self._dtype())
        if num_iter is None:
            num_iter = self.cfg.num_iter_train if self.training else self.cfg.num_iter_eval
        if num_iter < 1:
            raise ValueError(f"'num_iter' must be >= 1, got {num_iter}")
        if model_features is None:
            model_features = self.encode_model(model)
        model_features = self.check_model_features(model_features, model)
        if source_graph is not None:
            self.check_source_graph(source_graph, source)
        offsets, graph = self._resized(*self._geometry(source, source_graph),  # once per call
                                       model_features.scale)
        grad = torch.is_grad_enabled()
        H = None
        for it in range(num_iter):
            with torch.set_grad_enabled(grad and it == num_iter - 1):
                H, log_alpha = self._step(source, model, model_features, offsets, graph, H)
        return (H, torch.log_softmax(log_alpha, dim=-1)) if return_matches else H

    def _step(self, source, model, model_features, offsets, graph, H):
        """One match-and-solve iteration from the current estimate ``H`` (``None``: identity):
        the new estimate and the affinities ``log_alpha (B, N, M)`` it matched with."""
        moved, moved_offsets = source, offsets
        if H is not None:
            H = H.detach()
            moved = transform_points(H, source)
            B, N, k, _ = offsets.shape  # offsets rotate with the source, PPF do not
            moved_offsets = (offsets.reshape(B, N * k, 3) @ H[:, :3, :3].transpose(-1, -2)).view(
                B, N, k, 3)
        scaled = moved * model_features.scale
        feats = self.features(scaled, moved_offsets, graph.ppf, graph.hist)  # (B, N, F)
        model_feats = model_features.features
        if self.context is not None:  # DCP-v2's residual update, in both directions
            feats, model_feats = self.context.cross_update(
                feats, model_feats, model_features.memory, model_features.self_attended)
            model_feats = F.normalize(model_feats, dim=-1)
        feats = F.normalize(feats, dim=-1)
        beta, alpha = self.annealing(self.annealing.pool(scaled, 0), model_features.pool)
        # -beta (|f - g|^2 - alpha) = 2 beta f.g - beta (2 - alpha) for unit features
        log_alpha = torch.baddbmm((-beta * (2 - alpha))[:, None, None],
                                  (2 * beta)[:, None, None] * feats,
                                  model_feats.transpose(-1, -2))  # (B, N, M)
        values = torch.cat([model, model.new_ones(*model.shape[:2], 1)], dim=-1)  # (B, M, 4)
        matched = sinkhorn_match(log_alpha, values, self.cfg.sinkhorn_iters)
        weights = matched[..., 3]  # (B, N), match mass not sent to the slack column
        target = matched[..., :3] / (weights.unsqueeze(-1) + 1e-8)  # weighted model points
        return weighted_procrustes(source, target, weights), log_alpha
