"""The surrogate contract: what every registration network ``f_theta(X_t, M)`` implements.

A surrogate (paper Eq. 12) maps a moving source ``X_t (B, N, 3)`` and a model ``M (B, M, 3)``
(metres) to ``(B, 4, 4)`` rigid transforms ``H`` with ``transform_points(H, X_t) ~ M``. Two caches
let callers skip work that repeats:

* :meth:`Surrogate.encode_model` -> a :class:`ModelCache`: everything that depends on ``M`` alone.
  The reverse process computes it once per registration; training computes it once per distinct
  object in a batch and :meth:`ModelCache.select` spreads it over the pairs.
* :meth:`Surrogate.encode_source` -> a :class:`SourceGraph`: what a rigid motion of ``X`` leaves
  unchanged (its kNN graph, its point-pair features), valid for every ``X_t = H_t X``.

A new surrogate subclasses :class:`Surrogate`, defines its two cache dataclasses, and is added to
``minireg.nets._SURROGATES`` (one line).
"""

from dataclasses import asdict, dataclass, fields

import torch
from torch import nn


@dataclass(frozen=True)
class _Cache:
    """Tensors with a leading batch dimension; subclasses add their fields."""

    def select(self, index):
        """The cache of the pairs ``index`` (``(B',)`` int64): every tensor field indexed on dim 0."""
        return type(self)(**{f.name: _take(getattr(self, f.name), index) for f in fields(self)})

    def batch_size(self):
        return next(v.shape[0] for f in fields(self) if torch.is_tensor(v := getattr(self, f.name)))


def _take(value, index):
    return value.index_select(0, index) if torch.is_tensor(value) else value


@dataclass(frozen=True)
class ModelCache(_Cache):
    """What a surrogate computes from the model cloud alone; ``model (B, M, 3)`` is that cloud."""

    model: torch.Tensor


@dataclass(frozen=True)
class SourceGraph(_Cache):
    """What a rigid motion of the source leaves unchanged; ``idx (B, N, k)`` its kNN graph."""

    idx: torch.Tensor


def set_json_types(cfg, **converters):
    """Replace each named field of the frozen dataclass ``cfg`` by ``convert(value)``, so that a
    config holds JSON types, as a card stores them (``k=int``, ``channels=int_list``, ...)."""
    for name, convert in converters.items():
        object.__setattr__(cfg, name, convert(getattr(cfg, name)))


def int_list(values):
    return [int(v) for v in values]


def optional(convert):
    """``convert``, passing ``None`` through."""
    return lambda value: None if value is None else convert(value)


class Surrogate(nn.Module):
    """Base class of the registration networks (see the module docstring).

    Subclasses set ``config_type`` / ``model_cache_type`` / ``source_graph_type``, build their
    ``self.cfg`` (a ``config_type``) from the constructor's keyword arguments, and implement
    :meth:`encode_model`, :meth:`encode_source` and :meth:`forward`.
    """

    #: The frozen dataclass of the network's settings: the constructor takes its fields by name,
    #: :meth:`config` returns it as a dict (what a checkpoint stores).
    config_type = None
    model_cache_type = ModelCache
    source_graph_type = SourceGraph
    #: ``forward(..., return_matches=True)`` also returns ``log_matches (B, N, M)``, each source
    #: point's log-probabilities over the model points (what the optional correspondence loss of
    #: ``TrainConfig.match_weight`` supervises). A surrogate that has them sets this to True.
    returns_matches = False
    #: Config keys that change no weight (how inputs are scaled, iterations per call): a run may
    #: start from a checkpoint's weights (``TrainConfig.init``) with other values of these.
    weightless_options = ()

    def encode_model(self, model) -> ModelCache:
        """``model (B, M, 3)`` metres -> its cache. Runs in the caller's grad mode."""
        raise NotImplementedError

    def encode_source(self, source) -> SourceGraph:
        """``source (B, N, 3)`` metres -> what every rigidly moved copy of it shares."""
        raise NotImplementedError

    def forward(self, source, model, model_features=None, source_graph=None):
        """``(X_t (B, N, 3), M (B, M, 3))`` -> ``(B, 4, 4)``; the caches are optional. With
        :attr:`returns_matches`, also takes ``return_matches=True`` -> ``(H, log_matches)``."""
        raise NotImplementedError

    def config(self) -> dict:
        """The settings (``self.cfg``, a :attr:`config_type`) as a dict of JSON types:
        ``type(net)(**net.config())`` rebuilds the network."""
        return asdict(self.cfg)

    def reverse_kwargs(self, steps) -> dict:
        """Extra options for every call inside a ``steps``-step reverse process (default none)."""
        return {}

    def with_options(self, **options):
        """A copy of this network with the same weights and some :attr:`weightless_options`
        changed, e.g. ``rpmnet.with_options(num_iter_reverse=5)``: a setting chosen on val after
        training. Same device and train / eval mode; ``ValueError`` names an option that is not
        weightless (one that would need other weights)."""
        other = sorted(set(options) - set(self.weightless_options))
        if other:
            raise ValueError(f"{type(self).__name__}.with_options: {other} not among its "
                             f"weightless options {list(self.weightless_options)}")
        net = type(self)(**{**self.config(), **options})
        net.load_state_dict(self.state_dict())
        device = next(self.parameters(), torch.empty(0)).device
        return net.to(device).train(self.training)

    def check_model_features(self, features, model):
        """``features`` if it is this network's cache of exactly ``model``; else ``TypeError`` (not
        its cache type) or ``ValueError`` (another cloud)."""
        name = type(self).__name__
        if not isinstance(features, self.model_cache_type):
            raise TypeError(f"'model_features' must be the {self.model_cache_type.__name__} "
                             f"returned by {name}.encode_model, got {type(features).__name__}")
        cached = features.model
        if cached.shape != model.shape or not torch.equal(cached, model):
            raise ValueError("'model_features' was computed for a different 'model' cloud "
                             f"(shape {tuple(cached.shape)} vs {tuple(model.shape)})")
        return features

    def check_source_graph(self, graph, source):
        """``graph`` if it is this network's graph of a cloud shaped like ``source``.

        The graph holds what a rigid motion leaves unchanged, so it serves every ``X_t = H_t X``;
        it cannot tell a moved copy of the cloud from a different cloud of the same shape.
        """
        name = type(self).__name__
        if not isinstance(graph, self.source_graph_type):
            raise TypeError(f"'source_graph' must be the {self.source_graph_type.__name__} "
                             f"returned by {name}.encode_source, got {type(graph).__name__}")
        if tuple(graph.idx.shape[:2]) != tuple(source.shape[:2]):
            raise ValueError(f"'source_graph' was computed for a cloud of shape "
                             f"{tuple(graph.idx.shape[:2])} (B, N), not {tuple(source.shape[:2])}")
        return graph
