"""Noise schedules shared by the Euclidean DDPM (``minireg.ddpm``) and the SE(3) diffusion.

A :class:`NoiseSchedule` is indexed by ``t = 0..T``: index 0 is the clean sample (``beta_0 = 0``,
``alpha_bar_0 = 1``), so ``schedule.betas[t]`` is the paper's ``beta_t`` with no off-by-one. Every
tensor is computed in float64 and stored as float64; :meth:`NoiseSchedule.extract` casts on read.

Names follow the DDPM vocabulary; the paper's symbols (and the reference code's) are:

=========================  ===================================  ======================
attribute                  paper                                reference code
=========================  ===================================  ======================
``betas``                  beta_t                               ``betas``
``alphas``                 alpha_t = 1 - beta_t                 ``alphas``
``alphas_cumprod``         alpha_bar_t = prod_{s<=t} alpha_s    ``alphas_cumprod``
``alphas_cumprod_prev``    alpha_bar_{t-1}                      ``alphas_cumprod_prev``
``posterior_mean_coef1``   lambda_0, weight of x_0 / H_0 (Eq. 3, 8)   ``gamma0``
``posterior_mean_coef2``   lambda_1, weight of x_t / H_t (Eq. 3, 8)   ``gamma1``
``posterior_variance``     beta_tilde_t (Eq. 3)                 ``gamma2``
=========================  ===================================  ======================
"""

import math
import operator
from dataclasses import dataclass

import torch

COEFFICIENTS = ("betas", "alphas", "alphas_cumprod", "alphas_cumprod_prev", "posterior_mean_coef1",
                "posterior_mean_coef2", "posterior_variance", "sqrt_alphas_cumprod",
                "sqrt_one_minus_alphas_cumprod")


def _integer(x, name, fn):
    """``x`` as an int: a Python or NumPy integer or an integer 0-d tensor; bools and floats raise
    (``int(2.5)`` would silently truncate)."""
    is_bool = isinstance(x, bool) or (isinstance(x, torch.Tensor) and x.dtype == torch.bool)
    try:
        if not is_bool and getattr(x, "ndim", 0) == 0:
            return operator.index(x)
    except TypeError:
        pass  # raised below, with the argument's name
    raise TypeError(f"{fn}: argument '{name}' must be an integer, got {type(x).__name__} {x!r}")


def _time_indices(t, fn):
    """``t`` (an int, integer array or tensor) as a CPU int64 tensor; floats and bools raise."""
    try:
        t = torch.as_tensor(t, device="cpu")
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"{fn}: argument 't' must be integer time indices, got {t!r}") from err
    if t.dtype.is_floating_point or t.dtype.is_complex or t.dtype == torch.bool:
        raise TypeError(f"{fn}: argument 't' must be integer time indices, got {t.dtype} "
                        f"{t.reshape(-1)[:4].tolist()}")
    return t.long()


@dataclass(frozen=True, eq=False)
class NoiseSchedule:
    """Diffusion coefficients for ``t = 0..T`` (each a float64 tensor of shape ``(T + 1,)``)."""

    betas: torch.Tensor
    name: str = "custom"

    def __post_init__(self):
        b = torch.as_tensor(self.betas, dtype=torch.float64)
        if b.dim() != 1 or b.numel() < 2:
            raise ValueError(f"betas must have shape (T + 1,) with T >= 1, got {tuple(b.shape)}")
        if b[0] != 0 or (b[1:] <= 0).any() or (b > 1).any() or not torch.isfinite(b).all():
            raise ValueError("betas must satisfy beta_0 = 0 and 0 < beta_t <= 1 for t >= 1")
        object.__setattr__(self, "betas", b)
        alphas = 1 - b
        alphas_cumprod = torch.cumprod(alphas, 0)
        prev = torch.cat([b.new_ones(1), alphas_cumprod[:-1]])
        one_minus = (1 - alphas_cumprod).clamp(min=1e-20)  # t = 0 is fixed up below
        coef1 = prev.sqrt() * b / one_minus  # lambda_0 (Eq. 3)
        coef2 = alphas.sqrt() * (1 - prev) / one_minus  # lambda_1 (Eq. 3)
        var = (1 - prev) / one_minus * b  # beta_tilde_t (Eq. 3)
        # t = 0: the "posterior" of the clean sample is the clean sample itself.
        coef1[0], coef2[0], var[0] = 1.0, 0.0, 0.0
        derived = {"alphas": alphas, "alphas_cumprod": alphas_cumprod,
                   "alphas_cumprod_prev": prev, "posterior_mean_coef1": coef1,
                   "posterior_mean_coef2": coef2, "posterior_variance": var}
        for k, v in derived.items():
            object.__setattr__(self, k, v)

    @property
    def T(self):
        """Number of diffusion steps (the largest valid ``t``)."""
        return self.betas.numel() - 1

    @property
    def sqrt_alphas_cumprod(self):
        return self.alphas_cumprod.sqrt()

    @property
    def sqrt_one_minus_alphas_cumprod(self):
        return (1 - self.alphas_cumprod).sqrt()

    def _coefficient(self, name, fn):
        if name not in COEFFICIENTS:
            raise ValueError(f"{fn}: unknown coefficient {name!r}; choose one of {COEFFICIENTS}")
        return getattr(self, name)

    def extract(self, name, t, like, event_dims=0):
        """``getattr(self, name)[t]`` as ``like``'s dtype/device, shaped ``t.shape + (1,) * event_dims``.

        The one tensor reader of the coefficients (:meth:`value` is its float fast path).

        Args:
            name: one of ``COEFFICIENTS``, e.g. ``"alphas_cumprod"``.
            t: int or integer array / tensor of time indices in ``0..T`` (floats and bools raise).
            like: tensor whose dtype and device the result takes.
            event_dims: trailing singleton dimensions, so that ``(B,)`` times scale ``(B, D)``
                vectors (``event_dims=1``) or ``(B, C, D)`` tensors (``2``).
        """
        t = _time_indices(t, "extract")
        if (t < 0).any() or (t > self.T).any():
            raise ValueError(f"time index t must lie in 0..{self.T}, got {t.tolist()}")
        values = self._coefficient(name, "extract")[t].to(dtype=like.dtype, device=like.device)
        return values.reshape(values.shape + (1,) * event_dims)

    def value(self, name, t):
        """``getattr(self, name)[t]`` as a float, for one integer time ``t`` in ``0..T`` (how the
        reverse loop reads its coefficients: no tensor indexing per step)."""
        t = _integer(t, "t", "value")
        if not 0 <= t <= self.T:
            raise ValueError(f"time index t must lie in 0..{self.T}, got {t}")
        return float(self._coefficient(name, "value")[t])

    def respace(self, steps):
        """A ``steps``-step schedule on evenly spaced times ``tau_1 < ... < tau_steps = T``.

        Keeps ``alpha_bar`` at the kept times (as in improved-DDPM's respacing), so the posterior
        coefficients of the result step directly from ``tau_i`` to ``tau_{i-1}``.
        """
        steps = _integer(steps, "steps", "respace")
        if not 1 <= steps <= self.T:
            raise ValueError(f"steps must lie in 1..{self.T}, got {steps}")
        if steps == self.T:
            return self
        tau = torch.linspace(0, self.T, steps + 1, dtype=torch.float64).round().long()
        abar = self.alphas_cumprod[tau]
        betas = torch.cat([abar.new_zeros(1), 1 - abar[1:] / abar[:-1]])
        return NoiseSchedule(betas, name=f"{self.name}-respaced{steps}")


def linear_schedule(T, beta_1=1e-4, beta_T=0.02):
    """Ho et al. (2020): ``beta_t`` linear from ``beta_1`` to ``beta_T``, for ``t = 1..T``."""
    T = _integer(T, "T", "linear_schedule")
    if T < 1:
        raise ValueError(f"T must be >= 1, got {T}")
    betas = torch.linspace(beta_1, beta_T, T, dtype=torch.float64)
    return NoiseSchedule(torch.cat([betas.new_zeros(1), betas]), name=f"linear{T}")


def cosine_schedule(T, s=0.008, max_beta=0.999):
    """Nichol & Dhariwal (2021): ``alpha_bar(t) = f(t) / f(0)``, ``f(t) = cos^2((t/T + s)/(1 + s) pi/2)``.

    ``beta_t = 1 - alpha_bar_t / alpha_bar_{t-1}``, clipped at ``max_beta`` (the last step would
    otherwise be 1, i.e. all signal removed at once).
    """
    T = _integer(T, "T", "cosine_schedule")
    if T < 1:
        raise ValueError(f"T must be >= 1, got {T}")
    t = torch.arange(T + 1, dtype=torch.float64)
    f = torch.cos((t / T + s) / (1 + s) * math.pi / 2) ** 2
    abar = f / f[0]
    betas = (1 - abar[1:] / abar[:-1]).clamp(max=max_beta)
    return NoiseSchedule(torch.cat([betas.new_zeros(1), betas]), name=f"cosine{T}")


#: The schedule kinds by name (configs, cards and the CLI).
SCHEDULE_KINDS = ("cosine", "linear")


def make_schedule(name, T):
    """``"cosine"`` or ``"linear"`` by name (used by configs and the CLI); ``T`` an integer."""
    makers = {"cosine": cosine_schedule, "linear": linear_schedule}
    if name not in makers:
        raise ValueError(f"unknown schedule {name!r}; choose one of {sorted(makers)}")
    return makers[name](T)
