"""The "allocation" benchmark: the distributed auction against the Hungarian optimum, its rounds, its cost
per round, and the target map's fusion cost per observation.

Instances. Each is a random 100 m x 100 m arena with 6 cylinders and 2 boxes (8-20 m tall, so they are
flown around), N vehicles and M = N targets at random free points (N uniform in 3..8), and the cost
matrix of `edge.core.allocation.CostModel` (flight time at 3 m/s along the shortest path around the
obstacles, no switching or crowding term: nothing is held yet). The oracle is `hungarian` on that very
matrix. Each vehicle runs its own `AuctionVehicle` with its own row exact and its view of every peer's
row off by Gaussian noise of 1 m / 3 m/s (a peer track's position error, well above the 0.1-0.2 m the
peer tracker measures), driven by `RoundExchange`: synchronous rounds, each message lost with the given
probability (seeded). Link graphs: fully connected (diameter D = 1) and a ring (D = N // 2).
"Converged" is the first round after which every vehicle holds the same vector for 5 more rounds. A
round is one step of every vehicle (bid, then send); round 1 has no message yet, so agreement after r
rounds took r - 1 message exchanges (consensus phases: what CBAA's N * D bound counts as iterations).
Both are reported.

Beside it, on the same instances: the cold auction (no warm start, zero prices) and sequential greedy
(the assignment a fully connected consensus-based auction, CBAA, ends in).
"""

from __future__ import annotations

import os
import statistics
import time
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from edge.core.allocation import (
    AuctionParams,
    AuctionVehicle,
    BoxObstacle,
    CostModel,
    CostParams,
    CylinderObstacle,
    ObstacleShape,
    PathPlanner,
    hungarian,
    sequential_greedy,
)
from edge.core.allocation.exchange import RoundExchange, graph_diameter
from edge.core.estimation.targets import TargetMap, TargetMapParams
from edge.core.types import GeoObservation

if TYPE_CHECKING:
    from hil.benchmarks import Row

FloatArray = npt.NDArray[np.float64]
ARENA_M = 100.0
SPEED_MPS = 3.0
VIEW_SIGMA_M = 1.0
EPS_S = 0.05
WORLDS = 10


def _world(rng: np.random.Generator) -> PathPlanner:
    obstacles: list[ObstacleShape] = []
    for _ in range(6):
        n, e = rng.uniform(10, 90, 2)
        obstacles.append(CylinderObstacle(n, e, rng.uniform(1.0, 4.0), rng.uniform(8, 20)))
    for _ in range(2):
        (n, e), (sn, se) = rng.uniform(10, 90, 2), rng.uniform(3, 15, 2)
        obstacles.append(BoxObstacle(n, e, sn, se, rng.uniform(8, 20), rng.uniform(0, 3)))
    return PathPlanner(obstacles, margin_m=1.5)


def _free_points(planner: PathPlanner, rng: np.random.Generator, k: int) -> FloatArray:
    out: list[FloatArray] = []
    while len(out) < k:
        p = rng.uniform(0, ARENA_M, 2)
        try:
            planner.check_targets(p[None])
        except ValueError:
            continue
        out.append(p)
    return np.array(out)


def instances(count: int, seed: int) -> list[FloatArray]:
    """`count` cost matrices (seconds) of random arenas, N = M uniform in 3..8."""
    rng = np.random.default_rng(seed)
    worlds = [_world(rng) for _ in range(WORLDS)]
    out = []
    for k in range(count):
        planner = worlds[k % WORLDS]
        model = CostModel(planner, CostParams(cruise_speed_mps=SPEED_MPS, crowd_cost_s=0.0))
        n = int(rng.integers(3, 9))
        out.append(model.matrix(_free_points(planner, rng, n), _free_points(planner, rng, n)))
    return out


def _vehicles(cost: FloatArray, rng: np.random.Generator, warm: bool) -> dict[int, AuctionVehicle]:
    n, m = cost.shape
    ids, tids = list(range(1, n + 1)), list(range(101, 101 + m))
    out = {}
    for i, vid in enumerate(ids):
        a = AuctionVehicle(vid, ids, AuctionParams(eps_s=EPS_S, warm_start=warm, lost_after_s=1e6))
        a.set_targets(tids, 0)
        noisy = np.abs(cost + rng.normal(0.0, VIEW_SIGMA_M / SPEED_MPS, cost.shape))
        view = {ids[k]: dict(zip(tids, noisy[k].tolist(), strict=True)) for k in range(n) if k != i}
        a.set_costs(dict(zip(tids, cost[i].tolist(), strict=True)), view)
        out[vid] = a
    return out


def run_auction(
    cost: FloatArray, *, loss: float, ring: bool, seed: int, warm: bool = True
) -> tuple[float, int | None, int]:
    """(total cost of the held assignment, rounds to converge, link graph diameter) of one instance."""
    rng = np.random.default_rng(seed)
    vehicles = _vehicles(cost, rng, warm)
    n = cost.shape[0]
    links = [(i, i % n + 1) for i in range(1, n + 1)] if ring else None
    ex = RoundExchange(vehicles, loss=loss, seed=seed, links=links)
    rounds = ex.run_until_settled(3000 if not warm else 400)
    held = ex.assignment()
    total = sum(cost[v - 1, t - 101] for v, t in held.items() if t is not None)
    return float(total), rounds, graph_diameter(vehicles, links)


def _gap_rows(quick: bool) -> list[Row]:
    from hil.benchmarks import Row

    count = 200 if quick else 1000
    mats = instances(count, seed=20)
    opt = [hungarian(c).total_cost for c in mats]
    greedy = [sequential_greedy(c).total_cost / o - 1 for c, o in zip(mats, opt, strict=True)]
    rows = []
    results: dict[tuple[float, bool], list[tuple[float, int | None, int, int]]] = {}
    for loss in (0.0, 0.3):
        for ring in (False, True):
            results[(loss, ring)] = [
                (*run_auction(c, loss=loss, ring=ring, seed=k), c.shape[0]) for k, c in enumerate(mats)
            ]
    cold = [
        run_auction(c, loss=0.0, ring=False, seed=k, warm=False) for k, c in enumerate(mats[: count // 5])
    ]
    cold_gap = [t / o - 1 for (t, _, _), o in zip(cold, opt, strict=False)]
    cold_rounds = [r for _, r, _ in cold if r is not None]

    def pct(v: list[float]) -> str:
        return f"mean {100 * statistics.fmean(v):.2f} %, p95 {100 * float(np.percentile(v, 95)):.2f} %"

    for (loss, ring), res in results.items():
        gaps = [t / o - 1 for (t, _, _, _), o in zip(res, opt, strict=True)]
        settled = [(r, d, n) for _, r, d, n in res if r is not None]
        within = sum(r - 1 <= n * d for r, d, n in settled)
        within_rounds = sum(r <= n * d for r, d, n in settled)
        rr = [r for r, _, _ in settled]
        graph = "ring (D = N // 2)" if ring else "fully connected (D = 1)"
        rows.append(
            Row(
                f"distributed auction vs Hungarian, {count} random instances N = M = 3..8 around obstacles, "
                f"{graph}, {100 * loss:.0f} % loss",
                f"gap {pct(gaps)}; converged {len(settled)}/{count}; within N*D exchanges {within}/{count} "
                f"(rounds {within_rounds}/{count}); rounds mean {statistics.fmean(rr):.1f}, "
                f"p95 {float(np.percentile(rr, 95)):.0f}, max {max(rr)}",
                f"same instances: sequential greedy (= fully connected CBAA) gap {pct(greedy)}; "
                f"cold auction (no warm start, first {len(cold)}, full graph, no loss) gap {pct(cold_gap)}, "
                f"rounds mean {statistics.fmean(cold_rounds):.1f}, max {max(cold_rounds)}",
                "gap < 3 % (mean); converged in <= N*D rounds",
            )
        )
    return rows


def _steady(n: int, seed: int) -> tuple[RoundExchange, FloatArray]:
    rng = np.random.default_rng(seed)
    v, t = rng.uniform(0, ARENA_M, (n, 2)), rng.uniform(0, ARENA_M, (n, 2))
    cost = np.asarray(np.linalg.norm(v[:, None] - t[None], axis=2) / SPEED_MPS)
    ex = RoundExchange(_vehicles(cost, rng, True), seed=seed)
    ex.run_until_settled(400)
    return ex, cost


def _timing_rows(quick: bool) -> list[Row]:
    from hil.benchmarks import Row

    rows = []
    reps = 200 if quick else 1000
    rng = np.random.default_rng(3)
    planner = _world(rng)
    model = CostModel(planner, CostParams(cruise_speed_mps=SPEED_MPS))
    for n in (8, 16):
        ex, _ = _steady(n, seed=n)
        a = ex.vehicles[1]
        msgs = [(vid, v.message()) for vid, v in ex.vehicles.items() if vid != 1]
        t0 = time.perf_counter()
        for k in range(reps):
            for sender, msg in msgs:
                a.receive(sender, msg, k)
            a.step(k)
        per_round = (time.perf_counter() - t0) / reps
        # An epoch start: the warm start's Hungarian and prices over the whole view.
        t0 = time.perf_counter()
        for _ in range(reps // 10):
            a.restart()
        per_reset = (time.perf_counter() - t0) / (reps // 10)
        pos = {v: (float(p[0]), float(p[1])) for v, p in enumerate(_free_points(planner, rng, n), 1)}
        tgt = {100 + j: (float(p[0]), float(p[1])) for j, p in enumerate(_free_points(planner, rng, n))}
        t0 = time.perf_counter()
        for _ in range(max(5, reps // 50)):
            model.rows(pos, tgt)
        per_rows = (time.perf_counter() - t0) / max(5, reps // 50)
        rows.append(
            Row(
                f"auction work per round, one vehicle, N = M = {n} (merge {n - 1} peers' claims + step)",
                f"{1e6 * per_round:.0f} us a round; epoch start (warm start: Hungarian + prices) "
                f"{1e6 * per_reset:.0f} us (load average {os.getloadavg()[0]:.0f} on {os.cpu_count()} cores)",
                f"the cost rows of all {n} vehicles to {n} targets around 8 obstacles "
                f"(CostModel.rows, {planner.node_count} graph nodes): {1e3 * per_rows:.1f} ms",
                "fits a 5 Hz allocation round (200 ms) on a companion",
            )
        )
    return rows


def _fusion_row(quick: bool) -> list[Row]:
    from hil.benchmarks import Row

    rng = np.random.default_rng(9)
    out = []
    cov = ((0.25, 0.0, 0.0), (0.0, 0.25, 0.0), (0.0, 0.0, 0.04))
    for targets in (8, 30):
        pts = rng.uniform(0, ARENA_M, (targets, 2))
        m = TargetMap(TargetMapParams(), 1, range(1, 9))
        frames = 40 if quick else 150
        obs = []
        seq = dict.fromkeys(range(1, 9), 0)
        for f in range(frames):
            for v in range(1, 9):
                for p in pts[rng.random(targets) < 0.3]:  # each vehicle sees about 30 % of them a frame
                    seq[v] += 1
                    pos = (p[0] + rng.normal(0, 0.5), p[1] + rng.normal(0, 0.5), 0.0)
                    obs.append(GeoObservation(f * 200_000_000 + v, v, seq[v], pos, cov))
        t0 = time.perf_counter()
        for o in obs:
            m.update([o])
        per = (time.perf_counter() - t0) / len(obs)
        a = np.eye(4)
        t0 = time.perf_counter()
        for _ in range(20_000):
            a @ a
        matmul = (time.perf_counter() - t0) / 20_000
        out.append(
            Row(
                f"target map fusion per observation, {targets} targets seen by 8 vehicles "
                f"({len(obs)} observations, one update call each)",
                f"{1e6 * per:.0f} us an observation; {len(m.confirmed())} confirmed tracks",
                f"8 vehicles x 10 Hz x a few targets in view is about 200 observations/s: "
                f"{100 * 200 * per:.1f} % of one core; this machine's speed in the same run: "
                f"one 4x4 numpy matmul {1e6 * matmul:.2f} us",
                "map fusion cost per observation (report)",
            )
        )
    return out


def bench_allocation(quick: bool) -> list[Row]:
    return _gap_rows(quick) + _timing_rows(quick) + _fusion_row(quick)
