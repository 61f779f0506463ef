"""The recurrent SAC learners' losses, checked against values computed by hand from the same networks, and
the faster forms of an update (heads on the trained steps, learners side by side) against the plain ones."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from hil.errors import ConfigError
from hil.learn.nav import train_layered_rsac
from hil.learn.nav.networks import polyak, squash_log_prob
from hil.learn.nav.rsac import ContinuousSac, DiscreteSac, SacHyper, learners_checkpoint, restore_learners
from hil.learn.nav.train_layered_rsac import LayeredCore, build_layered

torch.set_num_threads(1)  # the trainers' setting; two threads of tiny ops crawl on a shared 2-core machine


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


def _reference_continuous(
    learner: ContinuousSac,
    b: dict[str, torch.Tensor],
    reward: torch.Tensor,
    prior: tuple[torch.Tensor, float] | None,
    noise: tuple[torch.Tensor, torch.Tensor],
) -> dict[str, float]:
    """ContinuousSac.update written over every step of the window and masked (eqs. 12-15 as the module
    docstring states them), heads on all steps, the critics' gradients from the actor loss kept."""
    hp, mask, act, term = learner.hp, b["mask"], b["act"], b["term"]
    steps = act.shape[1]

    def mm(v: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        return (v * m).sum() / m.sum().clamp(min=1.0)

    alpha = learner.log_alpha.exp().detach()
    mean_all, log_std_all, _ = learner.actor.dist(b["x"])
    with torch.no_grad():
        m1, s1 = mean_all[:, 1:], log_std_all[:, 1:]
        a_next, logp_next = squash_log_prob(m1 + s1.exp() * noise[0], m1, s1)
        q_next = torch.min(
            learner.q1_t.q(learner.q1_t.seq_features(b, steps + 1)[:, 1:], a_next),
            learner.q2_t.q(learner.q2_t.seq_features(b, steps + 1)[:, 1:], a_next),
        )
        y = reward + hp.gamma * (1.0 - term) * (q_next - alpha * logp_next)
    f1, f2 = learner.q1.seq_features(b, steps), learner.q2.seq_features(b, steps)
    loss_q = 0.5 * mm((learner.q1.q(f1, act) - y) ** 2 + (learner.q2.q(f2, act) - y) ** 2, mask)
    learner.opt_critic.zero_grad()
    loss_q.backward()
    learner.opt_critic.step()
    mean, log_std = mean_all[:, :steps], log_std_all[:, :steps]
    a_new, logp = squash_log_prob(mean + log_std.exp() * noise[1], mean, log_std)
    q_new = torch.min(learner.q1.q(f1.detach(), a_new), learner.q2.q(f2.detach(), a_new))
    loss_pi = mm(alpha * logp - q_new, mask)
    if hp.smooth_weight > 0.0:
        jump = ((torch.tanh(mean[:, 1:]) - torch.tanh(mean[:, :-1])) ** 2).sum(-1)
        loss_pi = loss_pi + hp.smooth_weight * mm(jump, mask[:, 1:] * mask[:, :-1])
    if prior is not None:
        cross = ((mean - prior[0]) ** 2 + (2.0 * log_std).exp()) / (2.0 * prior[1] ** 2)
        loss_pi = loss_pi + alpha * mm(cross.sum(-1), mask)
    learner.opt_actor.zero_grad()
    loss_pi.backward()
    learner.opt_actor.step()
    loss_alpha = mm(-learner.log_alpha.exp() * (logp.detach() + hp.target_entropy), mask)
    learner.opt_alpha.zero_grad()
    loss_alpha.backward()
    learner.opt_alpha.step()
    polyak(learner.q1_t, learner.q1, hp.tau)
    polyak(learner.q2_t, learner.q2, hp.tau)
    return {
        "loss_q": float(loss_q.detach()),
        "loss_pi": float(loss_pi.detach()),
        "entropy": float(-mm(logp.detach(), mask)),
    }


def _reference_discrete(
    learner: DiscreteSac, b: dict[str, torch.Tensor], reward: torch.Tensor
) -> dict[str, float]:
    """DiscreteSac.update over every step of the window, masked."""
    hp, mask, choice, term = learner.hp, b["mask"], b["choice"], b["term"]
    steps = choice.shape[1]

    def mm(v: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        return (v * m).sum() / m.sum().clamp(min=1.0)

    alpha = learner.log_alpha.exp().detach()
    logits_all, _ = learner.actor.logits(b["x"])
    with torch.no_grad():
        nxt = logits_all[:, 1:]
        q_next = torch.min(learner.q1_t.qs_seq(b, steps + 1), learner.q2_t.qs_seq(b, steps + 1))[:, 1:]
        v_next = (torch.softmax(nxt, -1) * (q_next - alpha * torch.log_softmax(nxt, -1))).sum(-1)
        y = reward + hp.gamma * (1.0 - term) * v_next
    q1s, q2s = learner.q1.qs_seq(b, steps), learner.q2.qs_seq(b, steps)
    idx = choice.unsqueeze(-1)
    loss_q = 0.5 * mm(
        (q1s.gather(-1, idx).squeeze(-1) - y) ** 2 + (q2s.gather(-1, idx).squeeze(-1) - y) ** 2, mask
    )
    learner.opt_critic.zero_grad()
    loss_q.backward()
    learner.opt_critic.step()
    logits = logits_all[:, :steps]
    p, logp = torch.softmax(logits, -1), torch.log_softmax(logits, -1)
    loss_pi = mm((p * (alpha * logp - torch.min(q1s, q2s).detach())).sum(-1), mask)
    learner.opt_actor.zero_grad()
    loss_pi.backward()
    learner.opt_actor.step()
    loss_alpha = mm(-learner.log_alpha.exp() * ((p * logp).sum(-1).detach() + hp.target_entropy), mask)
    learner.opt_alpha.zero_grad()
    loss_alpha.backward()
    learner.opt_alpha.step()
    polyak(learner.q1_t, learner.q1, hp.tau)
    polyak(learner.q2_t, learner.q2, hp.tau)
    return {"loss_q": float(loss_q.detach()), "loss_pi": float(loss_pi.detach())}


def _close(a: torch.nn.Module, b: torch.nn.Module, tol: float) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.allclose(sa[k], sb[k], rtol=0.0, atol=tol), k


def test_an_update_on_the_trained_steps_only_equals_the_update_over_the_whole_window():
    """The heads run only where a loss reads (trained steps, their successors): the same losses and, after
    three updates, the same weights as the masked whole-window form, to float rounding."""
    b = _batch(4)
    b["term"][2, 5] = 1.0
    b["choice"] = torch.randint(0, 2, b["term"].shape, generator=torch.Generator().manual_seed(1))
    mu_p, sigma_p = _prior(b, 0.5)
    for smooth, prior in [(0.5, None), (0.0, (mu_p, sigma_p))]:
        fast, ref = _learner(smooth), _learner(smooth)
        for _ in range(3):
            noise = fast.draw_noise(b)
            got = fast.update(b, b["rew"][..., 0], prior, noise)
            want = _reference_continuous(ref, b, b["rew"][..., 0], prior, noise)
            for key, value in want.items():
                assert abs(got[key] - value) < 1e-6 * max(1.0, abs(value)), key
        _close(fast, ref, 1e-6)
    torch.manual_seed(3)
    hp = SacHyper(1e-4, 0.99, 0.005, 16, (16,), 0.2, 0.1)
    fast_d = DiscreteSac(15, hp)
    torch.manual_seed(3)
    ref_d = DiscreteSac(15, hp)
    for _ in range(3):
        got = fast_d.update(b, b["rew"][..., 2])
        want = _reference_discrete(ref_d, b, b["rew"][..., 2])
        for key, value in want.items():
            assert abs(got[key] - value) < 1e-6 * max(1.0, abs(value)), key
    _close(fast_d, ref_d, 1e-6)


def test_pre_drawn_noise_is_the_noise_an_update_draws_itself():
    b = _batch(5)
    own, given = _learner(0.2), _learner(0.2)
    torch.manual_seed(9)
    own.update(b, b["rew"][..., 0])
    after_own = torch.randn(3)
    torch.manual_seed(9)
    given.update(b, b["rew"][..., 0], None, given.draw_noise(b))
    assert torch.equal(after_own, torch.randn(3))  # the same draws from the global generator
    sa, sb = own.state_dict(), given.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def _core(threads: int, selector: str = "learned") -> tuple[LayeredCore, dict[str, torch.nn.Module]]:
    args = replace(train_layered_rsac.Args(), hidden=16, head=(16,), selector=selector)
    torch.manual_seed(2)
    nets = build_layered(args, 15)
    core = LayeredCore(args, nets, torch.Generator().manual_seed(2), lambda o: o[:, :2], threads)
    return core, nets


@pytest.mark.parametrize("selector", ["learned", "rule"])
def test_the_three_learners_updated_side_by_side_end_bit_identical_to_one_after_another(selector: str):
    b = _batch(6)
    b["choice"] = torch.randint(0, 2, b["term"].shape, generator=torch.Generator().manual_seed(3))
    weights = []
    for threads in (1, 3, 2):
        core, nets = _core(threads, selector)
        torch.manual_seed(8)
        for _ in range(3):
            core.learn(b)
        weights.append({f"{n}.{k}": v.clone() for n, m in nets.items() for k, v in m.state_dict().items()})
        weights[-1]["next draw"] = torch.randn(4)  # the global generator left where one thread leaves it
    assert weights[0].keys() == weights[1].keys() == weights[2].keys()
    for k in weights[0]:
        assert torch.equal(weights[0][k], weights[1][k]) and torch.equal(weights[0][k], weights[2][k]), k


def test_a_learner_thread_count_other_than_1_2_3_is_refused_by_name(tmp_path: Path):
    for bad in (0, 4):
        with pytest.raises(ConfigError, match=f"learner_threads {bad}: expected 1, 2 or 3"):
            _core(bad)
        with pytest.raises(ConfigError, match=f"learner_threads {bad}"):
            train_layered_rsac.main(train_layered_rsac.Args(learner_threads=bad, run_root=tmp_path))
    assert not any(tmp_path.iterdir())  # refused before a run directory was made


def test_a_checkpoint_round_trip_of_the_learners_goes_on_to_bit_identical_weights():
    """Weights, targets, log alpha and the fused Adam states restore exactly: updates after a restore
    into fresh learners give the weights of updates without one."""
    b = _batch(7)
    b["choice"] = torch.randint(0, 2, b["term"].shape, generator=torch.Generator().manual_seed(4))
    core, nets = _core(1)
    torch.manual_seed(8)
    core.learn(b)
    tensors, meta = learners_checkpoint(nets)
    tensors = {k: v.clone() for k, v in tensors.items()}
    fresh, fresh_nets = _core(1)
    torch.manual_seed(0)
    for m in fresh_nets.values():  # other weights before the restore
        for p in m.parameters():
            p.data.normal_()
    restore_learners(fresh_nets, tensors, json.loads(json.dumps(meta)))  # the meta goes through JSON
    for c in (core, fresh):
        torch.manual_seed(9)
        for _ in range(2):
            c.learn(b)
    for name in nets:
        sa, sb = nets[name].state_dict(), fresh_nets[name].state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa), name
        for oname, opt in nets[name].optimizers().items():
            other = fresh_nets[name].optimizers()[oname].state_dict()["state"]
            for pid, st in opt.state_dict()["state"].items():
                assert all(torch.equal(v, other[pid][key]) for key, v in st.items()), (name, oname)
