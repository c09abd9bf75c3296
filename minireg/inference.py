"""Registration with trained surrogates: checkpoints, and methods for the evaluation harness.

A :class:`Registrar` is a :class:`~minireg.methods.RegistrationMethod` (``method(source, model) ->
T_model_from_source``, single pairs or stacks), the interface the classical baselines share.
"""

from dataclasses import asdict, replace

import torch

from .checkpoint import load_checkpoint
from .cloud_cache import CloudCache
from .diffusion import DiffusionConfig, ReverseOptions, register
from .geometry import check_cloud_pair
from .icp import icp, model_normals
from .inference_config import InferenceConfig
from .lie import transform_points
from .methods import RegistrationMethod
from .nets.base import Surrogate
from .starts import fit_error, local_turns, start_rotations


class Registrar(RegistrationMethod):
    """A trained surrogate used either once (``steps=1``, plain / DiffAug) or through Alg. 2.

    A :class:`~minireg.methods.RegistrationMethod` (its shapes and units): ``source (N, 3)`` and
    ``model (M, 3)`` give one ``(4, 4)`` pose; ``(B, N, 3)`` and ``(B, M, 3)`` stacks, ``(B, 4, 4)``
    (``batched``: the harness may time it per batch). The clouds may be tensors or array-likes
    (numpy arrays, nested lists); they are converted to the network's dtype and device.

    Args:
        net: a surrogate network (``minireg.nets``).
        diffusion: its :class:`~minireg.diffusion.DiffusionConfig`; the inference schedule is a
            fresh ``steps``-step schedule of the same kind (as the reference code builds it; the
            paper does not say), unless the config's ``schedule`` names another.
        config: an :class:`~minireg.inference_config.InferenceConfig` (default: its defaults, the
            paper's 5 deterministic steps from one start at all points).
        surrogate_kwargs: passed to every network call; by default the network's
            ``reverse_kwargs(steps)`` (:class:`~minireg.nets.base.Surrogate`).
        card: the checkpoint card the network comes from, kept as ``card`` (``None`` if none).
        **overrides: fields of ``config`` to change, by name (``Registrar(net, steps=1)``).

    The model of a known object is the same cloud for every scan of it, so its encoding
    (``net.encode_model``: graph, normals, point-pair features, attention memory) is computed once
    per object and kept (``model_cache_size``), as a deployed pose estimator would. A cached
    encoding is reused only for a cloud with equal values and while the network's weights are
    unchanged (their version counters; :meth:`clear_cache` after a change those do not see). With ``starts`` > 1 the
    scan is registered from each start and the pose whose moved scan fits the model best
    (:func:`~minireg.starts.fit_error`) is kept; not in the paper, see :mod:`minireg.starts`.
    """

    batched = True  # takes (B, N, 3) stacks: the evaluation harness may time it per batch

    def __init__(self, net, diffusion=None, config=None, *, surrogate_kwargs=None, card=None,
                 **overrides):
        if config is not None and not isinstance(config, InferenceConfig):
            raise TypeError(f"Registrar: 'config' must be an InferenceConfig, got "
                            f"{type(config).__name__} {config!r} (steps are a keyword: "
                            "Registrar(net, diffusion, steps=5))")
        self.config = (config or InferenceConfig()).replace(**overrides)
        self.net = net.eval()
        self.surrogate_kwargs = surrogate_kwargs
        self.card = card  # the checkpoint card it was built from, if any
        self.diffusion = diffusion or DiffusionConfig()
        self.start_rotations = start_rotations(self.config.starts)
        self.generator = torch.Generator().manual_seed(self.config.seed)
        kind = self.config.schedule
        trained = self.diffusion if kind is None else replace(self.diffusion, schedule=kind)
        self.schedule = trained.inference_schedule(self.config.steps)
        self._model_caches = CloudCache(self.config.model_cache_size)
        self._normals = CloudCache(self.config.model_cache_size)  # ICP's, per model cloud
        self._weights_seen, self._generation = None, 0  # see _weights_generation

    @classmethod
    def from_checkpoint(cls, name_or_path, device="cpu", surrogate_kwargs=None, preset=None,
                        **overrides):
        """The registrar of a checkpoint (a shipped name such as ``"tudl/diff-dcp"``, a path, or a
        training run state) with the settings its card stores
        (:meth:`~minireg.inference_config.InferenceConfig.from_card`), fields overridden by name
        (``starts=4``). Its card is kept as ``card``.

        ``preset``: the name of a pipeline the card's ``"presets"`` holds (:meth:`with_preset`);
        ``overrides`` still win."""
        net, diffusion, card = load_checkpoint(name_or_path, device=device)
        method = cls(net, diffusion, InferenceConfig.from_card(card, diffusion),
                     surrogate_kwargs=surrogate_kwargs, card=card, **({} if preset else overrides))
        return method if preset is None else method.with_preset(preset, **overrides)

    def replace(self, **overrides):
        """A registrar of the same network, card and settings, fields of ``config`` changed."""
        return type(self)(self.net, self.diffusion, self.config, card=self.card,
                          surrogate_kwargs=self.surrogate_kwargs, **overrides)

    def with_preset(self, name, **overrides):
        """The pipeline ``name`` of this registrar's card (its ``"presets"``: fields of the config
        chosen on val, e.g. ``"best"``: several starts and ICP), on the same network.

        It starts from the card's settings (not this registrar's overrides), then the preset's
        fields, then ``overrides``. ``ValueError`` names the presets there are for any other
        name."""
        presets = (self.card or {}).get("presets", {})
        if name not in presets:
            owner = (self.card or {}).get("name", "this registrar's card")
            raise ValueError(f"checkpoint {owner!r} has no preset {name!r}; its card names "
                             f"{sorted(presets) or 'none'}")
        chosen = {k: v for k, v in presets[name].items() if k != "note"}  # note: why
        card = asdict(InferenceConfig.from_card(self.card, self.diffusion))
        return self.replace(**{**card, **chosen, **overrides})

    def encoded_model(self, model):
        """``net.encode_model(model)`` for ``model (B, M, 3)``, from the cache when it holds it."""
        if not (self.config.model_cache_size and isinstance(self.net, Surrogate)):
            return None  # register() encodes it itself
        return self._model_caches.get(model, self._encode, version=self._weights_generation())

    def clear_cache(self):
        """Forget the encoded model clouds: needed after a change of ``net``'s weights that their
        version counters do not see (a fused optimiser step, a write through ``.data``); every
        other change (an optimiser step, ``load_state_dict``, an in-place write, another network
        assigned to ``self.net``) the cache notices itself."""
        self._model_caches = CloudCache(self.config.model_cache_size)

    def _weights_generation(self):
        """A number that changes whenever ``net`` or the version counter of one of its tensors
        (parameters and buffers) differs from the last call's: free to compute, unlike a copy of
        the weights. See :meth:`clear_cache` for the changes it cannot see."""
        state = self.net.state_dict(keep_vars=True)
        seen = (id(self.net), tuple((id(t), t._version) for t in state.values()))
        if seen != self._weights_seen:
            self._weights_seen = seen
            self._generation += 1
        return self._generation

    def _encode(self, model):
        with torch.inference_mode():
            return self.net.encode_model(model)

    def __call__(self, source, model, return_trajectory=False):
        p = next(self.net.parameters())
        source, model = _as_cloud(source, "source", p), _as_cloud(model, "model", p)
        if source.dim() != model.dim():
            raise ValueError(f"'source' {tuple(source.shape)} and 'model' {tuple(model.shape)} must "
                             "both be single clouds (N, 3) or both stacks (B, N, 3)")
        single = source.dim() == 2
        if single:
            source, model = source[None], model[None]
        check_cloud_pair(source, model, "Registrar")  # one model per source, before any start
        source, model = source[:, :self.config.n_source], model[:, :self.config.n_model]
        _check_size(source, model)
        if self.config.accept_fit is not None and self.config.starts > 1:
            out = self._cascade(source, model, return_trajectory)
        else:
            out = self._refined(source, model, return_trajectory, self.config.starts)
        if return_trajectory:
            return (out[0][0], out[1][:, 0]) if single else out
        return out[0] if single else out

    def _refined(self, source, model, return_trajectory, starts):
        """:meth:`_register` from ``starts`` starts, then ICP from the kept pose only (if
        ``refine_iters``; not in the paper), then the turn search (``refine_turns_deg``):
        ``H (B, 4, 4)`` [, trajectory]."""
        out = self._register(source, model, return_trajectory, starts)
        if not self.config.refine_iters:
            return out
        H = out[0] if return_trajectory else out
        if not (starts > 1 and self.config.refine_starts):  # else _register refined every start
            H = icp(source, model, H, self.config.refine_iters, self.config.refine_max_dist,
                    normals=self._model_normals(model))
        if self.config.refine_turns_deg:
            H = self._turn_search(source, model, H)
        return (H, out[1]) if return_trajectory else H

    def _turn_search(self, source, model, H):
        """``(B, 4, 4)``: the best fit of ``H`` and its six :func:`~minireg.starts.local_turns`,
        each refined by ICP (one batched call for all ``6 B``)."""
        B = H.shape[0]
        pair = torch.arange(B, device=H.device).repeat_interleave(6)  # (6 B,) pair of each turn
        turned = local_turns(H, source, self.config.refine_turns_deg).reshape(6 * B, 4, 4)
        turned = icp(source[pair], model[pair], turned, self.config.refine_iters,
                     self.config.refine_max_dist, normals=self._model_normals(model)[pair])
        poses = torch.cat([H[:, None], turned.view(B, 6, 4, 4)], dim=1)  # (B, 7, 4, 4), H first
        error = self._fit(poses.view(7 * B, 4, 4), source.repeat_interleave(7, 0),
                          model.repeat_interleave(7, 0)).view(B, 7)
        return poses[torch.arange(B, device=H.device), error.argmin(dim=1)]  # ties: H

    def _model_normals(self, model):
        """ICP's ``(B, M, 3)`` model normals (:func:`~minireg.icp.model_normals`), computed once
        per model cloud and kept as the encodings are (``model_cache_size``)."""
        return self._normals.get(model, lambda m: model_normals(m.double()))  # as icp() does

    def _fit(self, H, source, model):
        """``(B,)`` fit error (metres) of the scan moved by ``H`` (:func:`~minireg.starts.fit_error`)."""
        return fit_error(transform_points(H, source), model, self.config.fit_truncation)

    def _cascade(self, source, model, return_trajectory):
        """``accept_fit``: the identity start for every pair, all starts only for the pairs whose
        fit it leaves above ``accept_fit``; each of those keeps the better fit of its two poses."""
        first = self._refined(source, model, return_trajectory, 1)
        H = first[0] if return_trajectory else first
        fit = self._fit(H, source, model)
        redo = (fit > self.config.accept_fit).nonzero().squeeze(1)  # (R,) pairs that fit poorly
        if redo.numel() == 0:
            return first
        again = self._refined(source[redo], model[redo], return_trajectory, self.config.starts)
        H_again = again[0] if return_trajectory else again
        take = self._fit(H_again, source[redo], model[redo]) < fit[redo]  # (R,) the new one fits better
        better = redo[take]
        H = H.clone()
        H[better] = H_again[take]
        if not return_trajectory:
            return H
        trajectory = first[1].clone()
        trajectory[:, better] = again[1][:, take]
        return H, trajectory

    def _register(self, source, model, return_trajectory, starts):
        """Alg. 2 for ``(B, N, 3)`` / ``(B, M, 3)`` from ``starts`` starts (the identity first;
        the best-fitting pose kept): ``H (B, 4, 4)`` [, trajectory]."""
        options = ReverseOptions(self.config.deterministic, self.generator, self.diffusion)
        features = self.encoded_model(model)
        if starts == 1:
            return register(self.net, source, model, self.schedule,
                            return_trajectory=return_trajectory, options=options,
                            surrogate_kwargs=self.surrogate_kwargs, model_features=features)
        B, K = source.shape[0], starts
        turn = torch.eye(4, dtype=source.dtype, device=source.device).repeat(K, 1, 1)
        turn[:, :3, :3] = self.start_rotations.to(source)
        pair = torch.arange(B, device=source.device).repeat_interleave(K)  # (B K,) pair of each try
        turns = turn.repeat(B, 1, 1)  # (B K, 4, 4): try b K + k turns the scan by R_k
        turned = transform_points(turns, source[pair])
        if features is None and isinstance(self.net, Surrogate):
            with torch.inference_mode():
                features = self.net.encode_model(model)
        out = register(self.net, turned, model[pair], self.schedule,
                       return_trajectory=return_trajectory, options=options,
                       surrogate_kwargs=self.surrogate_kwargs,
                       model_features=None if features is None else features.select(pair))
        H = out[0] if return_trajectory else out
        poses = H @ turns  # H_k R_k: poses of the unturned scan
        if self.config.refine_iters and self.config.refine_starts:  # choose after ICP
            poses = icp(source[pair], model[pair], poses, self.config.refine_iters,
                        self.config.refine_max_dist, normals=self._model_normals(model)[pair])
        error = self._fit(poses, source[pair], model[pair])
        best = pair.view(B, K)[:, 0] * K + error.view(B, K).argmin(dim=1)  # (B,) index of the kept try
        if not return_trajectory:
            return poses[best]
        return poses[best], (out[1] @ turns)[:, best]


#: Source x model point pairs per registration above which a call is refused: the networks hold
#: several (B, N, M) matrices at once (distances, matches), so 2**26 pairs are GBs already.
MAX_POINT_PAIRS = 2 ** 26


def _check_size(source, model):
    """``ValueError`` with the memory it would take when ``N x M`` exceeds
    :data:`MAX_POINT_PAIRS` (a 100k-point scan against a full model asked for 40 GB)."""
    B, N, M = source.shape[0], source.shape[1], model.shape[1]
    if N * M > MAX_POINT_PAIRS:
        gb = B * N * M * 4 / 1e9
        raise ValueError(f"Registrar: {N} source x {M} model points: each (N, M) matrix of the "
                         f"network takes {gb:.1f} GB (several are held at once); subsample the "
                         "clouds or pass n_source= / n_model= (the checkpoint card's points, e.g. "
                         "512 / 1024)")


def _as_cloud(points, name, like):
    """``points`` ``(N, 3)`` or ``(B, N, 3)`` as a tensor with the dtype and device of ``like``.

    Accepts tensors and array-likes (numpy arrays, nested lists or tuples of numbers); anything
    else raises ``TypeError``, other shapes ``ValueError``, both naming ``name``.
    """
    takes = "a tensor, numpy array or nested list of shape (N, 3) or (B, N, 3)"
    if not isinstance(points, torch.Tensor):
        if not (hasattr(points, "__array__") or isinstance(points, (list, tuple))):
            raise TypeError(f"'{name}' must be {takes}, got {type(points).__name__}")
        try:
            points = torch.as_tensor(points, dtype=like.dtype, device=like.device)
        except (TypeError, ValueError, RuntimeError) as e:
            raise TypeError(f"'{name}' must be {takes} of numbers; converting it failed: {e}") \
                from None
    if points.dim() not in (2, 3) or points.shape[-1] != 3:
        raise ValueError(f"'{name}' must have shape (N, 3) or (B, N, 3), got {tuple(points.shape)}")
    return points.to(like)


CHECKPOINT_KEYS = ("net", "net_config", "diffusion", "state_dict")


