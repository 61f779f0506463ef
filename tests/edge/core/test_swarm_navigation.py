"""The swarm navigation mission: every daemon takes its goal from one Hungarian on its own position and its
peer tracks (so the roster agrees without a message), then flies a NavigationMission to it with the
controller the params name; every bad parameter or file is refused naming its field."""

from __future__ import annotations

import hashlib
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from edge.core.estimation.peers import PeerTrack
from edge.core.missions.base import MissionView
from edge.core.missions.navigation import NavigationMission
from edge.core.missions.swarm_navigation import (
    JointStatePolicy,
    SwarmNavigation,
    SwarmNavigationError,
    SwarmNavigationParams,
    load_controller,
)
from edge.core.types import AttitudeReading, ObstacleScan
from edge.policy.errors import ObservationError
from edge.policy.field_planner import FieldPlannerRuntime
from edge.policy.joint_state import OwnState
from edge.policy.runtime import PolicyRuntime

S = 1_000_000_000
ROOT = Path(__file__).resolve().parents[3]
POLICY = ROOT / "models" / "policy" / "layered-rsac_quad.onnx"
POLICY_SHA = "710fe74f948141a05c0a0e65a17dcb4f02253e26d8dc507db3fd07d6970e6fa4"
PLANNER = ROOT / "models" / "policy" / "planner_quad.json"
ANGLES = tuple(math.radians(-90.0 + 22.5 * i) for i in range(9))
GOALS = ((10.0, 0.0), (0.0, 10.0), (-10.0, 0.0))
#: Vehicle i's position: each nearest to goal i, so the assignment is 0 -> 0, 1 -> 1, 2 -> 2 ...
POS = {1: (8.0, 1.0), 2: (1.0, 8.0), 3: (-8.0, -1.0)}


def params(**kw: object) -> SwarmNavigationParams:
    base = SwarmNavigationParams(GOALS, POLICY, POLICY_SHA, planner_path=PLANNER)
    return replace(base, **kw)  # type: ignore[arg-type]


def track(peer: int, pos: tuple[float, float], t_ns: int = 0) -> PeerTrack:
    z = ((0.01, 0.0, 0.0), (0.0, 0.01, 0.0), (0.0, 0.0, 0.01))
    return PeerTrack(peer, t_ns, (pos[0], pos[1], 0.0), (0.0, 0.0, 0.0), z, z, t_ns, t_ns, None, None, 0.0)


def view(t_s: float, pos: tuple[float, float], **kw: object) -> MissionView:
    base = MissionView(
        t_ns=int(t_s * S),
        connected=True,
        mode=0,
        armed=False,
        landed_state=1,
        pos_ne_m=pos,
        vel_ne_mps=(0.0, 0.0),
        height_m=0.0,
        climb_mps=0.0,
        estimate_healthy=True,
        obstacle_scan=ObstacleScan(int(t_s * S), ANGLES, (20.0,) * 9, 20.0),
        attitude=AttitudeReading(int(t_s * S), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    )
    return replace(base, **kw)  # type: ignore[arg-type]


def allocated(vehicle: int, pos: dict[int, tuple[float, float]], **kw: object) -> SwarmNavigation:
    m = SwarmNavigation(params(**kw), vehicle, tuple(pos))
    m.peer_tracks(0, [track(i, p) for i, p in pos.items() if i != vehicle])
    m.step(view(0.1, pos[vehicle]))
    m.step(view(2.1, pos[vehicle]))
    return m


def test_every_daemon_takes_its_own_goal_from_the_same_assignment() -> None:
    goals = [allocated(i, POS).goal_index for i in POS]
    assert goals == [0, 1, 2]
    # Swapped positions: the same rule on the same beliefs gives every daemon the other goals, distinct.
    swapped = {1: POS[2], 2: POS[3], 3: POS[1]}
    assert [allocated(i, swapped).goal_index for i in swapped] == [1, 2, 0]


def test_a_small_track_error_leaves_the_assignment_as_it_is() -> None:
    m = SwarmNavigation(params(), 2, (1, 2, 3))
    m.peer_tracks(0, [track(1, (8.05, 0.97)), track(3, (-7.96, -1.02))])
    m.step(view(0.1, POS[2]))
    m.step(view(2.1, POS[2]))
    assert m.goal_index == 1 and m.allocation_rows[0] == (8.05, 0.97)


def test_it_waits_for_every_peer_and_the_settle_then_flies_a_navigation_mission_to_its_goal() -> None:
    m = SwarmNavigation(params(), 1, (1, 2, 3))
    m.peer_tracks(0, [track(2, POS[2])])
    out = m.step(view(0.1, POS[1]))
    assert out.phase == "allocate" and m.nav is None and m.goal_index is None
    # Peer 3's first broadcast, before its filters hold a fix, says the origin; then where it is.
    m.peer_tracks(int(0.2 * S), [track(2, POS[2]), track(3, (0.0, 0.0))])
    assert m.step(view(0.2, POS[1])).phase == "allocate"
    m.peer_tracks(int(0.8 * S), [track(2, POS[2]), track(3, POS[3])])
    assert m.step(view(2.1, POS[1])).phase == "allocate" and m.goal_index is None
    out = m.step(view(2.2, POS[1]))
    assert m.goal_index == 0 and m.allocation_rows[2] == POS[3] and isinstance(m.nav, NavigationMission)
    assert (m.nav.params.goal_n_m, m.nav.params.goal_e_m) == GOALS[0]
    assert "goal 0" in out.note and m.phase == "set_guided"


def test_it_fails_when_a_peer_is_never_heard() -> None:
    m = SwarmNavigation(params(max_allocate_s=2.0), 1, (1, 2, 3))
    m.peer_tracks(0, [track(2, POS[2])])
    assert m.step(view(0.0, POS[1])).phase == "allocate"
    out = m.step(view(2.5, POS[1]))
    assert out.failed and "no track of peers [3]" in out.failed and m.phase == "failed"


def test_the_controllers() -> None:
    single, joint = load_controller(params(), 3)
    assert isinstance(single, PolicyRuntime) and joint is None
    planner, _ = load_controller(params(controller="planner"), 3)
    assert isinstance(planner, FieldPlannerRuntime)
    assert planner.spec.obs == single.spec.obs


@pytest.mark.parametrize(
    ("kw", "field", "message"),
    [
        ({"goals_ne_m": GOALS[:2]}, "goals_ne_m", "2 goals, but the roster has 3 vehicles"),
        ({"goals_ne_m": (*GOALS[:2], (math.nan, 1.0))}, "goals_ne_m[2]", "expected a finite"),
        ({"goals_ne_m": (*GOALS[:2], (10.5, 0.0))}, "goals_ne_m[2]", "0.50 m from goals_ne_m[0]"),
        ({"policy_path": Path("/nonexistent/policy.onnx")}, "policy_path", "policy.onnx"),
        ({"policy_sha256": "0" * 64}, "policy_sha256", "sha256"),
        ({"controller": "planner", "planner_path": None}, "planner_path", "needs the planner file"),
        ({"controller": "mpc"}, "controller", "expected one of policy, planner"),
    ],
)
def test_bad_parameters_are_refused_naming_the_field(kw: dict[str, object], field: str, message: str) -> None:
    with pytest.raises(SwarmNavigationError) as exc:
        SwarmNavigation(params(**kw), 1, (1, 2, 3))
    assert exc.value.field == field and message in str(exc.value), str(exc.value)


def test_a_vehicle_outside_the_roster_is_refused() -> None:
    with pytest.raises(SwarmNavigationError, match=r"vehicle 4 is not in the roster \[1, 2, 3\]"):
        SwarmNavigation(params(), 4, (1, 2, 3))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{", "not JSON"),
        ('{"preset": "quad"}', "field_params: expected a table"),
        ('{"field_params": {"attraction": 1.0}}', "field_params.repulsion: missing"),
        ('{"field_params": {"attraction": NaN}}', "field_params.attraction = nan: expected a finite"),
        ('{"field_params": {"pull": 1.0}}', "field_params.pull: unknown gain"),
    ],
)
def test_a_bad_planner_file_is_refused_naming_the_field(tmp_path: Path, text: str, message: str) -> None:
    bad = tmp_path / "planner.json"
    bad.write_text(text)
    with pytest.raises(SwarmNavigationError) as exc:
        load_controller(params(controller="planner", planner_path=bad), 3)
    assert exc.value.field == "planner_path" and message in str(exc.value), str(exc.value)


# ----------------------------------------------------------------------------- a swarm policy file
def _swarm_file(tmp_path: Path, n: int, encoder: str) -> tuple[Path, str]:
    from hil.learn.swarm.layered_rsac import Args, MaLayeredRsac

    torch.manual_seed(0)
    torch.set_num_threads(1)
    m = MaLayeredRsac(
        Args(
            preset="quad",
            n_agents=n,
            num_envs=1,
            hidden=8,
            head=(8,),
            enc_hidden=8,
            enc_width=8,
            encoder=encoder,
            root=str(tmp_path / "runs"),
            seed=1,
        )
    )
    hashes = m.export()
    path = m.run.path / "policy.safetensors"
    assert hashlib.sha256(path.read_bytes()).hexdigest() == hashes["policy.safetensors"]
    return path, hashes["policy.safetensors"]


@pytest.fixture(scope="module")
def deepsets_n2(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    return _swarm_file(tmp_path_factory.mktemp("ds"), 2, "deepsets")


def test_a_swarm_file_flies_on_the_joint_state_of_its_peer_tracks(deepsets_n2: tuple[Path, str]) -> None:
    path, sha = deepsets_n2
    m = SwarmNavigation(params(swarm_policy_path=path, swarm_policy_sha256=sha), 1, (1, 2, 3))
    assert isinstance(m.controller, JointStatePolicy)
    m.peer_tracks(0, [track(2, POS[2]), track(3, POS[3])])
    m.step(view(0.1, POS[1]))
    m.step(view(2.1, POS[1]))
    assert m.goal_index == 0 and m.controller.assigned == 0
    ctl = m.controller
    ctl.note(None, [])
    with pytest.raises(ObservationError, match="no own state"):
        ctl.step_array(np.zeros(13, dtype=np.float32))
    own = m.controller
    own.note(OwnState((8.0, 1.0, -3.0), (0.0, 0.0, 0.0), 3.0, 0.0), [track(2, POS[2]), track(3, POS[3])])
    obs = np.array([1.0] * 9 + [0.0, 1.0, 0.0, 0.5], dtype=np.float32)
    a = own.step_array(obs)
    assert a.shape == (2,) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
    assert own.history.array()[-1, 0] == 1.0  # the newest joint-state step was filled
    own.reset()
    assert not own.history.array().any()


def test_a_fixed_slot_swarm_file_for_another_n_is_refused(tmp_path: Path) -> None:
    path, sha = _swarm_file(tmp_path, 2, "flat")
    with pytest.raises(SwarmNavigationError) as exc:
        SwarmNavigation(params(swarm_policy_path=path, swarm_policy_sha256=sha), 1, (1, 2, 3))
    assert exc.value.field == "swarm_policy_path" and "trained for N = 2, the roster has 3" in str(exc.value)
    with pytest.raises(SwarmNavigationError) as exc:
        SwarmNavigation(params(swarm_policy_path=path, swarm_policy_sha256="1" * 64), 1, (1, 2, 3))
    assert exc.value.field == "swarm_policy_sha256"
