"""The Prior-Policy's share of the behaviour action: a product of Gaussians whose prior std grows each step.

The exact rule. At env step t (counted over all workers since the run began) the prior's standard
deviation is

    sigma_p(t) = sigma_0 + kappa * t            (paper: sigma_0 = 0.15, kappa = 0.00005 per step)

The learned policy proposes u ~ N(mu_pi, sigma_pi^2) per action dimension (a = tanh(u)); the prior's
action a_p in [-1, 1] becomes the Gaussian N(mu_p, sigma_p^2) over u with mu_p = atanh(clip(a_p, -0.99,
0.99)). The behaviour draws u from their product, renormalised:

    1 / sigma^2 = 1 / sigma_pi^2 + 1 / sigma_p^2
    mu          = sigma^2 * (mu_pi / sigma_pi^2 + mu_p / sigma_p^2)

and acts a = tanh(u). The prior's weight in mu is sigma^2 / sigma_p^2 = sigma_pi^2 / (sigma_pi^2 +
sigma_p^2): near 1 at the start (sigma_p = 0.15 beside an untrained sigma_pi near 1), below 1% once
sigma_p has grown to 10 sigma_pi (with sigma_pi = 0.5: t = 97,000 steps). Evaluation never uses the prior.
"""

from __future__ import annotations

import torch

PRIOR_ACTION_CLIP = 0.99


def prior_std(sigma_0: float, kappa: float, env_steps: int) -> float:
    """sigma_p(t) = sigma_0 + kappa * t."""
    return sigma_0 + kappa * env_steps


def product_of_gaussians(
    mean_a: torch.Tensor, std_a: torch.Tensor, mean_b: torch.Tensor, std_b: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std of N(mean_a, std_a^2) * N(mean_b, std_b^2), renormalised (elementwise)."""
    pa, pb = std_a.pow(-2), std_b.pow(-2)
    var = 1.0 / (pa + pb)
    return var * (mean_a * pa + mean_b * pb), var.sqrt()


def prior_mean_u(prior_action: torch.Tensor) -> torch.Tensor:
    """The prior's action in u space (before the tanh)."""
    return torch.atanh(prior_action.clamp(-PRIOR_ACTION_CLIP, PRIOR_ACTION_CLIP))


def behaviour_action(
    mean_pi: torch.Tensor,
    log_std_pi: torch.Tensor,
    prior_action: torch.Tensor | None,
    sigma_p: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """a = tanh(u), u drawn from the policy's Gaussian times the prior's (or the policy's alone)."""
    mean, std = mean_pi, log_std_pi.exp()
    if prior_action is not None:
        mean, std = product_of_gaussians(mean, std, prior_mean_u(prior_action), torch.full_like(std, sigma_p))
    noise = torch.randn(mean.shape, generator=generator)
    return torch.tanh(mean + std * noise)
