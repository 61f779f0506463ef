"""Several vehicles in one run: the separation the bench sees in the truth, and the swarm metrics.

`SeparationMonitor` is stepped with every vehicle's true position after each physics step (both drivers),
so the closest approach is not missed between trace samples: at 4 m/s of closing speed a 10 Hz trace would
blur it by 0.4 m. It keeps the run's minimum 3-D distance between any two vehicles (when and which pair),
each pair's own minimum, and the pairs that came closer than the scenario's `separation_m` (conflicts)
with the time they spent so (summed over pairs). A vehicle whose flight is over stays where it landed and
is still counted.

`swarm_metrics` turns the runs into metrics.json's `swarm` and `swarm_table` keys (README documents them),
with each vehicle's peer link counters (`peer_link_metrics`: what a forger put in each queue beside what
each link dropped, reason by reason).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from edge.core.safety import SafetyParams

if TYPE_CHECKING:
    from hil.bench.metrics import RunResult
    from hil.bench.trace import RunTrace
    from hil.sim.world import Arena

Vec3 = tuple[float, float, float]


@dataclass(slots=True)
class SeparationSummary:
    """The truth's word on how close the vehicles of one run came to each other (sim seconds, metres)."""

    separation_m: float
    min_distance_m: float = math.inf
    min_pair: tuple[str, str] = ("", "")
    min_t_s: float = 0.0
    pair_min_m: dict[str, float] = field(default_factory=dict)
    conflict_pairs: list[str] = field(default_factory=list)
    conflict_s: float = 0.0

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["min_pair"] = list(self.min_pair)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> SeparationSummary:
        d = dict(d)
        d["min_pair"] = tuple(d["min_pair"])
        return cls(**d)


class SeparationMonitor:
    """Pairwise distances of the vehicles' true positions, stepped with the physics."""

    def __init__(self, names: Sequence[str], separation_m: float) -> None:
        self.names = list(names)
        self.pairs = list(itertools.combinations(range(len(self.names)), 2))
        self.keys = [f"{self.names[i]}-{self.names[j]}" for i, j in self.pairs]
        self.summary = SeparationSummary(separation_m, pair_min_m={k: math.inf for k in self.keys})
        self._conflicts: set[str] = set()
        self._last_t_s: float | None = None

    def step(self, t_s: float, positions: Sequence[Vec3]) -> None:
        s = self.summary
        pair_min = s.pair_min_m
        dt = 0.0 if self._last_t_s is None else t_s - self._last_t_s
        self._last_t_s = t_s
        for (i, j), key in zip(self.pairs, self.keys, strict=True):
            d = math.dist(positions[i], positions[j])
            if d < pair_min[key]:
                pair_min[key] = d
                if d < s.min_distance_m:
                    s.min_distance_m, s.min_pair, s.min_t_s = d, (self.names[i], self.names[j]), t_s
            if d < s.separation_m:
                s.conflict_s += dt
                if key not in self._conflicts:
                    self._conflicts.add(key)
                    s.conflict_pairs.append(key)


# ----------------------------------------------------------------------------- metrics
def vehicle_rows(result: RunResult) -> list[dict[str, Any]]:
    """Each vehicle's mission result in one run."""
    rows = []
    for v, tr in zip(result.plan.vehicles, result.traces, strict=False):
        td = tr.touchdown_ned_m
        rows.append(
            {
                "vehicle": v.name,
                "sysid": v.sysid,
                "start_ne_m": list(v.start_ned_m[:2]),
                "target_ne_m": list(v.target_ne_m),
                "mission_phase": tr.mission_phase,
                "mission_failure": tr.mission_failure,
                "mission_done": tr.mission_phase == "done" and tr.landed and not tr.crash,
                "landed": tr.landed,
                "crash": tr.crash,
                "touchdown_ned_m": list(td) if td is not None else None,
                "deviation_m": (
                    math.hypot(td[0] - v.target_ne_m[0], td[1] - v.target_ne_m[1]) if td is not None else None
                ),
                "sim_s": tr.t_end_s,
                "peer_link": tr.peer_link,
                "forged": tr.forged,
            }
        )
    return rows


def peer_link_metrics(traces: Sequence[RunTrace]) -> dict[str, Any]:
    """The peer link over every vehicle of every run: messages both ways, drops by reason, and how the
    drops match the forged messages (`forged_mismatch`: the sum over vehicles and reasons of |dropped -
    forged|, 0 when every forged message was dropped under its reason and nothing else was dropped)."""
    drops: dict[str, int] = {}
    mismatch = 0
    sent = received = injected = 0
    for tr in traces:
        link = tr.peer_link
        sent += int(link.get("messages_sent", 0))
        received += int(link.get("messages_received", 0))
        own: dict[str, int] = link.get("drops", {})
        for reason, n in own.items():
            drops[reason] = drops.get(reason, 0) + int(n)
        injected += sum(tr.forged.values())
        mismatch += sum(abs(own.get(r, 0) - tr.forged.get(r, 0)) for r in set(own) | set(tr.forged))
    return {
        "messages_sent": sent,
        "messages_received": received,
        "dropped": sum(drops.values()),
        "drops": dict(sorted(drops.items())),
        "forged_injected": injected,
        "forged_mismatch": mismatch,
    }


def swarm_metrics(results: Sequence[RunResult]) -> dict[str, Any]:
    """metrics.json's swarm keys: per run the closest approach and each vehicle's mission, and over runs."""
    table: list[dict[str, Any]] = []
    for r in results:
        sep = r.separation
        vehicles = vehicle_rows(r)
        table.append(
            {
                "run": r.plan.index + 1,
                "run_id": r.plan.run_id,
                "status": r.status,
                "vehicles": len(r.plan.vehicles),
                "min_pairwise_distance_m": sep.min_distance_m if sep is not None else None,
                "closest_pair": list(sep.min_pair) if sep is not None else None,
                "closest_t_s": sep.min_t_s if sep is not None else None,
                "conflict_pairs": list(sep.conflict_pairs) if sep is not None else None,
                "conflict_s": sep.conflict_s if sep is not None else None,
                "missions_done": sum(row["mission_done"] for row in vehicles),
                "per_vehicle": vehicles,
            }
        )
    flown = [row for row in table if row["min_pairwise_distance_m"] is not None]
    dists = [float(row["min_pairwise_distance_m"]) for row in flown]
    traces = [tr for r in results if r.status != "error" for tr in r.traces]
    out: dict[str, Any] = {
        "runs": len(flown),
        "vehicles": max((row["vehicles"] for row in table), default=0),
        "separation_m": results[0].plan.separation_m if results else None,
        "min_pairwise_distance_m": min(dists) if dists else None,
        "min_pairwise_distance_mean_m": sum(dists) / len(dists) if dists else None,
        "conflicts": sum(len(row["conflict_pairs"]) for row in flown),
        "runs_with_conflict": sum(bool(row["conflict_pairs"]) for row in flown),
        "missions_done": sum(row["missions_done"] for row in table),
        "missions": sum(len(row["per_vehicle"]) for row in table),
        "peer_link": peer_link_metrics(traces),
    }
    return {"swarm": out, "swarm_table": table}


def report_section(metrics: dict[str, Any]) -> list[str]:
    s = metrics["swarm"]

    def m(v: Any) -> str:
        return "-" if v is None else f"{v:.2f}"

    lines = [
        "## Swarm",
        "",
        f"{s['vehicles']} vehicles a run, {s['runs']} runs: {s['missions_done']} of {s['missions']} missions "
        f"done. Closest approach of any two vehicles (3-D, from the truth at every physics step): "
        f"{m(s['min_pairwise_distance_m'])} m (mean over runs {m(s['min_pairwise_distance_mean_m'])} m); "
        f"{s['conflicts']} pairs came closer than {s['separation_m']} m in {s['runs_with_conflict']} runs.",
        "",
        "| run | status | missions done | closest (m) | pair | at (s) | conflict pairs | conflict s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in metrics["swarm_table"]:
        pair = " / ".join(row["closest_pair"] or [])
        lines.append(
            f"| {row['run_id']} | {row['status']} | {row['missions_done']}/{row['vehicles']} | "
            f"{m(row['min_pairwise_distance_m'])} | {pair} | {m(row['closest_t_s'])} | "
            f"{len(row['conflict_pairs'] or [])} | {m(row['conflict_s'])} |"
        )
    lines.append("")
    return lines


def swarm_safety(arena: Arena, separation_m: float) -> SafetyParams:
    """A swarm bench vehicle's safety layer: the separation filter at `separation_m` and the fence at the
    world's arena, the rest at SafetyParams' defaults."""
    return SafetyParams(
        separation_enabled=True,
        min_separation_m=separation_m,
        fence_n_min_m=arena.n_min_m,
        fence_n_max_m=arena.n_max_m,
        fence_e_min_m=arena.e_min_m,
        fence_e_max_m=arena.e_max_m,
    )
