"""Deep Closest Point (Wang & Solomon, ICCV 2019), compact, as a surrogate ``f_theta(X_t, M)``.

Pipeline: DGCNN point features on a kNN graph -> one Transformer
encoder-decoder block that lets each cloud's features attend to the other's -> soft
correspondences ``softmax_j(phi_x_i . phi_m_j / sqrt(d))`` -> weighted Procrustes (SVD head).
In the diffusion paper this network is the surrogate of Eq. 12, trained with the L1 loss of Eq. 13.
Attention costs grow as ``N^2 + M^2 + N M`` per head, so the compact defaults use few heads and a
small ``emb_dims``.

Input features (``features``): ``"xyz"`` the coordinates (DCP's own, what the minireg-synth
checkpoints use); ``"hist"`` fixed FPFH-like histograms of each point's unsigned point-pair
features (angles between PCA normals and offsets, and distances: what a rigid motion leaves
unchanged; :func:`~minireg.nets.common.ppf_histograms`), so the whole network is
rotation-invariant and a part turned by 150 degrees looks the same (notebook 05 shows what that
does to the reverse process); ``"hist+xyz"`` both, so the network can also use where the points
are once the reverse process has brought the source near the model (the TUD-L and LM-O DCPs).
A learned PPF embedding in place of the histograms was tried and dropped
(``docs/training-log.md``).

Differences from the reference code, all deliberate: ``LayerNorm`` instead of ``BatchNorm`` (no
train/eval gap, any batch size), the kNN graph is built on coordinates once per cloud (DGCNN's
feature-space graph is available with ``dynamic_graph=True``), and the edge function is linear
before the max (``max_j Theta (x_j - x_i) + Phi x_i``), which is DGCNN's EdgeConv with its
normalisation and activation applied after the pooling.
"""

import itertools
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from minireg.geometry import weighted_procrustes
from minireg.nets.attention import Transformer
from minireg.nets.base import ModelCache, SourceGraph, Surrogate, int_list, set_json_types
from minireg.nets.common import (
    HIST_BINS,
    check_cloud,
    check_model_radius,
    check_pair,
    estimate_normals,
    knn,
    mlp,
    neighbour_max,
    object_scale,
    ppf_histograms,
)

FEATURES = ("xyz", "hist", "hist+xyz")


@dataclass(frozen=True)
class DCPModelCache(ModelCache):
    """``features``, encoder ``memory`` and the decoder's ``self_attended`` stage, ``(B, M, d)``;
    ``scale (B, 1, 1)`` the factor (1/metres) both clouds of a pair are multiplied by."""

    features: torch.Tensor
    memory: torch.Tensor
    self_attended: torch.Tensor
    scale: torch.Tensor


@dataclass(frozen=True)
class DCPSourceGraph(SourceGraph):
    """The coordinate kNN graph ``idx (B, N, k)`` and, for histogram inputs, the histograms
    ``hist (B, N, 64)``."""

    hist: torch.Tensor | None = None


class EdgeConv(nn.Module):
    """``h_i = LeakyReLU(LayerNorm(max_j Theta (x_j - x_i) + Phi x_i))`` over a kNN graph."""

    def __init__(self, c_in, c_out):
        super().__init__()
        self.theta = nn.Linear(c_in, c_out, bias=False)
        self.phi = nn.Linear(c_in, c_out)
        self.norm = nn.LayerNorm(c_out)

    def forward(self, x, idx):
        """``x (B, N, C_in)``, ``idx (B, N, k)`` -> ``(B, N, C_out)``."""
        t = self.theta(x)  # Theta is linear: Theta (x_j - x_i) = Theta x_j - Theta x_i
        h = neighbour_max(t, idx) - t + self.phi(x)
        return F.leaky_relu(self.norm(h), 0.2)


class DGCNN(nn.Module):
    """Stacked EdgeConvs whose outputs are concatenated and projected to ``emb_dims`` per point.

    Inputs per point: the scaled coordinates (``"xyz"``), the PPF histograms (``"hist"``), or
    both concatenated (``"hist+xyz"``).
    """

    def __init__(self, channels, emb_dims, k, dynamic_graph, features="xyz"):
        super().__init__()
        self.hist = "hist" in features
        c_in = (3 if "xyz" in features else 0) + (8 * HIST_BINS if self.hist else 0)
        widths = (c_in, *channels)
        self.convs = nn.ModuleList(EdgeConv(a, b) for a, b in itertools.pairwise(widths))
        self.project = mlp([sum(channels), emb_dims])
        self.k, self.dynamic_graph, self.use_xyz = k, dynamic_graph, "xyz" in features

    def graph(self, points):
        """The rigid-invariant part of ``points (B, N, 3)`` (scaled): kNN ``idx`` and, for
        histogram inputs, the histograms of the unsigned PPF over the same neighbourhoods."""
        idx = knn(points, self.k)
        if self.hist:
            return idx, ppf_histograms(points, estimate_normals(points, idx), idx, HIST_BINS)
        return idx, None

    def forward(self, points, idx=None, hist=None):
        """``points (B, N, 3)`` (scaled coordinates) -> ``(B, N, emb_dims)``.

        ``idx``, ``hist``: from :meth:`graph` if already known (both rigid-invariant).
        """
        if idx is None:
            idx, hist = self.graph(points)
        parts = ([hist] if self.hist else []) + ([points] if self.use_xyz else [])
        h = parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)
        outs = []
        for i, conv in enumerate(self.convs):
            if self.dynamic_graph and i > 0:
                idx = knn(h, self.k)
            h = conv(h, idx)
            outs.append(h)
        return self.project(torch.cat(outs, dim=-1))


@dataclass(frozen=True)
class DCPConfig:
    """The settings of a :class:`DCP` (its ``config()``, stored with its weights).

    Args:
        k: neighbours of the DGCNN graph (paper: 20).
        edge_channels: widths of the EdgeConv layers (paper: 64, 64, 128, 256).
        emb_dims: feature size ``d`` (paper: 512).
        heads: attention heads (paper: 4).
        ff_dims: hidden size of the Transformer's feed-forward layers (paper: 1024).
        coord_scale: factor (1/metres) applied to coordinates before the feature networks, so a
            ~10 cm object has unit-sized inputs; the SVD head works in metres.
        dynamic_graph: rebuild the kNN graph in feature space after the first EdgeConv (DGCNN).
        features: per-point inputs, one of :data:`FEATURES` (see the module docstring).
        model_radius: ``None`` (default), or metres: scale each pair's clouds by
            ``coord_scale * model_radius / rms_radius(M)`` instead of ``coord_scale``, so that every
            object's model looks the same size to the feature networks
            (:func:`~minireg.nets.common.object_scale`).
    """

    k: int = 16
    edge_channels: list = (32, 32, 64, 64)
    emb_dims: int = 48
    heads: int = 2
    ff_dims: int = 96
    coord_scale: float = 10.0
    dynamic_graph: bool = False
    features: str = "xyz"
    model_radius: float | None = None

    def __post_init__(self):
        if self.features not in FEATURES:
            raise ValueError(f"'features' must be one of {FEATURES}, got {self.features!r}")
        if int(self.k) < (1 if self.features == "xyz" else 3):  # histograms need PCA normals
            raise ValueError(f"'k' must be >= 1 (>= 3 for histogram features), got {self.k}")
        if self.emb_dims % self.heads:
            raise ValueError(f"'emb_dims' ({self.emb_dims}) must be divisible by 'heads' "
                             f"({self.heads})")
        set_json_types(self, k=int, edge_channels=int_list, emb_dims=int, heads=int, ff_dims=int,
                       coord_scale=float, dynamic_graph=bool, model_radius=check_model_radius)


class DCP(Surrogate):
    """DCP-v2: DGCNN + Transformer + soft correspondences + SVD head.

    ``DCP(**settings)`` takes the fields of :class:`DCPConfig` by name (an unknown one is a
    ``TypeError`` naming it); ``DCP(**net.config())`` rebuilds a network.
    """

    config_type = DCPConfig
    model_cache_type = DCPModelCache
    source_graph_type = DCPSourceGraph
    returns_matches = True
    weightless_options = ("model_radius",)

    def __init__(self, **settings):
        super().__init__()
        self.cfg = cfg = DCPConfig(**settings)
        self.model_radius, self.k, self.coord_scale = cfg.model_radius, cfg.k, cfg.coord_scale
        self.dgcnn = DGCNN(cfg.edge_channels, cfg.emb_dims, cfg.k, cfg.dynamic_graph, cfg.features)
        self.transformer = Transformer(cfg.emb_dims, cfg.heads, cfg.ff_dims)

    def _dtype(self):
        return self.dgcnn.project[0].weight.dtype

    def encode_model(self, model):
        """Everything that depends only on the model cloud.

        Runs in the caller's grad mode: in training let :meth:`forward` call it (gradients reach
        the model branch); cache it under ``torch.no_grad()`` for inference.

        Args:
            model: ``(B, M, 3)`` metres.
        Returns:
            a :class:`DCPModelCache`.
        """
        check_cloud(model, "model", self.k, self._dtype())
        scale = object_scale(model, self.coord_scale, self.model_radius)
        features = self.dgcnn(model * scale)
        return DCPModelCache(model=model, features=features,
                             memory=self.transformer.encode(features),
                             self_attended=self.transformer.decode_self(features), scale=scale)

    def encode_source(self, source):
        """``source (B, N, 3)`` -> its :class:`DCPSourceGraph` (kNN graph, and PPF for PPF inputs),
        for every rigidly moved ``X_t`` of the reverse process (``source_graph=``)."""
        check_cloud(source, "source", self.k, self._dtype())
        idx, hist = self.dgcnn.graph(source * self.coord_scale)  # kNN, normals, histograms: any scale
        return DCPSourceGraph(idx=idx, hist=hist)

    def forward(self, source, model, model_features=None, source_graph=None, return_matches=False):
        """Predict ``H`` with ``transform_points(H, source) ~ model``.

        Args:
            source: ``(B, N, 3)`` metres (the moving cloud ``X_t``).
            model: ``(B, M, 3)`` metres.
            model_features: optional output of :meth:`encode_model` for this ``model``.
            source_graph: optional output of :meth:`encode_source` for this cloud or a rigidly
                moved copy of it.
            return_matches: also return the log soft-correspondences ``(B, N, M)`` (each source
                point's log-probabilities over the model points), for a matching loss.
        Returns:
            ``(B, 4, 4)`` rigid transforms (float, device of the inputs), or ``(H, log_matches)``.
        """
        check_pair(source, model, self.k, self._dtype())
        if model_features is None:
            model_features = self.encode_model(model)
        cache = self.check_model_features(model_features, model)
        idx = hist = None
        if source_graph is not None:
            graph = self.check_source_graph(source_graph, source)
            idx, hist = graph.idx, graph.hist
        tf = self.transformer
        src = self.dgcnn(source * cache.scale, idx, hist)  # (B, N, d)
        # DCP-v2 residual update: phi_x = F_x + phi(F_x | F_m), phi_m = F_m + phi(F_m | F_x)
        src_emb, mod_emb = tf.cross_update(src, cache.features, cache.memory, cache.self_attended)
        # (B, N, M); the 1/sqrt(d) goes on the smaller factor
        logits = (src_emb / math.sqrt(src.shape[-1])) @ mod_emb.transpose(-1, -2)
        if not return_matches:
            return weighted_procrustes(source, torch.softmax(logits, dim=-1) @ model)
        log_scores = torch.log_softmax(logits, dim=-1)
        return weighted_procrustes(source, log_scores.exp() @ model), log_scores
