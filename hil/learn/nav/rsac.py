"""Recurrent SAC learners (a continuous sub-network, the discrete Integrated network) and their acting side.

Updates follow the paper's eqs. 12-15 on replayed windows (replay.SequenceBatch), masked to the trained
steps:

    critic (12)   J_Q = 1/2 (Q_phi_i(h_t, a_t) - y_t)^2,  y_t = r_t + gamma (1 - d_t) V_phi'(h_{t+1})
    value  (13)   V_phi'(h) = min_i Q_phi'_i(h, a') - alpha log pi(a' | h),  a' ~ pi(. | h)
    actor  (14)   J_pi = alpha log pi(a | h_t) - min_i Q_phi_i(h_t, a),  a ~ pi(. | h_t) (reparameterised)
    alpha  (15)   J(alpha) = -alpha (log pi(a | h_t) + H_target),  learnt as log alpha
    smooth        + lambda_T mean |tanh mu(h_{t+1}) - tanh mu(h_t)|^2 over consecutive trained steps, added
                  to J_pi when SacHyper.smooth_weight > 0 (CAPS' temporal term, Mysore et al. 2021: the
                  deterministic action of one step should not jump at the next; 0, the paper's form, off)
    prior KL      + alpha E_pi[-log p(u)] = alpha sum_d ((mu - mu_p)^2 + sigma^2) / (2 sigma_p^2) when the
                  update is given the Prior-Policy's N(mu_p, sigma_p^2) over u (prior.py): with it, J_pi
                  is alpha KL(pi || prior) - Q, the entropy term's uniform reference replaced by the prior
                  (KL-regularised RL with a behavioural prior), so the actor itself, not only the
                  behaviour, starts near the prior and is freed as sigma_p grows
    targets       phi' <- (1 - tau) phi' + tau phi after every update

The Integrated network is the discrete form: its policy is a softmax over {evade, approach}, its twin
critics give Q(h, k) for both k, V(h) = sum_k pi(k | h) (min_i Q'_i(h, k) - alpha log pi(k | h)).

Cost (one update at LSTM 128, head [256, 256], 22 windows of 8 + 12 steps, one core): the LSTMs' forward
and backward passes are about half of it and fixed by the window; the heads run only on the steps a loss
reads (the trained steps, and their successors for the targets: about half of a window's steps), the
actor's loss takes no gradient into the critics' weights, Adam is the fused CPU kernel and the target
update one multi-tensor call. These change float rounding only (the test against the whole-window form).

Both learners take their actor and their critics' maker as arguments (the defaults: the single-agent
LSTM networks of networks.py); a critic is anything with `seq_features(batch, steps)` and `q(features,
own action)` (`qs_seq(batch, steps)` for the Integrated network's; optionally `features_rows` /
`qs_rows(batch, steps, rows)`, the same on the given steps only), so the multi-agent trainer
(hil.learn.swarm.layered_rsac) runs these same updates with its centralised team critics.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from hil.learn.nav.networks import (
    Actor,
    ChoiceCritic,
    Critic,
    Parametrised,
    Selector,
    State,
    polyak,
    squashed_sample,
)
from hil.learn.nav.replay import SequenceBatch

F32 = npt.NDArray[np.float32]


@dataclass(frozen=True)
class SacHyper:
    lr: float
    gamma: float
    tau: float
    hidden: int
    head: tuple[int, ...]
    target_entropy: float
    init_alpha: float
    smooth_weight: float = 0.0
    """lambda_T of the temporal smoothness term (module docstring); 0 leaves J_pi as eq. 14."""


class QNet(Protocol):
    """A critic of ContinuousSac (module docstring)."""

    def seq_features(self, b: dict[str, torch.Tensor], steps: int) -> torch.Tensor: ...

    def q(self, feats: torch.Tensor, action: torch.Tensor) -> torch.Tensor: ...

    def parameters(self, recurse: bool = True) -> Iterator[nn.Parameter]: ...


class ChoiceQNet(Protocol):
    """A critic of DiscreteSac: Q(h_t, k) for both choices k over the first `steps` inputs."""

    def qs_seq(self, b: dict[str, torch.Tensor], steps: int) -> torch.Tensor: ...

    def parameters(self, recurse: bool = True) -> Iterator[nn.Parameter]: ...


_P = TypeVar("_P", bound=Parametrised)


def _frozen_copy(net: _P) -> _P:
    """A target network: a copy of net that takes no gradients."""
    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    return target


def adam(params: Iterable[nn.Parameter], lr: float) -> torch.optim.Adam:
    """The learners' optimiser: Adam with its fused CPU kernel (one pass over each tensor; about 3x less
    time than foreach, its results within float rounding of it). A resumed run keeps the kernel it was
    checkpointed with (the saved parameter groups say which)."""
    return torch.optim.Adam(params, lr=lr, fused=True)


def _descend(opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    """One gradient step of opt on loss."""
    opt.zero_grad(set_to_none=True)
    loss.backward()  # type: ignore[no-untyped-call]
    opt.step()


def _masked_mean(v: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return (v * mask).sum() / mask.sum().clamp(min=1.0)


def _trained(mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The trained steps of a window batch ([B, L] bool) and their count (at least 1, as _masked_mean's)."""
    return mask > 0, mask.sum().clamp(min=1.0)


def _successors(rows: torch.Tensor) -> torch.Tensor:
    """[B, L + 1]: the step after each of rows' steps (where a target's next state is read)."""
    return torch.cat([torch.zeros_like(rows[:, :1]), rows], dim=1)


def _and_successors(rows: torch.Tensor) -> torch.Tensor:
    """[B, L + 1]: rows' steps and the step after each (where the one actor pass is read)."""
    return torch.cat([rows, torch.zeros_like(rows[:, :1])], dim=1) | _successors(rows)


def _qs_rows(net: ChoiceQNet, b: dict[str, torch.Tensor], steps: int, rows: torch.Tensor) -> torch.Tensor:
    """net.qs_seq(b, steps)[rows], through the critic's own `qs_rows` when it has one (heads on rows)."""
    fast = getattr(net, "qs_rows", None)
    if fast is not None:
        out: torch.Tensor = fast(b, steps, rows)
        return out
    return net.qs_seq(b, steps)[rows]


def _features_rows(net: QNet, b: dict[str, torch.Tensor], steps: int, rows: torch.Tensor) -> torch.Tensor:
    """net.seq_features(b, steps)[rows], through the critic's own `features_rows` when it has one (the
    swarm's team critics: features on rows only)."""
    fast = getattr(net, "features_rows", None)
    if fast is not None:
        out: torch.Tensor = fast(b, steps, rows)
        return out
    return net.seq_features(b, steps)[rows]


@contextmanager
def _frozen(*nets: Parametrised, keep: Parametrised) -> Iterator[None]:
    """Within: these networks' parameters take no gradient (a loss that reaches only their inputs; the
    gradients it would leave on them are never used), except any they share with `keep`."""
    own = {id(p) for p in keep.parameters()}
    params = [p for net in nets for p in net.parameters() if id(p) not in own]
    flags = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, flag in zip(params, flags, strict=True):
            p.requires_grad_(flag)


class ContinuousSac(nn.Module):
    """One sub-network (Evade, Approach or plain RSAC): LSTM actor, twin LSTM critics, targets, alpha."""

    def __init__(
        self,
        in_dim: int,
        act_dim: int,
        hp: SacHyper,
        actor: Actor | None = None,
        critic: Callable[[], QNet] | None = None,
    ) -> None:
        super().__init__()
        self.hp = hp
        head = list(hp.head)
        self.actor = actor if actor is not None else Actor(in_dim, act_dim, hp.hidden, head)
        make = critic if critic is not None else lambda: Critic(in_dim, act_dim, hp.hidden, head)
        self.q1: QNet = make()
        self.q2: QNet = make()
        self.q1_t = _frozen_copy(self.q1)
        self.q2_t = _frozen_copy(self.q2)
        self.log_alpha = nn.Parameter(torch.tensor(float(np.log(hp.init_alpha))))
        self.opt_actor = adam(self.actor.parameters(), hp.lr)
        self.opt_critic = adam([*self.q1.parameters(), *self.q2.parameters()], hp.lr)
        self.opt_alpha = adam([self.log_alpha], hp.lr)

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.opt_actor, "critic": self.opt_critic, "alpha": self.opt_alpha}

    def draw_noise(self, b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The standard normal draws `update(b, ...)` makes from torch's global generator, in its order:
        the targets' next actions', then the actor loss's, each [B, L, act]."""
        shape = (*b["act"].shape[:2], self.actor.act_dim)
        return torch.randn(shape), torch.randn(shape)

    def update(
        self,
        b: dict[str, torch.Tensor],
        reward: torch.Tensor,
        prior: tuple[torch.Tensor, float] | None = None,
        noise: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> dict[str, float]:
        """One gradient step of critics, actor and alpha; prior = (mu_p [B, L, act], sigma_p) adds the
        prior KL term (module docstring). The heads run on the trained steps only. `noise`: the two
        standard normal draws of the update (`draw_noise`) made beforehand, so that updates can run
        side by side on threads; None draws them here, the same values in the same order."""
        hp = self.hp
        x, act, term, mask = b["x"], b["act"], b["term"], b["mask"]
        L = act.shape[1]
        rows, count = _trained(mask)
        alpha = self.log_alpha.exp().detach()
        # One actor pass over all L + 1 inputs: its steps 1..L give the targets' next actions (detached),
        # its steps 0..L-1 the actor loss (the LSTM is causal: the same values as two passes).
        mean_all, log_std_all, _ = self.actor.dist(x, rows=_and_successors(rows))
        eps_next, eps_new = noise if noise is not None else (None, None)
        with torch.no_grad():
            a_next, logp_next = squashed_sample(
                mean_all[:, 1:].detach(), log_std_all[:, 1:].detach(), rows, eps_next
            )
            succ = _successors(rows)
            f1t = _features_rows(self.q1_t, b, L + 1, succ)
            f2t = _features_rows(self.q2_t, b, L + 1, succ)
            q_next = torch.min(self.q1_t.q(f1t, a_next), self.q2_t.q(f2t, a_next))
            y = reward[rows] + hp.gamma * (1.0 - term[rows]) * (q_next - alpha * logp_next)
        f1 = _features_rows(self.q1, b, L, rows)
        f2 = _features_rows(self.q2, b, L, rows)
        act_t = act[rows]
        loss_q = 0.5 * ((self.q1.q(f1, act_t) - y) ** 2 + (self.q2.q(f2, act_t) - y) ** 2).sum() / count
        _descend(self.opt_critic, loss_q)

        mean, log_std = mean_all[:, :L], log_std_all[:, :L]
        a_new, logp = squashed_sample(mean, log_std, rows, eps_new)
        f1d, f2d = f1.detach(), f2.detach()
        with _frozen(self.q1, self.q2, keep=self.actor):  # the actor's loss reaches only a_new here
            q_new = torch.min(self.q1.q(f1d, a_new), self.q2.q(f2d, a_new))
        loss_pi = (alpha * logp - q_new).sum() / count
        if hp.smooth_weight > 0.0:
            step = torch.tanh(mean[:, 1:]) - torch.tanh(mean[:, :-1])
            both = mask[:, 1:] * mask[:, :-1]
            loss_pi = loss_pi + hp.smooth_weight * _masked_mean((step**2).sum(-1), both)
        if prior is not None:
            mu_p, sigma_p = prior
            cross = ((mean - mu_p) ** 2 + (2.0 * log_std).exp()) / (2.0 * sigma_p**2)
            loss_pi = loss_pi + alpha * _masked_mean(cross.sum(-1), mask)
        _descend(self.opt_actor, loss_pi)

        logp_d = logp.detach()
        loss_alpha = (-self.log_alpha.exp() * (logp_d + hp.target_entropy)).sum() / count
        _descend(self.opt_alpha, loss_alpha)
        polyak(self.q1_t, self.q1, hp.tau)
        polyak(self.q2_t, self.q2, hp.tau)
        return {
            "loss_q": float(loss_q.detach()),
            "loss_pi": float(loss_pi.detach()),
            "alpha": float(alpha),
            "entropy": float(-logp_d.sum() / count),
        }


class DiscreteSac(nn.Module):
    """The Integrated network: picks the Evade (0) or Approach (1) sub-action, trained on the total reward."""

    def __init__(
        self,
        in_dim: int,
        hp: SacHyper,
        actor: Selector | None = None,
        critic: Callable[[], ChoiceQNet] | None = None,
    ) -> None:
        super().__init__()
        self.hp = hp
        head = list(hp.head)
        self.actor = actor if actor is not None else Selector(in_dim, hp.hidden, head)
        make = critic if critic is not None else lambda: ChoiceCritic(in_dim, hp.hidden, head)
        self.q1: ChoiceQNet = make()
        self.q2: ChoiceQNet = make()
        self.q1_t = _frozen_copy(self.q1)
        self.q2_t = _frozen_copy(self.q2)
        self.log_alpha = nn.Parameter(torch.tensor(float(np.log(hp.init_alpha))))
        self.opt_actor = adam(self.actor.parameters(), hp.lr)
        self.opt_critic = adam([*self.q1.parameters(), *self.q2.parameters()], hp.lr)
        self.opt_alpha = adam([self.log_alpha], hp.lr)

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.opt_actor, "critic": self.opt_critic, "alpha": self.opt_alpha}

    def update(self, b: dict[str, torch.Tensor], reward: torch.Tensor) -> dict[str, float]:
        """One gradient step of critics, actor and alpha on the trained steps (heads on those only)."""
        hp = self.hp
        x, choice, term, mask = b["x"], b["choice"], b["term"], b["mask"]
        L = choice.shape[1]
        rows, count = _trained(mask)
        alpha = self.log_alpha.exp().detach()
        logits_all, _ = self.actor.logits(x, rows=_and_successors(rows))  # one pass, as ContinuousSac's
        with torch.no_grad():
            nxt = logits_all[:, 1:][rows].detach()
            p_next = torch.softmax(nxt, -1)
            logp_next = torch.log_softmax(nxt, -1)
            succ = _successors(rows)
            q_next = torch.min(_qs_rows(self.q1_t, b, L + 1, succ), _qs_rows(self.q2_t, b, L + 1, succ))
            v_next = (p_next * (q_next - alpha * logp_next)).sum(-1)
            y = reward[rows] + hp.gamma * (1.0 - term[rows]) * v_next
        q1s, q2s = _qs_rows(self.q1, b, L, rows), _qs_rows(self.q2, b, L, rows)
        idx = choice[rows].unsqueeze(-1)
        q1a, q2a = q1s.gather(-1, idx).squeeze(-1), q2s.gather(-1, idx).squeeze(-1)
        loss_q = 0.5 * ((q1a - y) ** 2 + (q2a - y) ** 2).sum() / count
        _descend(self.opt_critic, loss_q)

        logits = logits_all[:, :L][rows]
        p, logp = torch.softmax(logits, -1), torch.log_softmax(logits, -1)
        q_min = torch.min(q1s, q2s).detach()
        loss_pi = (p * (alpha * logp - q_min)).sum(-1).sum() / count
        _descend(self.opt_actor, loss_pi)

        neg_entropy = (p * logp).sum(-1).detach()
        loss_alpha = (-self.log_alpha.exp() * (neg_entropy + hp.target_entropy)).sum() / count
        _descend(self.opt_alpha, loss_alpha)
        polyak(self.q1_t, self.q1, hp.tau)
        polyak(self.q2_t, self.q2, hp.tau)
        return {"loss_q": float(loss_q.detach()), "loss_pi": float(loss_pi.detach()), "alpha": float(alpha)}


def batch_tensors(b: SequenceBatch) -> dict[str, torch.Tensor]:
    return {
        "x": torch.from_numpy(b.x),
        "act": torch.from_numpy(b.act),
        "rew": torch.from_numpy(b.rew),
        "term": torch.from_numpy(b.term),
        "mask": torch.from_numpy(b.mask),
        "choice": torch.from_numpy(b.choice),
    }


class StepState:
    """One LSTM's (h, c) for N workers, stepped one time step at a time, rows zeroed at episode starts."""

    def __init__(self, hidden: int, n: int) -> None:
        self.h = torch.zeros(1, n, hidden)
        self.c = torch.zeros(1, n, hidden)

    @property
    def state(self) -> State:
        return self.h, self.c

    def set(self, st: State) -> None:
        self.h, self.c = st

    def reset_rows(self, rows: npt.NDArray[np.bool_]) -> None:
        if np.any(rows):
            keep = torch.from_numpy(~rows).float().view(1, -1, 1)
            self.h = self.h * keep
            self.c = self.c * keep


def rule_choice(obs: F32, evade_below_frac: float) -> npt.NDArray[np.int64]:
    """The ablation's rule-based selector: Evade (0) when any ray reads under this fraction of reach."""
    return np.where(obs[:, :9].min(axis=1) < evade_below_frac, 0, 1).astype(np.int64)


class LayeredPolicy:
    """Deterministic Layered-RSAC over N envs (BatchPolicy): argmax choice, tanh of the chosen mean."""

    def __init__(
        self, evade: Actor, approach: Actor, selector: Selector | None, rule_below_frac: float | None = None
    ) -> None:
        self.evade, self.approach, self.selector = evade, approach, selector
        self.rule_below_frac = rule_below_frac
        self.n = 0

    def reset(self, n: int) -> None:
        self.n = n
        hid = self.evade.hidden
        self.se, self.sa = StepState(hid, n), StepState(hid, n)
        self.ss = StepState(self.selector.hidden if self.selector else hid, n)
        self.prev = np.zeros((n, 2), np.float32)

    @torch.no_grad()
    def act(self, obs: F32) -> F32:
        x = torch.from_numpy(np.concatenate([obs, self.prev], axis=1)).unsqueeze(1)
        me, _, st_e = self.evade.dist(x, self.se.state)
        ma, _, st_a = self.approach.dist(x, self.sa.state)
        self.se.set(st_e)
        self.sa.set(st_a)
        if self.selector is not None:
            logits, st_s = self.selector.logits(x, self.ss.state)
            self.ss.set(st_s)
            choice = logits[:, 0].argmax(-1).numpy()
        else:
            choice = rule_choice(obs, self.rule_below_frac or 0.3)
        mean = torch.where(torch.from_numpy(choice == 0).view(-1, 1), me[:, 0], ma[:, 0])
        a = torch.tanh(mean).numpy().astype(np.float32)
        self.prev = a
        return a


class SinglePolicy:
    """Deterministic plain RSAC over N envs (BatchPolicy)."""

    def __init__(self, actor: Actor) -> None:
        self.actor = actor

    def reset(self, n: int) -> None:
        self.s = StepState(self.actor.hidden, n)
        self.prev = np.zeros((n, 2), np.float32)

    @torch.no_grad()
    def act(self, obs: F32) -> F32:
        x = torch.from_numpy(np.concatenate([obs, self.prev], axis=1)).unsqueeze(1)
        mean, _, st = self.actor.dist(x, self.s.state)
        self.s.set(st)
        a = torch.tanh(mean[:, 0]).numpy().astype(np.float32)
        self.prev = a
        return a


def module_tensors(prefix: str, module: nn.Module) -> dict[str, torch.Tensor]:
    return {f"{prefix}.{k}": v.detach().clone().contiguous() for k, v in module.state_dict().items()}


def load_module_tensors(prefix: str, module: nn.Module, tensors: dict[str, torch.Tensor]) -> None:
    sd = {k[len(prefix) + 1 :]: v for k, v in tensors.items() if k.startswith(prefix + ".")}
    module.load_state_dict(sd)


def state_dict_tensors(prefix: str, sd: dict[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """An optimiser's state dict as flat tensors plus its JSON-able rest (param groups), for safetensors."""
    tensors: dict[str, torch.Tensor] = {}
    for pid, st in sd["state"].items():
        for key, value in st.items():
            tensors[f"{prefix}.{pid}.{key}"] = torch.as_tensor(value).detach().clone().contiguous()
    return tensors, {"param_groups": sd["param_groups"], "state_ids": list(sd["state"].keys())}


def tensors_state_dict(prefix: str, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> dict[str, Any]:
    """The inverse of state_dict_tensors."""
    state: dict[int, dict[str, torch.Tensor]] = {}
    for pid in meta["state_ids"]:
        pre = f"{prefix}.{pid}."
        state[int(pid)] = {k[len(pre) :]: v for k, v in tensors.items() if k.startswith(pre)}
    return {"state": state, "param_groups": meta["param_groups"]}


def learners_checkpoint(learners: Mapping[str, nn.Module]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Every learner's networks (targets and log alpha included) and optimiser states, as flat tensors."""
    tensors: dict[str, torch.Tensor] = {}
    meta: dict[str, Any] = {}
    for name, mod in learners.items():
        tensors.update(module_tensors(name, mod))
        opts = mod.optimizers() if isinstance(mod, ContinuousSac | DiscreteSac) else {}
        for oname, opt in opts.items():
            t, m = state_dict_tensors(f"opt.{name}.{oname}", opt.state_dict())
            tensors.update(t)
            meta[f"{name}.{oname}"] = m
    return tensors, meta


def restore_learners(
    learners: Mapping[str, nn.Module], tensors: dict[str, torch.Tensor], meta: dict[str, Any]
) -> None:
    for name, mod in learners.items():
        load_module_tensors(name, mod, tensors)
        opts = mod.optimizers() if isinstance(mod, ContinuousSac | DiscreteSac) else {}
        for oname, opt in opts.items():
            opt.load_state_dict(tensors_state_dict(f"opt.{name}.{oname}", tensors, meta[f"{name}.{oname}"]))


def rng_tensors(generator: torch.Generator) -> dict[str, torch.Tensor]:
    return {"rng.torch": torch.get_rng_state(), "rng.generator": generator.get_state()}


def restore_rng(generator: torch.Generator, tensors: dict[str, torch.Tensor]) -> None:
    torch.set_rng_state(tensors["rng.torch"])
    generator.set_state(tensors["rng.generator"])
