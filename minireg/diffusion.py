"""SE(3) diffusion for registration (paper Sec. 3.2, Alg. 1 and 2).

Poses are ``(B, 4, 4)`` transforms ``H = T_model_from_source``; sums happen in the Lie algebra with
twists ordered ``(rho, phi)`` (translation first, see :mod:`minireg.lie`). Time ``t`` runs over
``1..schedule.T``; ``t = 0`` is the clean pose.

Reference-code names: ``lambda0, lambda1, beta_tilde`` are its ``gamma0, gamma1, gamma2``; the
paper's ``gamma`` (perturbation scale) is its ``sigma_r`` / ``sigma_t`` (rotation / translation).
"""

import math
from dataclasses import dataclass

import torch

from .geometry import check_cloud_pair
from .lie import se3_exp, se3_interpolate, se3_log, transform_points
from .nets.base import Surrogate  # the contract only: nets/__init__ loads no network eagerly
from .schedules import NoiseSchedule, make_schedule


@dataclass(frozen=True)
class DiffusionConfig:
    """The paper's settings (Sec. 4.1) as defaults.

    ``gamma_trans`` / ``gamma_rot`` override ``gamma`` for the translation (metres) and rotation
    (radians) components of the noise; the reference code uses 0.03 units and 0.05 rad. The
    functions below take the whole config as their ``gamma``.
    """

    schedule: str = "cosine"
    T: int = 200
    gamma: float = 0.1
    gamma_trans: float | None = None
    gamma_rot: float | None = None
    inference_steps: int = 5

    def train_schedule(self) -> NoiseSchedule:
        return make_schedule(self.schedule, self.T)

    def inference_schedule(self, steps=None) -> NoiseSchedule:
        """A fresh ``steps``-step schedule of the same kind (default ``inference_steps``), as the
        reference code builds at test time (the paper does not say); the one way minireg makes an
        inference schedule."""
        return make_schedule(self.schedule, self.inference_steps if steps is None else steps)

    def noise_scale(self):
        """The ``(6,)`` float64 ``(gamma_trans x3, gamma_rot x3)`` that scales unit se(3) noise."""
        return _noise_scale(self)


@dataclass(frozen=True)
class ReverseOptions:
    """How :func:`register` runs the reverse process (Alg. 2).

    Attributes:
        deterministic: the mean of Eq. 12 (True) or a sample of Eq. 9 (False).
        generator: the ``torch.Generator`` of the Eq. 9 noise (``None``: the global one).
        gamma: the noise scale, anything :func:`q_sample` takes as ``gamma`` (a float, a
            :class:`DiffusionConfig` or a 6-vector); used only when not ``deterministic``.
        enable_grad: keep autograd on. Off by default: the loop runs under
            ``torch.inference_mode`` (about a fifth less per-op overhead than ``no_grad``, most of
            the bookkeeping's cost at batch 1) and returns ordinary tensors.
    """

    deterministic: bool = True
    generator: torch.Generator | None = None
    gamma: object = 0.1
    enable_grad: bool = False


def _noise_scale(gamma):
    """``gamma`` as the ``(6,)`` float64 scale ``(trans x3, rot x3)`` of unit se(3) noise.

    Args:
        gamma: a real number (isotropic), a :class:`DiffusionConfig` (its ``gamma``, overridden
            per component by ``gamma_trans`` metres / ``gamma_rot`` radians), or a 6-vector
            (tensor, array or sequence) ordered ``(rho, phi)``.
    Raises:
        TypeError / ValueError naming ``gamma`` for anything else, or for negative or non-finite
        scales.
    """
    if isinstance(gamma, bool):
        raise TypeError(f"'gamma' must be a float, a DiffusionConfig or a 6-vector, got {gamma!r}")
    if isinstance(gamma, DiffusionConfig):
        gt = gamma.gamma if gamma.gamma_trans is None else gamma.gamma_trans
        gr = gamma.gamma if gamma.gamma_rot is None else gamma.gamma_rot
        values = [gt] * 3 + [gr] * 3
    elif isinstance(gamma, (int, float)):
        values = [gamma] * 6
    else:
        try:
            values = torch.as_tensor(gamma, dtype=torch.float64, device="cpu")
        except (TypeError, ValueError, RuntimeError):
            raise TypeError(f"'gamma' must be a float, a DiffusionConfig or a 6-vector, got "
                            f"{type(gamma).__name__} {gamma!r}") from None
        if values.shape not in ((), (6,)):
            raise ValueError(f"'gamma' must be a float, a DiffusionConfig or a 6-vector, got "
                             f"shape {tuple(values.shape)}: {gamma!r}")
        values = values.expand(6).tolist()
    if not all(math.isfinite(v) and v >= 0 for v in values):
        raise ValueError(f"'gamma' scales must be finite and >= 0, got {values}")
    return torch.tensor(values, dtype=torch.float64)


def _noise(like, scale, generator):
    eps = torch.randn(like.shape[:-2] + (6,), generator=generator, dtype=like.dtype, device="cpu")
    return eps.to(like.device) * scale.to(like.dtype).to(like.device)


def q_sample(H0, t, schedule, gamma=0.1, generator=None, noise=None):
    """Diffuse ``H_0`` to ``H_t`` (Eq. 5-6): ``Exp(gamma sqrt(1 - alpha_bar_t) eps) F(sqrt(alpha_bar_t); H_0, I)``.

    Args:
        H0: ``(B, 4, 4)`` clean poses.
        t: ``(B,)`` integer times in ``0..T`` (or an int for the whole batch).
        schedule: a :class:`~minireg.schedules.NoiseSchedule`.
        gamma: perturbation scale: a float, a :class:`DiffusionConfig` (its ``gamma_trans``
            metres / ``gamma_rot`` radians override its ``gamma`` per component) or a 6-vector.
        noise: optional unit ``(B, 6)`` eps ``(rho, phi)``; drawn when ``None``.
    Returns:
        ``(B, 4, 4)`` diffused poses ``H_t``.
    """
    t = torch.as_tensor(t).long().expand(H0.shape[:-2])
    abar = schedule.extract("alphas_cumprod", t, H0)
    scale = _noise_scale(gamma).to(H0)
    eps = _noise(H0, torch.ones(6, dtype=torch.float64), generator) if noise is None else noise
    perturbation = se3_exp((1 - abar).sqrt()[..., None] * scale * eps)  # Eq. 5, left factor
    return perturbation @ se3_interpolate(H0, abar.sqrt())  # Eq. 6 on the right


def _coefficient(schedule, name, t, like):
    """``schedule.<name>[t]``: a float for an int ``t`` (the reverse loop's fast path), else a
    ``(B, 1)`` tensor for ``(B,)`` times, to scale ``(B, 6)`` twists."""
    if isinstance(t, int):
        return schedule.value(name, t)
    return schedule.extract(name, t, like, event_dims=1)


def posterior_twist(H0, H_t, t, schedule):
    """``lambda_0 Log H_0 + lambda_1 Log H_t``, the twist of Eq. 8's mean (no noise term).

    Args:
        H0, H_t: ``(B, 4, 4)`` poses.
        t: an int or ``(B,)`` integer times.
    Returns:
        ``(B, 6)`` twists ``(rho, phi)``.
    """
    lambda0 = _coefficient(schedule, "posterior_mean_coef1", t, H_t)
    lambda1 = _coefficient(schedule, "posterior_mean_coef2", t, H_t)
    log_H0, log_H_t = se3_log(torch.stack(torch.broadcast_tensors(H0, H_t)))  # one call for both
    return log_H0 * lambda0 + log_H_t * lambda1  # Eq. 8 without the noise term


def posterior_mean(H0, H_t, t, schedule):
    """Mean of ``q(H_{t-1} | H_t, H_0)`` (Eq. 8): ``Exp(lambda_0 Log H_0 + lambda_1 Log H_t)``."""
    t = torch.as_tensor(t).long().expand(H_t.shape[:-2])
    return se3_exp(posterior_twist(H0, H_t, t, schedule))


def posterior_sample(H0, H_t, t, schedule, gamma=0.1, generator=None):
    """A draw from ``q(H_{t-1} | H_t, H_0)`` (Eq. 8).

    The noise ``sqrt(beta_tilde_t) eps`` is scaled by ``gamma`` like the forward noise (the
    diffusion then lives in se(3) divided by ``gamma``); ``gamma=1`` gives Eq. 8 literally.
    ``gamma`` is a float, a :class:`DiffusionConfig` or a 6-vector, as in :func:`q_sample`.
    """
    t = torch.as_tensor(t).long().expand(H_t.shape[:-2])
    var = schedule.extract("posterior_variance", t, H_t, event_dims=1)
    eps = _noise(H_t, _noise_scale(gamma), generator)
    return se3_exp(posterior_twist(H0, H_t, t, schedule) + var.sqrt() * eps)


def reverse_step(surrogate_pred, H_t, t, schedule, deterministic=True, generator=None, gamma=0.1):
    """One reverse step ``H_t -> H_{t-1}`` from the surrogate's ``H_{t->0}`` (Alg. 2).

    ``H_0`` is estimated as ``f_theta(X_t, M) H_t`` (Eq. 11); the mean is Eq. 12. With
    ``deterministic=False`` the noise of Eq. 9 (scaled by ``gamma``, see :func:`posterior_sample`)
    is added. At ``t = 1``, ``lambda_0 = 1`` and ``lambda_1 = beta_tilde = 0`` (``alpha_bar_0 = 1``):
    the step returns the estimate ``f_theta H_1`` itself, without the Log / Exp round trip.

    Args:
        surrogate_pred: ``(B, 4, 4)`` predicted ``H_{t->0}``.
        H_t: ``(B, 4, 4)`` current poses.
        t: the time of ``H_t``: an int (as :func:`register` passes it), or a ``(B,)`` tensor.
        gamma: a float, a :class:`DiffusionConfig` or a 6-vector (see :func:`q_sample`).
    """
    if isinstance(t, int):
        last = t == 1
    else:
        t = torch.as_tensor(t).long().expand(H_t.shape[:-2])
        last = bool(t.numel() and (t == 1).all())
    H0_hat = surrogate_pred @ H_t  # Eq. 11
    if last:
        return H0_hat
    twist = posterior_twist(H0_hat, H_t, t, schedule)  # Eq. 12
    if not deterministic:
        std = _coefficient(schedule, "posterior_variance", t, H_t) ** 0.5
        eps = _noise(H_t, _noise_scale(gamma), generator)
        twist = twist + eps * std  # Eq. 9
    return se3_exp(twist)


def register(surrogate, source, model, schedule, return_trajectory=False, options=None,
             surrogate_kwargs=None, model_features=None):
    """Register ``source`` to ``model`` by the reverse process from the identity (Alg. 2).

    Args:
        surrogate: ``surrogate(X_t (B, N, 3), M (B, M, 3)) -> (B, 4, 4)`` predicting ``H_{t->0}``.
            A :class:`~minireg.nets.base.Surrogate` gets its model cache (``encode_model(M)``,
            once) as ``model_features=`` and its source graph (``encode_source(X)``: what a rigid
            motion leaves unchanged) as ``source_graph=`` at every step, and its
            ``reverse_kwargs(steps)``; any other callable is simply called.
        source: ``(B, N, 3)`` centred source clouds (metres).
        model: ``(B, M, 3)`` model clouds (metres).
        schedule: the *inference* schedule (the reference code builds a fresh 5-step cosine
            schedule, :meth:`DiffusionConfig.inference_schedule`); to run fewer steps of a
            longer one, pass ``schedule.respace(steps)``.
        return_trajectory: also return ``(steps + 1, B, 4, 4)``, ``H_T`` (identity) first.
        options: a :class:`ReverseOptions` (deterministic or sampled, its generator and noise
            scale, autograd); default ``ReverseOptions()``: the deterministic mean, no autograd.
        surrogate_kwargs: keyword arguments for every surrogate call; default: a Surrogate's
            ``reverse_kwargs(steps)`` (e.g. RPMNet's ``num_iter``).
        model_features: a Surrogate's ``encode_model(model)`` computed beforehand (e.g. kept per
            object across scans, as :class:`~minireg.inference.Registrar` does); the surrogate
            checks that it belongs to ``model``. Default: encoded here, once.
    Returns:
        ``(B, 4, 4)`` estimated ``H_0``, or ``(H_0, trajectory)``.
    """
    check_cloud_pair(source, model, "register")
    options = ReverseOptions() if options is None else options
    if not isinstance(options, ReverseOptions):
        raise TypeError(f"register: 'options' must be a ReverseOptions, got {type(options).__name__}")
    scale = None if options.deterministic else _noise_scale(options.gamma)  # once, not per step
    with torch.enable_grad() if options.enable_grad else torch.inference_mode():
        H = torch.eye(4, dtype=source.dtype, device=source.device).expand(source.shape[0], 4, 4)
        kwargs = {}
        if isinstance(surrogate, Surrogate):
            kwargs = surrogate.reverse_kwargs(schedule.T) if surrogate_kwargs is None else {}
            kwargs["model_features"] = (surrogate.encode_model(model) if model_features is None
                                        else model_features)
            kwargs["source_graph"] = surrogate.encode_source(source)  # X_t = H_t X: rigid motion
        kwargs.update(surrogate_kwargs or {})
        trajectory, lost = [H], torch.zeros(H.shape[0], dtype=torch.bool, device=H.device)
        for t in range(schedule.T, 0, -1):
            pred = surrogate(transform_points(H, source), model, **kwargs)  # X_t = T(X, H_t)
            H = reverse_step(pred, H, t, schedule, options.deterministic, options.generator, scale)
            lost = lost | ~torch.isfinite(H).flatten(1).all(1)  # a diverged network's NaN pose
            if lost.any():  # stays NaN (a miss); the others go on from a finite stand-in
                H = torch.where(lost[:, None, None], torch.eye(4, dtype=H.dtype,
                                                              device=H.device), H)
            trajectory.append(H)
        if lost.any():
            H = torch.where(lost[:, None, None], torch.full_like(H, float("nan")), H)
            trajectory[-1] = H
        trajectory = torch.stack(trajectory) if return_trajectory else None
    if not options.enable_grad:  # a clone outside inference mode is an ordinary tensor again
        H = H.clone()
        trajectory = trajectory.clone() if return_trajectory else None
    return (H, trajectory) if return_trajectory else H
