"""What a perfect fleet could realize of best(t): the bound beside issue #13's realized table.

The realized benchmark (:mod:`benchmarks.realized`) compares the coverage the drones deliver
with best(t), the least coverage the default planner reaches for the instance of that moment
alone. No fleet can be at best(t) all the time: the best formation of one moment is not the
best of the next. This module measures how far that alone keeps a fleet from the target,
with no flight at all (drones that teleport), on the same parade, city and mission body:

staleness
    A formation best for the instance at ``t`` (the default planner, as best(t)), kept
    ``d`` seconds: its least coverage of the instance at ``t + d`` over best(t + d), for
    ``d`` in :data:`STALE_S`. How fast a formation fitted to one moment goes stale.
window
    A formation planned for the stretch the parade occupies over the next ``D`` seconds
    (tail at ``t`` to head at ``t + D``), kept those ``D`` seconds: its time-averaged ratio
    over the window (every :data:`STEP_S`) and its worst moment, for ``D`` in
    :data:`WINDOWS_S`. Re-planned every ``D`` seconds and flown in no time, this is what a
    fleet gets; planning ahead cannot do better with formations held that long.

flown
    The window formations one after the other over the whole parade (the first at the
    vehicles' start, then one for each next ``D`` seconds), flown at the autopilots' speeds
    (:data:`benchmarks.ahead_loop.FLEET_PERFORMANCE`, :data:`MOVE_OVERHEAD_S` a move) with
    perfect timing: each drone matched to the next formation by least total flight time,
    leaving so that it is there when its window starts (not before the last one started),
    along its flight-graph path at an even pace, its camera on its new guard's heading; its
    ratio every second, a drone in flight counted seeing and blind as in
    :mod:`benchmarks.ahead_loop`. What a planner that knew the parade exactly, re-planned
    every ``D`` seconds and timed every departure perfectly would realize: the cost of the
    flights alone.

Staleness and windows at moments every :data:`EVERY_S` parade seconds; each ratio capped at 1
(as the realized table's), over the moments with best > 0.

``python -m benchmarks.realized_bound [--cities report,munich] [--vehicles 6,12]`` (the
report's city with 6 vehicles: ~4 minutes of CPU).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from benchmarks.ahead_loop import FLEET_PERFORMANCE, Motion
from benchmarks.common import table
from benchmarks.realized import SCENARIOS, Parade, Setup, planning_state
from planner.kinematics import travel_time_s
from planner.realized import realized_coverage
from planner.scenarios import polyline_length, route_stretch
from service.demo import home_points_enu
from service.missions import DEFAULT_METHOD
from service.planning import PlanningState, PlanResult
from service.planning_ahead import MOVE_OVERHEAD_S
from service.settings import Settings

FloatArray = npt.NDArray[np.float64]

#: How long a formation best for one moment is kept, parade seconds.
STALE_S: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0, 60.0)
#: The windows a formation is planned for and kept, parade seconds.
WINDOWS_S: tuple[float, ...] = (10.0, 20.0, 30.0, 60.0)
#: The windows of the flown measure, parade seconds.
FLOWN_S: tuple[float, ...] = (10.0, 20.0, 30.0)
#: Parade seconds between the moments measured, and between a window's samples.
EVERY_S = 60.0
STEP_S = 5.0


@dataclass
class _Bound:
    """One city and fleet: the planner for any stretch, and best(t) cached."""

    setup: Setup
    state: PlanningState
    time_limit_s: float
    best: dict[float, float]

    @classmethod
    def of(cls, city: str, vehicles: int) -> _Bound:
        scenario = SCENARIOS[city]()
        parade = Parade.of(scenario, None)
        setup = Setup(city, scenario, parade, vehicles, home_points_enu(scenario, vehicles))
        return cls(setup, planning_state(setup), Settings().planner_timeout_s, {})

    def head_m(self, t: float) -> float:
        p = self.setup.parade
        return min(p.length_m + p.speed_m_s * t, polyline_length(p.route))

    def plan(self, tail_m: float, head_m: float) -> tuple[PlanResult, PlanningState]:
        """The default planner's plan of the route stretch ``tail_m .. head_m`` (its state
        extended for it, as best(t)'s)."""
        route, points = self.state.route_points(
            route_stretch(self.setup.parade.route, tail_m, head_m)
        )
        state = self.state.extended(route, points) or self.state
        s = self.setup
        result = state.plan(
            route, s.vehicle_ids, s.homes, s.vehicles, method=DEFAULT_METHOD,
            time_limit_s=self.time_limit_s,
        )  # fmt: skip
        return result, state

    def best_at(self, t: float) -> float:
        if t not in self.best:
            length = self.setup.parade.length_m
            self.best[t] = self.plan(self.head_m(t) - length, self.head_m(t))[0].min_coverage
        return self.best[t]

    def ratio(self, formation: PlanResult, state: PlanningState, t: float) -> float | None:
        """The formation's least coverage of the instance at ``t`` over best(t) (capped at
        1; None where best is 0)."""
        best = self.best_at(t)
        if best <= 0:
            return None
        _, points = state.route_points(self.setup.parade.instance(t))
        heights = np.full(len(formation.vehicles), state.camera.altitude_m)
        cov = realized_coverage(
            state.scene, points, formation.positions, heights, formation.headings_rad,
            state.camera,
        )  # fmt: skip
        return min(float(cov.min()) / best, 1.0) if len(cov) else None

    def moments(self, longest_s: float) -> FloatArray:
        return np.arange(EVERY_S / 2, self.setup.parade.duration_s - longest_s, EVERY_S)


def flown(b: _Bound, window: float) -> dict[str, float | None]:
    """The flown measure for windows of ``window`` seconds (module docstring): the mean
    ratio seeing and blind, the share of the time a point is unseen (blind) and the km flown."""
    s = b.setup
    half = (s.vehicles + 1) // 2
    perf = [FLEET_PERFORMANCE[0]] * half + [FLEET_PERFORMANCE[1]] * (s.vehicles - half)
    cruise = np.array([p.cruise_m_s for p in perf])[:, None]
    accel = np.array([p.accel_m_s2 for p in perf])[:, None]
    length, duration = s.parade.length_m, s.parade.duration_s
    starts = np.arange(0.0, duration + 1e-9, window)
    plans = [b.plan(b.head_m(t) - length, b.head_m(t + window)) for t in starts]
    first, _ = plans[0]
    motions = [Motion.resting(p) for p in first.positions]
    headings = first.headings_rad.copy()
    here = first.positions.copy()
    departures: list[tuple[float, int, Motion, float]] = []  # (leaves, drone, motion, heading)
    flown_m = 0.0
    for k in range(1, len(plans)):
        formation, state = plans[k]
        table = state.flight_graph.table(here, formation.positions)
        cost = travel_time_s(table.lengths, cruise, accel) + MOVE_OVERHEAD_S
        cost = np.where(table.lengths > 1.5, cost, 0.0)
        rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e9))
        for i, j in zip(rows, cols, strict=True):
            if cost[i, j] > 0:
                leave = max(starts[k] - cost[i, j], starts[k - 1])
                path = table.path(int(i), int(j))
                departures.append((leave, int(i), Motion(leave, leave + cost[i, j], path),
                                   float(formation.headings_rad[j])))  # fmt: skip
                flown_m += float(table.lengths[i, j])
        here = formation.positions[cols[np.argsort(rows)]]
    departures.sort(key=lambda d: d[0])
    state = plans[-1][1]
    seeing: list[float] = []
    blind: list[float] = []
    nxt = 0
    for t in np.arange(0.0, duration + 1e-9, 1.0):
        while nxt < len(departures) and departures[nxt][0] <= t:
            _, i, motion, heading = departures[nxt]
            motions[i], headings[i] = motion, heading
            nxt += 1
        best = b.best_at(float(np.round(t / STEP_S) * STEP_S))
        if best <= 0:
            continue
        where = [m.at(float(t)) for m in motions]
        pos = np.array([p for p, _ in where])
        still = np.array([not moving for _, moving in where])
        _, points = state.route_points(s.parade.instance(float(t)))
        for out, keep in ((seeing, np.ones(s.vehicles, dtype=bool)), (blind, still)):
            cov = realized_coverage(
                state.scene, points, pos[keep], np.full(int(keep.sum()), state.camera.altitude_m),
                headings[keep], state.camera,
            )  # fmt: skip
            out.append(min(float(cov.min()) / best, 1.0) if len(cov) else 0.0)
    return {
        "seeing": _mean(seeing),
        "blind": _mean(blind),
        "unseen_pct_blind": 100.0 * float(np.mean(np.array(blind) <= 0)) if blind else None,
        "flown_km": flown_m / 1e3,
    }


def _mean(values: Sequence[float | None]) -> float | None:
    kept = [v for v in values if v is not None]
    return float(np.mean(kept)) if kept else None


def measure(city: str, vehicles: int) -> dict[str, Any]:
    """The staleness and window figures of one city and fleet (module docstring)."""
    b = _Bound.of(city, vehicles)
    length = b.setup.parade.length_m
    stale: dict[str, float | None] = {}
    per_moment: list[list[float | None]] = []
    for t in b.moments(max(STALE_S)):
        formation, state = b.plan(b.head_m(t) - length, b.head_m(t))
        per_moment.append([b.ratio(formation, state, t + d) for d in STALE_S])
    for i, d in enumerate(STALE_S):
        stale[f"{d:g}"] = _mean([row[i] for row in per_moment])
    windows: dict[str, dict[str, float | None]] = {}
    for window in WINDOWS_S:
        means, worst = [], []
        for t in b.moments(max(WINDOWS_S)):
            formation, state = b.plan(b.head_m(t) - length, b.head_m(t + window))
            taus = np.arange(0.0, window + 1e-9, STEP_S)
            ratios = [r for tau in taus if (r := b.ratio(formation, state, t + tau)) is not None]
            if ratios:
                means.append(float(np.mean(ratios)))
                worst.append(float(np.min(ratios)))
        windows[f"{window:g}"] = {"mean": _mean(means), "worst": _mean(worst)}
    flights = {f"{w:g}": flown(b, w) for w in FLOWN_S}
    return {
        "city": city, "vehicles": vehicles, "stale": stale, "windows": windows, "flown": flights,
    }  # fmt: skip


def _num(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cities", default="report", help="report,munich")
    parser.add_argument("--vehicles", default="6", help="6,12")
    parser.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = parser.parse_args(argv)
    cities = [c for c in args.cities.split(",") if c]
    if any(c not in SCENARIOS for c in cities):
        parser.error(f"cities: {', '.join(SCENARIOS)}")
    rows = [measure(c, int(n)) for c in cities for n in args.vehicles.split(",") if n]
    print("== realized bound: teleporting drones against best(t) (#13)")
    head = ["city", "veh", *(f"stale {d:g}s" for d in STALE_S)]
    head += [f"window {w:g}s mean/worst" for w in WINDOWS_S]
    body = [
        [r["city"], str(r["vehicles"]), *(_num(r["stale"][f"{d:g}"]) for d in STALE_S)]
        + [
            f"{_num(r['windows'][f'{w:g}']['mean'])}/{_num(r['windows'][f'{w:g}']['worst'])}"
            for w in WINDOWS_S
        ]
        for r in rows
    ]
    print(table(head, body))
    print("  stale d: a formation best for one moment, d parade s later, over best then;")
    print("  window D: a formation planned for the parade's next D s, kept D s (its mean and")
    print("  worst moment): what re-planning every D s with no flight time gets")
    head = ["city", "veh", *(f"flown {w:g}s seeing/blind" for w in FLOWN_S), "km (10 s)"]
    body = [
        [r["city"], str(r["vehicles"])]
        + [
            f"{_num(r['flown'][f'{w:g}']['seeing'])}/{_num(r['flown'][f'{w:g}']['blind'])}"
            for w in FLOWN_S
        ]
        + [f"{r['flown'][f'{FLOWN_S[0]:g}']['flown_km']:.1f}"]
        for r in rows
    ]
    print(table(head, body))
    print("  flown D: those formations one after the other, flown at the autopilots' speeds")
    print("  with perfect timing (each drone there when its window starts)")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
