"""Layered-RSAC training, top to bottom: Evade and Approach recurrent SAC, the Integrated selector, the prior.

Each vector step every worker acts from its own history h_t (x_t = [obs_t, a_{t-1}], a_{-1} = 0):
Evade and Approach actors each propose a Gaussian over u, the Integrated network samples which one to
use (or the rule-based selector does, the ablation), the Prior-Policy's action is multiplied in as a
Gaussian whose std grows each step (prior.py has the exact rule), and a = tanh(u) is flown. The
transition goes to the sequence replay with all three rewards and the choice. Then, layer by layer,
each gradient step updates Evade on the evade reward, Approach on the approach reward, and the
Integrated network on the total reward after them, all from the same replayed windows.

Every `eval_every` env steps: deterministic evaluation (argmax choice, tanh of the chosen mean, no
prior) on the fixed held-out maps, a row in curves.csv and a checkpoint. The end: policy.onnx and
policy.safetensors in the run directory.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from edge.policy.observation import ACT_DIM, INPUT_DIM, OBS_DIM, ObservationSpec
from hil.errors import ConfigError
from hil.learn.nav.export import F32, layered_tensors
from hil.learn.nav.networks import Actor, Selector
from hil.learn.nav.planner import PRIOR, FieldParams, field_actions, load_field_params
from hil.learn.nav.presets import preset as get_preset
from hil.learn.nav.presets import with_env
from hil.learn.nav.prior import behaviour_action, prior_mean_u, prior_std
from hil.learn.nav.recurrent_run import RecurrentRun
from hil.learn.nav.rsac import (
    ChoiceQNet,
    ContinuousSac,
    DiscreteSac,
    LayeredPolicy,
    QNet,
    SacHyper,
    StepState,
    rule_choice,
)
from hil.learn.nav.runs import ROOT


@dataclass
class Args:
    preset: str = "paper"
    """Environment preset (hil.learn.nav.presets.PRESETS)."""
    seed: int = 1
    """Seeds torch, the workers' episodes (worker i: seed * 1000 + i) and the replay sampler."""
    steps: int = 186_000
    """Environment steps over all workers (the paper's maximum training steps)."""
    workers: int = 15
    """Parallel environment workers, stepped together in numpy (the paper's multithread scale)."""
    lr: float = 1e-4
    """Adam learning rate of every network and of log alpha (paper)."""
    batch: int = 22
    """Replayed windows per gradient step (paper's batch learning scale)."""
    gamma: float = 0.99
    """Discount factor (paper)."""
    tau: float = 0.005
    """Target networks: phi' <- (1 - tau) phi' + tau phi after every gradient step."""
    hidden: int = 128
    """LSTM width of every actor and critic. Not a paper hyper-parameter (the paper gives no widths):
    128 with a (256, 256) head, SB3 SAC's own MLP widths, against 64 with (64,), measured on `paper`
    (models/policy/MODEL_CARD.md, "Wider networks"): 90 % first at 40,005 and 45,000 env steps against
    75,000 and 80,010 on reward v1 (seeds 1, 2), at 50,010 / 50,010 / 60,000 against 120,000 / 170,010 /
    145,005 on excess20 (seeds 1-3). Training is about 3x slower per env step (BENCHMARKS.md)."""
    head: tuple[int, ...] = (256, 256)
    """Hidden layers of the MLP after each LSTM."""
    burn_in: int = 8
    """Replay window: steps that rebuild the LSTM state before the trained steps (replay.py)."""
    train_len: int = 12
    """Replay window: steps the losses use."""
    updates_per_step: int = 2
    """Gradient steps per vector step of all workers (each over batch * train_len transitions)."""
    replay_size: int = 300_000
    """Replay capacity in transitions over all workers (the whole run up to 300,000 steps is kept)."""
    learning_starts: int = 2_000
    """Env steps collected before the first gradient step."""
    init_alpha: float = 0.1
    """Initial entropy temperature of every learner."""
    smooth_approach: float = 0.2
    """lambda_T: temporal smoothness of the Approach actor's mean (rsac.py; 0: the paper's loss). Not a
    paper hyper-parameter: 0.2 on both actors, measured against 0 over seeds 1-3 (`paper`, 250,000 steps,
    models/policy/MODEL_CARD.md), flies mean extra distance ratio 0.495 against 0.779 at the same success
    (0.995 against 0.997), the orbits round goals cut to a third, 90 % reached 15,000 steps sooner."""
    smooth_evade: float = 0.2
    """lambda_T of the Evade actor. Smoothing one actor alone is worse: Approach alone at 0.5 orbited
    goals (ratio 0.657, seed 1); both at 0.5 crashed more (3.5 % collisions, ratio 0.264)."""
    selector_entropy_frac: float = 0.3
    """Integrated network's target entropy as a fraction of log 2 (eq. 15's H-bar)."""
    use_prior: bool = True
    """Combine the Prior-Policy with the behaviour (False: the no-prior ablation)."""
    prior_std0: float = 0.15
    """sigma_0: the prior's initial standard deviation (paper Table 2: 0.15; its Fig. 5 uses 0.45)."""
    prior_rate: float = 0.00005
    """kappa: growth of the prior's std per env step (paper: attenuation 0.00005)."""
    prior_gains: str = ""
    """The Prior-Policy's field gains: "" is the hand-set `planner.PRIOR`, weak on purpose as the paper's;
    a path is a `train planner` file (e.g. models/policy/planner_paper.json) for a stronger guide."""
    prior_kl: bool = False
    """Also pull both sub-actors toward the prior in their own loss (rsac.py, "prior KL": alpha KL(pi ||
    prior) in place of the entropy term), with the same sigma_p(t); False: the prior shapes only the
    behaviour, as the paper describes."""
    selector: str = "learned"
    """'learned' (the Integrated network) or 'rule' (ablation: evade when a ray < rule_evade_below)."""
    rule_evade_below: float = 0.3
    """Rule selector: the fraction of reach under which it picks Evade."""
    eval_every: int = 5_000
    """Env steps between evaluations and checkpoints (the paper's "training step")."""
    eval_maps: int = 200
    """Held-out maps of every evaluation (maps.EVAL_SEED_BASE + i)."""
    run_root: Path = ROOT
    """Where run directories go."""
    tag: str = ""
    """Appended to the run name (sweeps: e.g. sigma0.45)."""
    threads: int = 1
    """torch threads (1 leaves the other core to the rest of the machine)."""
    learner_threads: int = 1
    """Threads that run the three learners' updates of a gradient step side by side (LayeredCore.learn),
    each torch op on one core (with threads 1): 2 or 3 use the second core when it is free, and the
    weights are bit-identical to 1's; on a busy machine they gain nothing."""
    progress: bool = True
    """Show a progress bar."""
    reward: tuple[tuple[str, float], ...] = ()
    """Reward parameters changed from the preset's (NAME, VALUE) pairs: `train --reward NAME=VALUE`."""
    env: tuple[tuple[str, float], ...] = ()
    """Environment parameters changed from the preset's (NAME, VALUE) pairs: `train --env NAME=VALUE`
    (presets.with_env; e.g. the bench's ranger model: ranger_dropout_probability=0.005)."""
    reward_from: int = 0
    """Env step from which the `reward` changes apply; before it the workers are paid the preset's own
    reward (0: from the start). A curriculum: learn to reach goals first, then pay for the path."""


ALGO = "layered-rsac"


class RewardChannels(Protocol):
    """A step's three reward channels (env.StepResult per worker, swarm.env.SwarmStepResult per UAV)."""

    reward_evade: npt.NDArray[np.float64]
    reward_approach: npt.NDArray[np.float64]
    reward_total: npt.NDArray[np.float64]


def prior_target(
    b: dict[str, torch.Tensor], spec: ObservationSpec, field: FieldParams, sigma_p: float
) -> tuple[torch.Tensor, float]:
    """The Prior-Policy's Gaussian over u at every trained step of a replayed batch: (mu_p, sigma_p)."""
    steps = b["act"].shape[1]
    obs = b["x"][:, :steps, :OBS_DIM].numpy()
    actions = field_actions(obs.reshape(-1, OBS_DIM), spec, field).reshape(*obs.shape[:2], ACT_DIM)
    return prior_mean_u(torch.from_numpy(actions)), sigma_p


class LayeredArgs(Protocol):
    """The Layered-RSAC hyper-parameters the single-agent and the swarm trainers share (Args has them)."""

    lr: float
    gamma: float
    tau: float
    hidden: int
    head: tuple[int, ...]
    init_alpha: float
    smooth_approach: float
    smooth_evade: float
    selector_entropy_frac: float
    use_prior: bool
    prior_std0: float
    prior_rate: float
    selector: str
    rule_evade_below: float


def build_layered(
    args: LayeredArgs,
    in_dim: int,
    encoder: Callable[[], nn.Module] | None = None,
    critic: Callable[[], QNet] | None = None,
    choice_critic: Callable[[], ChoiceQNet] | None = None,
) -> dict[str, Any]:
    """Evade, Approach (ContinuousSac) and the Integrated network (DiscreteSac) on inputs of in_dim.

    The defaults are the single-agent networks; `encoder` makes each actor read the observation through
    its own encoder (networks.RecurrentBody), `critic` / `choice_critic` make the critics (rsac.py)."""
    a = args
    sub = SacHyper(a.lr, a.gamma, a.tau, a.hidden, a.head, -float(ACT_DIM), a.init_alpha)
    sel = replace(sub, target_entropy=a.selector_entropy_frac * math.log(2.0))
    head = list(a.head)

    def actor() -> Actor | None:
        return Actor(in_dim, ACT_DIM, a.hidden, head, encoder=encoder()) if encoder else None

    selector = Selector(in_dim, a.hidden, head, encoder=encoder(), raw_tail=ACT_DIM) if encoder else None
    return {
        "evade": ContinuousSac(in_dim, ACT_DIM, replace(sub, smooth_weight=a.smooth_evade), actor(), critic),
        "approach": ContinuousSac(
            in_dim, ACT_DIM, replace(sub, smooth_weight=a.smooth_approach), actor(), critic
        ),
        "integrated": DiscreteSac(in_dim, sel, selector, choice_critic),
    }


class LayeredCore:
    """How Layered-RSAC acts and learns over W rows of histories, for any environment (module docstring):
    the three LSTM steps, the choice, the Prior-Policy's Gaussian multiplied in, the sample; one update of
    each layer from a replayed batch; the deterministic policy and the deployable weights. The trainer
    brings the Prior-Policy: `prior_actions(obs)`, its deterministic actions [W, 2] for these rows."""

    def __init__(
        self,
        args: LayeredArgs,
        nets: dict[str, Any],
        gen: torch.Generator,
        prior_actions: Callable[[F32], F32],
        learner_threads: int = 1,
    ) -> None:
        if learner_threads not in (1, 2, 3):
            raise ConfigError(f"learner_threads {learner_threads}: expected 1, 2 or 3")
        self.args = args
        self.prior_actions = prior_actions
        self.evade: ContinuousSac = nets["evade"]
        self.approach: ContinuousSac = nets["approach"]
        self.integrated: DiscreteSac = nets["integrated"]
        self.gen = gen
        self.sigma_p = prior_std(args.prior_std0, args.prior_rate, 0)
        self.states: tuple[StepState, ...] = ()
        self.pool = ThreadPoolExecutor(learner_threads) if learner_threads > 1 else None

    def start(self, workers: int) -> None:
        self.states = tuple(StepState(self.args.hidden, workers) for _ in range(3))

    def act(self, x: torch.Tensor, obs: F32, env_steps: int) -> tuple[F32, npt.NDArray[np.int64]]:
        """One LSTM step per network from each row's history, the choice, the prior, the sample."""
        a = self.args
        st_e, st_a, st_s = self.states
        me, lse, s = self.evade.actor.dist(x, st_e.state)
        st_e.set(s)
        ma, lsa, s = self.approach.actor.dist(x, st_a.state)
        st_a.set(s)
        logits, s = self.integrated.actor.logits(x, st_s.state)
        st_s.set(s)
        if a.selector == "learned":
            probs = torch.softmax(logits[:, 0], -1)
            choice = torch.multinomial(probs, 1, generator=self.gen).squeeze(-1).numpy()
        else:
            choice = rule_choice(obs, a.rule_evade_below)
        pick_e = torch.from_numpy(choice == 0).view(-1, 1)
        mean = torch.where(pick_e, me[:, 0], ma[:, 0])
        log_std = torch.where(pick_e, lse[:, 0], lsa[:, 0])
        prior_a = torch.from_numpy(self.prior_actions(obs)) if a.use_prior else None
        self.sigma_p = prior_std(a.prior_std0, a.prior_rate, env_steps)
        action = behaviour_action(mean, log_std, prior_a, self.sigma_p, self.gen).numpy().astype(np.float32)
        return action, choice.astype(np.int64)

    def reset_rows(self, done: npt.NDArray[np.bool_]) -> None:
        for st in self.states:
            st.reset_rows(done)

    def rewards(self, step: RewardChannels) -> F32:
        """The three reward channels (evade, approach, total) on a last axis."""
        rewards = np.stack([step.reward_evade, step.reward_approach, step.reward_total], axis=-1)
        return rewards.astype(np.float32)

    def prior_target(self, b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, float] | None:
        """The prior KL's target for this batch (None: no prior KL term)."""
        return None

    def learn(self, batch: dict[str, torch.Tensor]) -> None:
        """Layer by layer: the sub-networks on their own rewards, then the Integrated network.

        The three updates share nothing but the batch (each its own networks and optimisers), so with
        `learner_threads` > 1 they run side by side on threads (torch ops release the GIL), each op on
        one core: the sub-networks' random draws are made first, in the sequential order, so the
        weights after an update are bit-identical to the sequential ones (tests)."""
        b = batch
        prior = self.prior_target(b)
        learned = self.args.selector == "learned"
        if self.pool is None:
            self.evade.update(b, b["rew"][..., 0], prior)
            self.approach.update(b, b["rew"][..., 1], prior)
            if learned:
                self.integrated.update(b, b["rew"][..., 2])
            return
        noise_e, noise_a = self.evade.draw_noise(b), self.approach.draw_noise(b)
        jobs = [
            self.pool.submit(self.evade.update, b, b["rew"][..., 0], prior, noise_e),
            self.pool.submit(self.approach.update, b, b["rew"][..., 1], prior, noise_a),
        ]
        if learned:
            jobs.append(self.pool.submit(self.integrated.update, b, b["rew"][..., 2]))
        for job in jobs:
            job.result()

    def deterministic(self) -> LayeredPolicy:
        selector = self.integrated.actor if self.args.selector == "learned" else None
        return LayeredPolicy(self.evade.actor, self.approach.actor, selector, self.args.rule_evade_below)

    @property
    def note(self) -> str:
        if self.args.selector == "learned":
            return ""
        return "trained with the rule selector; the exported selector is untrained"


class LayeredLearner(LayeredCore):
    """The single-agent trainer's learner as `RecurrentRun.train` steps it (module docstring)."""

    def __init__(self, args: Args, run: RecurrentRun, nets: dict[str, Any], prior_field: FieldParams) -> None:
        spec = run.preset.obs_spec
        super().__init__(
            args, nets, run.gen, lambda obs: field_actions(obs, spec, prior_field), args.learner_threads
        )
        self.nav_args = args
        self.spec = spec
        self.prior_field = prior_field
        self.plain_reward = with_env(get_preset(args.preset), args.env)

    def before_step(self, run: RecurrentRun) -> None:
        run.env.batch.preset = run.preset if run.env_steps >= self.nav_args.reward_from else self.plain_reward

    def prior_target(self, b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, float] | None:
        if not self.nav_args.prior_kl:
            return None
        return prior_target(b, self.spec, self.prior_field, self.sigma_p)

    def weights(self) -> tuple[str, dict[str, F32]]:
        return "layered", layered_tensors(self.evade.actor, self.approach.actor, self.integrated.actor)

    def eval_extra(self, env_steps: int) -> dict[str, float]:
        a = self.args
        sigma = prior_std(a.prior_std0, a.prior_rate, env_steps) if a.use_prior else float("nan")
        return {"prior_std": sigma}


def main(args: Args) -> Path:
    if args.learner_threads not in (1, 2, 3):
        raise ConfigError(f"learner_threads {args.learner_threads}: expected 1, 2 or 3")
    if args.reward_from < 0 or (args.reward_from > 0 and not args.reward):
        raise ConfigError(f"reward_from {args.reward_from}: expected 0, or > 0 with --reward changes")
    prior_field = load_field_params(Path(args.prior_gains), args.preset) if args.prior_gains else PRIOR
    nets: dict[str, Any] = {}

    def build() -> dict[str, Any]:
        nets.update(build_layered(args, INPUT_DIM))
        return nets

    run = RecurrentRun(ALGO, args, 3, build)
    return run.train(LayeredLearner(args, run, nets, prior_field))
