"""The recurrent SAC learner's losses, checked against values computed by hand from the same networks."""

from __future__ import annotations

import torch

from hil.learn.nav.rsac import ContinuousSac, SacHyper


def _batch(seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    b, steps, in_dim = 4, 6, 15
    mask = torch.ones(b, steps)
    mask[0, :2] = 0.0  # a burn-in
    mask[1, 4:] = 0.0  # an episode that ended inside the window
    return {
        "x": 3.0 * torch.randn(b, steps + 1, in_dim, generator=g),
        "act": torch.rand(b, steps, 2, generator=g) * 2 - 1,
        "rew": torch.randn(b, steps, 3, generator=g),
        "term": torch.zeros(b, steps),
        "mask": mask,
    }


def _learner(smooth: float) -> ContinuousSac:
    torch.manual_seed(3)
    return ContinuousSac(15, 2, SacHyper(1e-4, 0.99, 0.005, 16, (16,), -2.0, 0.1, smooth_weight=smooth))


def test_the_smoothness_term_adds_lambda_times_the_mean_squared_step_of_the_deterministic_action():
    b = _batch(0)
    plain, smooth = _learner(0.0), _learner(0.5)
    steps = b["act"].shape[1]
    with torch.no_grad():
        mean, _, _ = plain.actor.dist(b["x"][:, :steps])
    a = torch.tanh(mean)
    both = b["mask"][:, 1:] * b["mask"][:, :-1]
    jump = (((a[:, 1:] - a[:, :-1]) ** 2).sum(-1) * both).sum() / both.sum()

    torch.manual_seed(7)
    loss_plain = plain.update(b, b["rew"][..., 1])["loss_pi"]
    torch.manual_seed(7)
    loss_smooth = smooth.update(b, b["rew"][..., 1])["loss_pi"]

    assert float(jump) > 1e-3
    assert abs((loss_smooth - loss_plain) - 0.5 * float(jump)) < 1e-6


def test_the_smoothness_term_makes_the_actor_steadier_step_to_step():
    b = _batch(1)

    def jump_after(learner: ContinuousSac) -> float:
        torch.manual_seed(11)
        for _ in range(30):
            learner.update(b, b["rew"][..., 1])
        with torch.no_grad():
            mean, _, _ = learner.actor.dist(b["x"][:, :6])
        return float((torch.tanh(mean[:, 1:]) - torch.tanh(mean[:, :-1])).pow(2).sum(-1).mean())

    assert jump_after(_learner(5.0)) < 0.8 * jump_after(_learner(0.0))


def _prior(b: dict[str, torch.Tensor], sigma_p: float) -> tuple[torch.Tensor, float]:
    steps = b["act"].shape[1]
    g = torch.Generator().manual_seed(5)
    return 0.8 * torch.randn(b["x"].shape[0], steps, 2, generator=g), sigma_p


def test_the_prior_kl_term_adds_alpha_times_the_cross_entropy_of_the_policy_under_the_prior():
    b = _batch(2)
    mu_p, sigma_p = _prior(b, 0.4)
    plain, guided = _learner(0.0), _learner(0.0)
    steps = b["act"].shape[1]
    with torch.no_grad():
        mean, log_std, _ = plain.actor.dist(b["x"][:, :steps])
    # E_pi[-log N(u; mu_p, sigma_p)] less its constant: sum_d ((mu - mu_p)^2 + sigma^2) / 2 sigma_p^2
    cross = (((mean - mu_p) ** 2 + log_std.exp() ** 2) / (2 * sigma_p**2)).sum(-1)
    expected = 0.1 * float((cross * b["mask"]).sum() / b["mask"].sum())  # alpha starts at 0.1

    torch.manual_seed(7)
    loss_plain = plain.update(b, b["rew"][..., 1])["loss_pi"]
    torch.manual_seed(7)
    loss_guided = guided.update(b, b["rew"][..., 1], (mu_p, sigma_p))["loss_pi"]

    assert expected > 0.1
    assert abs((loss_guided - loss_plain) - expected) < 1e-5


def test_the_prior_kl_term_draws_the_actor_to_the_prior_and_a_wide_prior_hardly_at_all():
    b = _batch(3)
    steps = b["act"].shape[1]

    def distance_after(sigma_p: float | None) -> float:
        learner = _learner(0.0)
        learner.opt_actor = torch.optim.Adam(learner.actor.parameters(), lr=3e-3)
        mu_p, _ = _prior(b, 1.0)
        torch.manual_seed(11)
        for _ in range(40):
            learner.update(b, b["rew"][..., 1], None if sigma_p is None else (mu_p, sigma_p))
        with torch.no_grad():
            mean, _, _ = learner.actor.dist(b["x"][:, :steps])
        return float((mean - mu_p).pow(2).sum(-1).mean())

    alone, narrow, wide = distance_after(None), distance_after(0.15), distance_after(50.0)
    assert narrow < 0.5 * alone
    assert abs(wide - alone) < 0.05 * alone
