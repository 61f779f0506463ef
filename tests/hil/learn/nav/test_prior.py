"""The Prior-Policy's rule: sigma_p = sigma_0 + kappa t, the behaviour the product of the two Gaussians."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hil.learn.nav.prior import behaviour_action, prior_mean_u, prior_std, product_of_gaussians


def test_the_prior_std_starts_at_sigma0_and_grows_by_the_rate_per_env_step():
    assert prior_std(0.15, 0.00005, 0) == 0.15
    assert prior_std(0.15, 0.00005, 186_000) == pytest.approx(0.15 + 9.3)
    assert prior_std(0.45, 0.00005, 10_000) == pytest.approx(0.95)


def test_the_product_of_gaussians_is_the_renormalised_pointwise_product():
    ma, sa, mb, sb = 0.7, 0.4, -0.3, 0.9
    m, s = product_of_gaussians(*(torch.tensor([v]) for v in (ma, sa, mb, sb)))
    u = np.linspace(-6, 6, 200_001)
    pdf = np.exp(-0.5 * ((u - ma) / sa) ** 2) * np.exp(-0.5 * ((u - mb) / sb) ** 2)
    pdf /= np.trapezoid(pdf, u)
    mean = np.trapezoid(u * pdf, u)
    std = np.sqrt(np.trapezoid((u - mean) ** 2 * pdf, u))
    assert float(m) == pytest.approx(mean, abs=1e-6) and float(s) == pytest.approx(std, abs=1e-6)


def test_a_narrow_prior_dominates_and_a_wide_one_fades():
    mean_pi = torch.zeros(20_000, 2)
    log_std_pi = torch.zeros(20_000, 2)  # sigma_pi = 1
    prior = torch.full((20_000, 2), 0.8)
    g = torch.Generator().manual_seed(0)
    early = behaviour_action(mean_pi, log_std_pi, prior, 0.15, g)
    late = behaviour_action(mean_pi, log_std_pi, prior, 9.45, g)
    # Early the behaviour's u is near atanh(0.8) (weight 1 / (1 + 0.15^2) ~ 0.98 on the prior).
    assert float(torch.atanh(early.clamp(-0.999, 0.999)).mean()) == pytest.approx(
        0.98 * float(prior_mean_u(prior[0, 0])), abs=0.02
    )
    assert float(late.mean()) == pytest.approx(0.0, abs=0.03)
    # Without a prior the behaviour is the policy's own squashed Gaussian.
    alone = behaviour_action(mean_pi + 0.5, log_std_pi - 3.0, None, 0.0, g)
    assert float(alone.mean()) == pytest.approx(float(np.tanh(0.5)), abs=0.01)
