"""The bench's swarm_mission scenario (world mission_field, its starts, area and mission numbers, its path
costs) flown by the kinematic swarm of tests.edge.core.swarm_mission_sim (vehicles that do what they are
told, the projected forward camera at 5 Hz, the lossless LossyBus), auction / greedy / oracle on the same
seeds, with each target's timeline: first fix and confirmation in any map, first assignment, arrival,
service. The oracle is the bench's (the Hungarian on the truth with the path costs, solved again after
each service). Only the camera noise changes with the seed (the world is the bench's).

    python -m tests.edge.core.swarm_field_sim --count 5 --seeds 10 [--verbose] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from edge.core.allocation.oracle import UNASSIGNED, hungarian
from edge.core.missions.local_targets import LocalGreedyAssigner
from edge.core.missions.swarm_assigner import SwarmAssigner
from edge.core.missions.swarm_targets import Assignment, SwarmTargets
from hil.bench.swarm_mission import cost_model, load_swarm_mission_scenario, mission_params
from tests.edge.core.swarm_mission_sim import DT_S, NS, Kinematic, LossyBus, camera_frame


def true_name(world, t_s, ne):
    tg = world.at(t_s).targets
    b = min(tg, key=lambda t: math.dist(ne, t.pos_ned_m[:2]))
    return b.name, math.dist(ne, b.pos_ned_m[:2])


class Oracle:
    def __init__(self, sc, vehicles):
        self.sc, self.vs = sc, vehicles
        self.costs = cost_model(sc, switching_cost_s=0.0, crowd_cost_s=0.0)
        self.asked, self.done, self.plan, self.stale = set(), set(), {}, True

    def handle(self, i):
        o = self

        class H:
            def note_frame(self, *a):
                pass

            def assignment(self, t_ns, own):
                return o.assignment(i, t_ns)

            def serviced(self, t_ns, tid):
                o.done.add(tid)
                o.stale = True

        return H()

    def assignment(self, i, t_ns):
        self.asked.add(i)
        w = self.sc.world.at(t_ns / NS)
        n = len(self.vs)
        if self.stale and len(self.asked) == n:
            left = [j for j in self.sc.targets if j not in self.done]
            self.plan = {}
            if left:
                c = self.costs.matrix(
                    [tuple(v.pos) for v in self.vs], [w.targets[j].pos_ned_m[:2] for j in left]
                )
                a = hungarian(c)
                self.plan = {r: left[col] for r, col in enumerate(a.target_of) if col != UNASSIGNED}
            self.stale = False
        j = self.plan.get(i)
        if j is None:
            return None
        vel = self.sc.world.targets[j].velocity_at(t_ns / NS)
        p = w.targets[j].pos_ned_m
        return Assignment(j, (p[0], p[1]), (vel[0], vel[1]))


def params_for(sc, i, variant, **kw):
    """The bench's mission of vehicle i (hil.bench.swarm_mission.mission_params), with overrides."""
    return replace(mission_params(sc, i, variant), **kw)


def fly(sc, variant, seed, cam_every=2, max_s=200.0, mkw=None, akw=None, ckw=None):
    world = sc.world
    starts = sc.starts_ne_m()
    n = len(starts)
    vs = [Kinematic([a, b]) for a, b in starts]
    if variant == "auction":
        ids = list(range(1, n + 1))
        assigners = [SwarmAssigner(i, ids, cost_model(sc, **(ckw or {})), **(akw or {})) for i in ids]
        bus = LossyBus(assigners, 0.0, seed + 1)
    elif variant == "greedy":
        assigners, bus = [LocalGreedyAssigner() for _ in starts], None
    else:
        o = Oracle(sc, vs)
        assigners, bus = [o.handle(i) for i in range(n)], None
    ms = [SwarmTargets(params_for(sc, i, variant, **(mkw or {})), a) for i, a in enumerate(assigners)]
    rng = np.random.default_rng(seed)
    t, k = 0.0, 0
    ev = {
        "first_fix": {},
        "confirmed": {},
        "assigned": {},
        "arrive": {},
        "service": [],
        "phase": [],
        "changes": [],
    }
    last_phase = [None] * n
    last_cur = [None] * n
    while t < max_s and not all(m.phase in ("done", "failed") for m in ms):
        for i, (m, v) in enumerate(zip(ms, vs, strict=True)):
            frame = camera_frame(t, v, world, rng) if (v.height > 1.0 and k % cam_every == 0) else None
            out = m.step(v.view(t, frame))
            v.apply(out, DT_S)
            if m.phase != last_phase[i]:
                ev["phase"].append((round(t, 2), i, m.phase))
                last_phase[i] = m.phase
            cur = m.current
            cid = None if cur is None else cur.target_id
            if cid != last_cur[i]:
                if cid is not None:
                    nm, d = true_name(world, t, cur.pos_ne_m)
                    ev["changes"].append((round(t, 2), i, cid, nm, round(d, 2)))
                    ev["assigned"].setdefault(nm, (round(t, 2), i))
                last_cur[i] = cid
            if m.phase == "service" and cur is not None:
                nm, _ = true_name(world, t, cur.pos_ne_m)
                ev["arrive"].setdefault(nm, (round(t, 2), i))
        if variant == "auction":
            for a in assigners:
                for tr in a.map.tracks():
                    nm, d = true_name(world, t, tuple(tr.pos_ned_m[:2]))
                    if d < 2.5:
                        ev["first_fix"].setdefault(nm, round(t, 2))
                        if tr.confirmed:
                            ev["confirmed"].setdefault(nm, round(t, 2))
        cur_names = [
            true_name(world, t, m.current.pos_ne_m)[0]
            for m in ms
            if m.current is not None and m.phase in ("transit", "service")
        ]
        ev.setdefault("double_s", 0.0)
        ev["double_s"] += DT_S * (len(cur_names) - len(set(cur_names)))
        if bus is not None:
            bus.step(t, vs)
        t += DT_S
        k += 1
    first = {}
    services = []
    for i, m in enumerate(ms):
        for tn, _, ne in m.services:
            nm, d = true_name(world, tn / NS, ne)
            services.append((round(tn / NS, 2), i, nm, round(d, 2)))
    services.sort()
    false = sum(1 for s in services if s[3] > 2.5)
    for s in services:
        if s[3] <= 2.5:
            first.setdefault(s[2], s[0])
    names = [world.targets[j].name for j in sc.targets]
    comp = max(first.values()) if len(first) == len(names) else None
    dup = sum(1 for s in services if s[3] <= 2.5) - len(first)
    ev["service"] = services
    takeoff = [p[0] for p in ev["phase"] if p[2] == "search"]
    land = max((p[0] for p in ev["phase"] if p[2] == "done"), default=None)
    return dict(
        variant=variant,
        seed=seed,
        completion=comp,
        dup=dup,
        false=false,
        changes=sum(m.allocation_changes for m in ms),
        dist=sum(v.distance_m for v in vs),
        end=land,
        double_s=round(ev.get("double_s", 0.0), 1),
        takeoff=min(takeoff) if takeoff else None,
        ev=ev,
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=5)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--seed0", type=int, default=1)
    ap.add_argument("--variants", default="auction,oracle,greedy")
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--json")
    a = ap.parse_args()
    sc = load_swarm_mission_scenario("swarm_mission").with_options(count=a.count)
    rows = []
    for s in range(a.seed0, a.seed0 + a.seeds):
        for v in a.variants.split(","):
            r = fly(sc, v, s)
            rows.append(r)
            print(
                f"seed {s} {v:8s} comp {r['completion']} dup {r['dup']} false {r['false']} "
                f"ch {r['changes']} dist {r['dist']:.0f} end {r['end']} double {r['double_s']}",
                flush=True,
            )
            if a.verbose:
                e = r["ev"]
                print("  first_fix", e["first_fix"])
                print("  confirmed", e["confirmed"])
                print("  assigned", e["assigned"])
                print("  arrive", e["arrive"])
                print("  services", e["service"])
                print("  changes", e["changes"])
    if a.json:
        with Path(a.json).open("w") as f:
            json.dump(rows, f)
