"""The Euclidean DDPM (Ho et al., 2020) the course starts from, on vectors ``(B, D)``.

The model is any ``model(x_t (B, D), t (B,)) -> eps_hat (B, D)`` that predicts the noise. The same
:class:`~minireg.schedules.NoiseSchedule` drives this and the SE(3) diffusion, which replaces the
vector sums below by sums in the Lie algebra.
"""

import torch


def q_sample(x0, t, schedule, noise=None, generator=None):
    """``x_t = sqrt(alpha_bar_t) x_0 + sqrt(1 - alpha_bar_t) eps`` (Eq. 1).

    Args:
        x0: ``(B, D)`` clean samples.
        t: ``(B,)`` integer times in ``0..T``.
        noise: optional ``(B, D)`` eps; drawn from ``N(0, I)`` when ``None``.
    """
    if noise is None:
        noise = torch.randn(x0.shape, generator=generator, dtype=x0.dtype, device=x0.device)
    abar = schedule.extract("alphas_cumprod", t, x0, x0.dim() - 1)
    return abar.sqrt() * x0 + (1 - abar).sqrt() * noise


def q_posterior(x0, xt, t, schedule):
    """Mean and variance of ``q(x_{t-1} | x_t, x_0)`` (Eq. 3): ``lambda_0 x_0 + lambda_1 x_t``, ``beta_tilde``."""
    mean = schedule.extract("posterior_mean_coef1", t, x0, x0.dim() - 1) * x0 \
        + schedule.extract("posterior_mean_coef2", t, x0, x0.dim() - 1) * xt
    return mean, schedule.extract("posterior_variance", t, x0, x0.dim() - 1)


def predict_x0_from_eps(xt, t, eps, schedule):
    """Invert Eq. 1 for ``x_0`` given the predicted noise."""
    abar = schedule.extract("alphas_cumprod", t, xt, xt.dim() - 1)
    return (xt - (1 - abar).sqrt() * eps) / abar.sqrt()


def p_losses(model, x0, schedule, t=None, noise=None, generator=None):
    """The simplified VLB (Eq. 2 reduced as in Ho et al.): ``|| eps - eps_theta(x_t, t) ||^2``.

    ``t`` is drawn uniformly from ``1..T`` when not given.
    """
    B = x0.shape[0]
    if t is None:
        t = torch.randint(1, schedule.T + 1, (B,), generator=generator, device="cpu")
    if noise is None:
        noise = torch.randn(x0.shape, generator=generator, dtype=x0.dtype, device=x0.device)
    xt = q_sample(x0, t, schedule, noise=noise)
    return ((model(xt, t.to(x0.device)) - noise) ** 2).mean()


@torch.no_grad()
def p_sample(model, xt, t, schedule, generator=None):
    """One reverse step ``x_t -> x_{t-1}``: posterior mean with ``x_0`` predicted, plus ``sqrt(beta_tilde) z``.

    Args:
        t: int, the same time for the whole batch.
    """
    tt = torch.full((xt.shape[0],), t, dtype=torch.long)
    x0_hat = predict_x0_from_eps(xt, tt, model(xt, tt.to(xt.device)), schedule)
    mean, var = q_posterior(x0_hat, xt, tt, schedule)
    if t == 1:
        return mean
    z = torch.randn(xt.shape, generator=generator, dtype=xt.dtype, device=xt.device)
    return mean + var.sqrt() * z


@torch.no_grad()
def p_sample_loop(model, shape, schedule, generator=None, dtype=torch.float32, device=None):
    """Ancestral sampling from ``x_T ~ N(0, I)`` down to ``x_0``; returns ``(B, D)``."""
    x = torch.randn(shape, generator=generator, dtype=dtype, device=device)
    for t in range(schedule.T, 0, -1):
        x = p_sample(model, x, t, schedule, generator=generator)
    return x


class ToyDenoiser(torch.nn.Module):
    """A small MLP ``eps_theta(x_t, t)`` for low-dimensional toys; ``t`` enters as sinusoidal features."""

    def __init__(self, dim=2, hidden=128, T=100, n_freq=8):
        super().__init__()
        self.T = T
        self.register_buffer("freqs", 2.0 ** torch.arange(n_freq) * torch.pi / 2)
        self.net = torch.nn.Sequential(
            torch.nn.Linear(dim + 2 * n_freq, hidden), torch.nn.SiLU(),
            torch.nn.Linear(hidden, hidden), torch.nn.SiLU(),
            torch.nn.Linear(hidden, hidden), torch.nn.SiLU(),
            torch.nn.Linear(hidden, dim))

    def forward(self, x, t):
        """``x (B, dim)``, ``t (B,)`` integer times -> predicted noise ``(B, dim)``."""
        phase = (t.to(x.dtype) / self.T)[:, None] * self.freqs.to(x.dtype)
        return self.net(torch.cat([x, phase.sin(), phase.cos()], -1))
