"""The swarm navigation env: PettingZoo API, seeds, collisions, targets, noisy joint state, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from edge.policy.joint_state import read_peer_slots
from edge.policy.observation import N_RAYS
from hil.errors import ConfigError
from hil.learn.swarm.env import SwarmBatch, SwarmEpisode, VecSwarmEnv, generate_swarm_episode, obs_dim
from hil.learn.swarm.parallel import SwarmParallelEnv
from hil.learn.swarm.presets import SWARM_PAPER, SWARM_QUAD, PeerNoise
from hil.sim.radio import RADIO_QUAD

EXACT = PeerNoise(
    position_sigma_m=0.0,
    position_tau_s=1.0,
    velocity_sigma_mps=0.0,
    delivery_probability=1.0,
    sigma_growth_mps=0.0,
)


def _open_field(sp, starts, targets, headings) -> SwarmEpisode:
    """A hand-made episode on the preset's layout with every obstacle left out."""
    base = generate_swarm_episode(sp, 0)
    return SwarmEpisode(
        0,
        base.centers_ne_m,
        base.radii_m,
        np.zeros_like(base.present),
        np.asarray(starts, dtype=np.float64),
        np.asarray(targets, dtype=np.float64),
        np.asarray(headings, dtype=np.float64),
    )


def test_parallel_api() -> None:
    parallel_api_test(SwarmParallelEnv(SWARM_QUAD), num_cycles=300)
    parallel_api_test(SwarmParallelEnv(dataclasses.replace(SWARM_PAPER.with_agents(2))), num_cycles=300)


def _roll(seed: int, steps: int = 60) -> list[np.ndarray]:
    env = VecSwarmEnv(SWARM_QUAD, 3, seed=seed)
    out = [env.reset()]
    rng = np.random.default_rng(1)
    for _ in range(steps):
        a = rng.uniform(-1, 1, (3, 4, 2))
        a[..., 1] = np.abs(a[..., 1])
        r = env.step(a)
        out += [r.obs, r.reward_total, r.done.astype(float)]
    return out


def test_seeded_runs_repeat_exactly_and_seeds_differ() -> None:
    a, b, c = _roll(4), _roll(4), _roll(5)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))
    e1, e2 = SwarmParallelEnv(SWARM_QUAD), SwarmParallelEnv(SWARM_QUAD)
    o1, _ = e1.reset(seed=9)
    o2, _ = e2.reset(seed=9)
    assert all(np.array_equal(o1[k], o2[k]) for k in o1)


def test_episodes_keep_starts_and_targets_apart() -> None:
    for seed in range(20):
        ep = generate_swarm_episode(SWARM_PAPER, seed)
        pts = np.concatenate([ep.starts_ne_m, ep.targets_ne_m])
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
        assert d.min() >= SWARM_PAPER.min_start_separation_m
    assert np.array_equal(
        generate_swarm_episode(SWARM_PAPER, 3).starts_ne_m, generate_swarm_episode(SWARM_PAPER, 3).starts_ne_m
    )


def test_a_collision_ends_the_episode_for_both_and_is_penalised() -> None:
    sp = dataclasses.replace(SWARM_QUAD, n_agents=3, noise=EXACT)
    env = SwarmParallelEnv(sp)
    env.reset(seed=0)
    # UAVs 0 and 1 head at each other 6 m apart; UAV 2 flies away from them, its target ahead.
    ep = _open_field(
        sp, [(0, -3), (0, 3), (-15, 0)], [(15, 15), (-15, 15), (-15, -15)], [np.pi / 2, -np.pi / 2, np.pi]
    )
    env.batch.load(0, ep)
    env.agents = list(env.possible_agents)
    for _ in range(40):
        _, rew, term, _trunc, info = env.step({a: np.array([0.0, 1.0]) for a in env.agents})
        if term.get("uav_0"):
            break
    assert term["uav_0"] and term["uav_1"] and not term["uav_2"]
    assert info["uav_0"]["peer_collision"] and info["uav_1"]["peer_collision"]
    assert not info["uav_2"]["peer_collision"]
    assert rew["uav_0"] <= -sp.reward.peer_collision_penalty and rew["uav_2"] > -1.0
    assert env.agents == ["uav_2"]
    # The crashed UAVs left the world: UAV 2's joint state has no peers any more.
    spec = sp.joint_spec
    last = env.batch.joint[0, 2, -1]
    assert read_peer_slots(last, spec) == []


def test_targets_go_one_to_a_uav_and_the_taker_parks() -> None:
    sp = dataclasses.replace(SWARM_QUAD, n_agents=2, noise=EXACT)
    b = SwarmBatch(sp, 1)
    # Both UAVs fly north at the same target; UAV 1 is ahead and takes it, UAV 0 flies on.
    b.load(0, _open_field(sp, [(-10, 0), (-6, 0.5)], [(0, 0), (-15, -15)], [0.0, 0.0]))
    took_by = None
    for _ in range(60):
        r = b.advance(np.tile([0.0, 1.0], (1, 2, 1)))
        if r.took_target.any():
            took_by = int(np.flatnonzero(r.took_target[0])[0])
            break
    assert took_by == 1 and r.targets_taken[0] == 1 and not r.done[0]
    assert r.reward_approach[0, 1] > sp.nav.reward.success_reward - 1.0
    parked = b.nav.pos[1].copy()
    assert np.hypot(*parked) == pytest.approx(sp.nav.success_radius_m, abs=1e-6)
    for _ in range(3):
        r = b.advance(np.tile([0.0, 1.0], (1, 2, 1)))
        assert not r.took_target[0, 0]  # the taken target is not UAV 0's to take
    assert np.array_equal(b.nav.pos[1], parked) and b.parked[0, 1] and not r.acting[0, 1]


def test_team_success_when_every_target_is_taken() -> None:
    sp = dataclasses.replace(SWARM_QUAD, n_agents=2, noise=EXACT)
    b = SwarmBatch(sp, 1)
    b.load(0, _open_field(sp, [(-10, -5), (-10, 5)], [(-4, -5), (-4, 5)], [0.0, 0.0]))
    for _ in range(40):
        r = b.advance(np.tile([0.0, 1.0], (1, 2, 1)))
        if r.done[0]:
            break
    assert r.done[0] and r.team_success[0] and r.targets_taken[0] == 2


def test_joint_state_comes_from_noisy_tracks_not_the_truth() -> None:
    def peer_errors(sp) -> float:
        b = SwarmBatch(sp, 1, track_seed=3)
        b.load(0, _open_field(sp, [(-5, -2), (-5, 2)], [(10, -10), (10, 10)], [0.0, 0.0]))
        errs = []
        for _ in range(10):
            b.advance(np.tile([0.0, 0.5], (1, 2, 1)))
            slot = read_peer_slots(b.joint[0, 0, -1], sp.joint_spec)[0]
            truth = np.hypot(*(b.nav.pos[1] - b.nav.pos[0]))
            errs.append(abs(slot.range_m - truth))
        return float(np.mean(errs))

    exact = dataclasses.replace(SWARM_QUAD, n_agents=2, noise=EXACT)
    assert peer_errors(exact) < 1e-3
    assert peer_errors(dataclasses.replace(SWARM_QUAD, n_agents=2)) > 0.05


def test_observation_layout_and_radio_history() -> None:
    sp = dataclasses.replace(
        SWARM_QUAD, nav=dataclasses.replace(SWARM_QUAD.nav, radio=RADIO_QUAD, radio_history=3)
    )
    env = VecSwarmEnv(sp, 2, seed=0)
    obs = env.reset()
    spec = sp.joint_spec
    assert obs.shape == (2, 4, N_RAYS + 1 + 3 + spec.history * spec.step_dim) == (2, 4, obs_dim(sp))
    r = env.step(np.zeros((2, 4, 2)))
    assert r.obs.shape == obs.shape and r.outage.shape == (2, 4)


def test_bad_input_is_named() -> None:
    env = VecSwarmEnv(SWARM_QUAD, 2, seed=0)
    env.reset()
    with pytest.raises(ConfigError, match="actions of shape"):
        env.step(np.zeros((2, 3, 2)))
    a = np.zeros((2, 4, 2))
    a[1, 2, 0] = np.nan
    with pytest.raises(ConfigError, match="UAV 2 in env 1"):
        env.step(a)
    p = SwarmParallelEnv(SWARM_QUAD)
    p.reset(seed=0)
    acts = {a: np.zeros(2) for a in p.agents}
    with pytest.raises(ConfigError, match="no action for uav_3"):
        p.step({k: v for k, v in acts.items() if k != "uav_3"})
    with pytest.raises(ConfigError, match=r"uav_1 .* not finite"):
        p.step(acts | {"uav_1": np.array([np.nan, 0.0])})
    with pytest.raises(ConfigError, match=r"uav_0 has shape \(3,\)"):
        p.step(acts | {"uav_0": np.zeros(3)})
    with pytest.raises(ConfigError, match="unknown agent"):
        p.step(acts | {"uav_9": np.zeros(2)})
    with pytest.raises(ConfigError, match="n_agents"):
        SWARM_QUAD.with_agents(0)


def test_team_progress_is_shared_and_separation_is_charged() -> None:
    sp = dataclasses.replace(SWARM_QUAD, n_agents=2, noise=EXACT)
    sp = dataclasses.replace(sp, reward=dataclasses.replace(sp.reward, progress="team"))
    b = SwarmBatch(sp, 1)
    # UAV 0 flies north at its target; UAV 1, far away, holds still: both get the same approach reward.
    b.load(0, _open_field(sp, [(-10, -10), (10, 10)], [(0, -10), (10, 18)], [0.0, np.pi]))
    for _ in range(5):
        r = b.advance(np.array([[[0.0, 1.0], [0.0, -1.0]]]))
        assert r.reward_approach[0, 0] == pytest.approx(r.reward_approach[0, 1])
    assert r.reward_approach[0, 0] > 0.0
    # Two UAVs 1.5 m apart (inside separation_m 2 m, outside the 0.7 m collision distance) are charged.
    b.load(0, _open_field(sp, [(-10, -0.75), (-10, 0.75)], [(10, -10), (10, 10)], [0.0, 0.0]))
    r = b.advance(np.zeros((1, 2, 2)))
    sep = sp.reward.separation_weight * (1 - 1.5 / sp.separation_m) ** 2
    # The rays see the peer too: the proximity term counts it (nearest ray 1.5 - 0.35 m ahead-left).
    nav_r = sp.nav.reward
    near = np.clip(1 - b.nav.ranges.min(axis=1) / (nav_r.safe_distance_frac * sp.nav.reach_m), 0, 1)
    assert b.nav.ranges.min(axis=1) == pytest.approx([1.5 - sp.uav_radius_m] * 2, abs=0.1)
    assert not r.peer_collision.any()
    assert r.reward_evade[0] == pytest.approx(-nav_r.proximity_weight * near**2 - sep)


def _assignment_case(progress: str, order: str = "assigned") -> tuple[SwarmBatch, object]:
    """UAV 0 at (0, 0) flies north; UAV 1 at (0, 20) holds still. Targets A (10, 0) and B (4, 8): UAV 0 is
    the nearer to both (10 and 8.94 m), but the least-total-distance assignment gives it A (10 + 12.65 m
    against 8.94 + 22.36 m) and UAV 1 B."""
    sp = dataclasses.replace(SWARM_QUAD, n_agents=2, noise=EXACT, target_order=order)
    sp = dataclasses.replace(sp, reward=dataclasses.replace(sp.reward, progress=progress))
    b = SwarmBatch(sp, 1)
    b.load(0, _open_field(sp, [(0, 0), (0, 20)], [(10, 0), (4, 8)], [0.0, 0.0]))
    return b, b.advance(np.array([[[0.0, 1.0], [0.0, -1.0]]]))


def test_assigned_progress_pays_each_uav_toward_its_own_target() -> None:
    b, r = _assignment_case("assigned")
    rw, full = b.sp.nav.reward, b.sp.nav.max_speed_mps * b.sp.nav.step_s
    s = b.nav.pos[0, 0]  # UAV 0 flew s metres straight north, toward A
    assert s > 0.05 and b.nav.pos[0, 1] == pytest.approx(0.0, abs=1e-9)
    assert b.nav.pos[1] == pytest.approx([0.0, 20.0])
    assert r.reward_approach[0, 0] == pytest.approx(rw.progress_weight * s / full - rw.step_cost)
    assert r.reward_approach[0, 1] == pytest.approx(-rw.step_cost)  # held still: no progress
    # The team potential shares the fall of d(A) + d(B) (UAV 0 nearest to both) halved, to both UAVs.
    b, r = _assignment_case("team")
    s = b.nav.pos[0, 0]
    fall = s + np.hypot(4.0, 8.0) - np.hypot(4.0 - s, 8.0)
    team = rw.progress_weight * fall / (full * 2) - rw.step_cost
    assert r.reward_approach[0] == pytest.approx([team, team])
    with pytest.raises(ConfigError, match="progress"):
        dataclasses.replace(b.sp.reward, progress="nearest")


def test_assigned_target_order_shows_each_uav_its_assigned_target() -> None:
    from edge.policy.joint_state import TARGET_DIM

    b, _ = _assignment_case("assigned")
    spec = b.sp.joint_spec
    for uav, (tn, te) in ((0, (10.0, 0.0)), (1, (4.0, 8.0))):
        newest = b.joint[0, uav, -1]
        slots = newest[spec.targets_at :].reshape(spec.k_targets, TARGET_DIM)
        assert slots[:, 0].tolist() == [1.0, 0.0]  # one target shown, in slot 0
        rel = np.array([tn, te]) - b.nav.pos[uav]
        r = np.hypot(*rel)
        assert slots[0, 4] == pytest.approx(r / (r + spec.target_scale_m), abs=1e-6)
    # 'nearest' shows both open targets, nearest first: UAV 0's B (8.9 m) before A (9.x m).
    b, _ = _assignment_case("assigned", order="nearest")
    slots = b.joint[0, 0, -1][spec.targets_at :].reshape(spec.k_targets, TARGET_DIM)
    assert slots[:, 0].tolist() == [1.0, 1.0] and slots[0, 4] < slots[1, 4]
    with pytest.raises(ConfigError, match="target_order"):
        dataclasses.replace(b.sp, target_order="first")


def _edge_joint_step(b: SwarmBatch, uav: int, order: str, say_parked: bool = True) -> np.ndarray:
    """UAV `uav`'s newest joint-state step as the daemon builds it (edge.policy.joint_state.joint_step)
    from what it has: its own state, its peer tracks (here the env's noisy beliefs), which peers are
    parked, and the open targets in no particular order (reversed)."""
    from edge.core.estimation.peers import PeerTrack
    from edge.policy.joint_state import OwnState, TargetSlot, joint_step

    n, vel = b.n, b._vel()[0]
    pos = b.nav.pos[uav]
    own = OwnState((pos[0], pos[1], 0.0), (vel[uav, 0], vel[uav, 1], 0.0), 0.0, float(b.nav.heading[uav]))
    sigma, t_ns = b.tracks.sigma_m()[0, uav], 10**10
    tracks = []
    for j in range(n):
        if j == uav or not b.alive[0, j]:
            continue  # a crashed peer has left the world (its track is dropped)
        p, v, s2 = b.tracks.pos[0, uav, j], b.tracks.vel[0, uav, j], sigma[j] ** 2 / 2
        cov = ((s2, 0.0, 0.0), (0.0, s2, 0.0), (0.0, 0.0, 0.0))
        last = t_ns - round(b.tracks.age_s[0, uav, j] * 1e9)
        tracks.append(
            PeerTrack(j, t_ns, (p[0], p[1], 0.0), (v[0], v[1], 0.0), cov, cov, last, last, None, None, 0.0)
        )
    targets = [
        TargetSlot((t[0], t[1], 0.0), 0.0)
        for t, taken in zip(b.targets[0], b.taken[0], strict=True)
        if not taken
    ]
    parked = [j for j in range(n) if b.parked[0, j] and say_parked]
    return joint_step(own, tracks, b.spec, targets[::-1], target_order=order, parked_peer_ids=parked)


@pytest.mark.parametrize("order", ["assigned", "nearest"])
def test_the_daemon_builds_the_joint_state_the_env_trained_on(order: str) -> None:
    """Three UAVs on noisy tracks: UAV 2 parks on C at once; A (10, 0) is then nearest the parked UAV 2,
    B (4, 8) nearest UAV 0, but the assignment of the flying UAVs gives UAV 0 A and UAV 1 B. The daemon's
    conversion of each flying UAV's beliefs, with the targets handed over in another order, is the env's
    joint-state step (slot 0 included) at every step."""
    sp = dataclasses.replace(SWARM_QUAD, n_agents=3, target_order=order)
    b = SwarmBatch(sp, 1, track_seed=5)
    b.load(0, _open_field(sp, [(0, 0), (0, 20), (14, 0)], [(10, 0), (4, 8), (14.5, 0)], [0.0, 0.0, 0.0]))
    spec, slot0 = sp.joint_spec, sp.joint_spec.targets_at
    for i in range(3):
        assert _edge_joint_step(b, i, order) == pytest.approx(b.joint[0, i, -1], abs=1e-6)
    for step in range(6):
        b.advance(np.array([[[0.0, 1.0], [0.0, -1.0], [0.0, 1.0]]]))
        assert b.parked[0, 2] and b.flying[0, :2].all()
        for i in (0, 1):
            edge = _edge_joint_step(b, i, order)
            assert edge == pytest.approx(b.joint[0, i, -1], abs=1e-6), (step, i)
        if step:
            continue
        # After the first step the case tells the orders apart: UAV 0's slot 0 holds A assigned, B nearest.
        r = np.hypot(*(np.array([10.0, 0.0]) - b.nav.pos[0]))
        assert (abs(b.joint[0, 0, -1][slot0 + 4] - r / (r + spec.target_scale_m)) < 1e-6) == (
            order == "assigned"
        )
        # Not told that UAV 2 is parked (taking it for flying), the daemon would give UAV 0 B instead of A.
        if order == "assigned":
            wrong = _edge_joint_step(b, 0, order, say_parked=False)
            assert not np.allclose(wrong, b.joint[0, 0, -1], atol=1e-6)
            r = np.hypot(*(np.array([4.0, 8.0]) - b.nav.pos[0]))
            assert wrong[slot0 + 4] == pytest.approx(r / (r + spec.target_scale_m), abs=1e-6)
