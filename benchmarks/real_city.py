"""A real city: the Munich Altstadt extract of OpenStreetMap, planned and flown.

The scenario is :func:`service.munich.munich_scenario` (1,360 buildings and parts with 12,000+
footprint vertices within 250 m of a 2.7 km procession route along the streets, 58 % without a
height; 70 steps, the head 40 m further at each). 12 vehicles, ``n = 4096`` candidates placed
where they see the planned route. Measured:

* **mission creation**: the mission body validated (``MissionCreate``) and its planning state
  built (buildings, candidates in the route's visibility region, conflict graph, flight graph)
  -- what ``POST /v1/missions`` does before it stores;
* **planner step** per route update (``PlanningState.plan``: coverage from the sight cache,
  the max-min solve, the assignment over flight paths), vehicles starting where the previous
  plan put them;
* **coverage against a dense optimum**: for every step whose plan has min coverage 0, the
  route points are checked against a 4 m grid of every free position within reach that a
  vehicle can fly to from the streets (:func:`planner.visible_candidates.reachable_region`): a point
  some grid position sees but no candidate does is the candidates' fault; and the solver is run
  on the grid itself (its min coverage is a lower bound of the dense optimum);
* **service end to end** (route POST -> last goto sent) on 12 simulated vehicles, as
  :mod:`benchmarks.service_latency` does for the report's city;
* **a dense plaza**: a parade over a coverage matrix where each of 4096 candidates sees a
  window of 10 % of the route points (an open square), solved step by step with the default
  method and warm starts as the service does, beside a street-like sparse one (1 %) in the
  same process; the local search's share is reported apart.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import statistics
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import shapely

from benchmarks.common import table
from benchmarks.service_latency import SENT_WAIT_S, _parade
from benchmarks.sim_service import service_on_sims
from fleet.sim import FAST_OVERRIDES
from planner.candidates import sample_candidates
from planner.coverage import compute_coverage
from planner.scenarios import ParadeScenario
from planner.separation import conflict_graph
from planner.solve import solve
from planner.visibility import line_of_sight
from planner.visible_candidates import candidate_region
from service.demo import home_points_enu, sim_configs
from service.munich import munich_scenario
from service.planning import PlanningState
from service.scenario_geojson import scenario_mission_body
from service.schemas import MissionCreate

NAME = "real_city"
DESCRIPTION = "Munich (OpenStreetMap), 12 vehicles, n=4096: creation, step, coverage, e2e"

VEHICLES = 12
CANDIDATES = 4096
TARGET_CREATE_S = 3.0
TARGET_STEP_MEDIAN_MS = 50.0
TARGET_STEP_MAX_MS = 150.0
TARGET_E2E_MEDIAN_MS = 150.0
TARGET_E2E_P95_MS = 300.0
#: Spacing of the dense grid of free positions, metres.
DENSE_GRID_M = 4.0


def _vehicles() -> list[str]:
    return [f"d{i}" for i in range(1, VEHICLES + 1)]


def _body(scenario: ParadeScenario, **extra: Any) -> dict[str, Any]:
    return scenario_mission_body(
        scenario, vehicles=_vehicles(), robots=VEHICLES, candidates=CANDIDATES, **extra
    )


def _dense_check(state: PlanningState, points: np.ndarray, route: np.ndarray) -> dict[str, Any]:
    """For a step planned with min coverage 0: is any route point seen by a free position but
    by no candidate, and what does the solver reach on the dense grid itself?"""
    scene, camera = state.scene, state.camera
    # free positions a vehicle can reach (not a courtyard walled in by unknown heights)
    region = candidate_region(
        scene,
        points,
        camera.reach_m,
        clearance_m=state.clearance_m,
        standoff_m=state.standoff_m,
        within=state.reachable,
    )
    x0, y0, x1, y1 = region.bounds
    xs, ys = np.meshgrid(np.arange(x0, x1, DENSE_GRID_M), np.arange(y0, y1, DENSE_GRID_M))
    grid = np.column_stack([xs.ravel(), ys.ravel()])
    grid = grid[shapely.contains_xy(region, grid[:, 0], grid[:, 1])]
    dense = compute_coverage(scene, points, grid, camera).matrix
    ours = compute_coverage(scene, points, state.candidates, camera, cache=state.cache).matrix
    dist = np.asarray(
        shapely.distance(shapely.points(state.candidates), shapely.linestrings(route))
    )
    ours = ours[:, dist >= state.standoff_m]
    fault = int(np.sum((dense.max(axis=1) > 0) & (ours.max(axis=1) <= 0)))
    dense_min = 0.0
    if dense.shape[1] >= VEHICLES and (dense.max(axis=1) > 0).all():
        dense_min = float(solve(dense, VEHICLES, guards=grid, time_limit_s=30.0).min_coverage)
    return {"grid": len(grid), "points_candidates_miss": fault, "dense_min": dense_min}


def planner_part(quick: bool) -> dict[str, Any]:
    """Mission creation and every step's planner time and coverage, in this process."""
    scenario = munich_scenario()
    body = _body(scenario)
    t0 = time.perf_counter()
    spec = MissionCreate.model_validate(body)
    state = PlanningState(spec, CANDIDATES)
    create_s = time.perf_counter() - t0
    vehicles = _vehicles()
    starts = home_points_enu(scenario, VEHICLES)
    speeds = np.tile([10.0, 3.0], (VEHICLES, 1))
    steps = range(0, scenario.steps, 7) if quick else range(scenario.steps)
    compute: list[float] = []
    mins: list[float] = []
    zero_steps: list[dict[str, Any]] = []
    warm = None
    for k in steps:
        route = np.asarray(scenario.instances[k])
        state = state.extended(*state.route_points(route)) or state
        result = state.plan(route, vehicles, starts, VEHICLES, warm_start=warm, speeds=speeds)
        compute.append(result.compute_ms)
        mins.append(result.min_coverage)
        if result.min_coverage <= 0:
            zero_steps.append({"step": k, **_dense_check(state, result.points, route)})
        warm = result.candidate_indices
        order = [vehicles.index(v) for v in result.vehicles]
        starts = starts.copy()
        starts[order] = result.positions
    violations = [z for z in zero_steps if z["points_candidates_miss"] or z["dense_min"] > 0]
    # how many candidates see the route at all: the route's, and as many uniform ones
    route_points = state.served if state.served is not None else np.zeros((0, 2))
    uniform = sample_candidates(
        state.scene, state.n, None, clearance_m=state.clearance_m, standoff_m=0.0, seed=0
    )
    sees = {
        label: int(
            line_of_sight(
                state.scene,
                route_points,
                c,
                state.camera.altitude_m,
                max_distance_m=state.camera.reach_m,
            )
            .any(axis=0)
            .sum()
        )
        for label, c in (("route", state.candidates), ("uniform", uniform))
    }
    return {
        "buildings": len(scenario.buildings),
        "vertices": int(sum(len(b.footprint) + sum(map(len, b.holes)) for b in scenario.buildings)),
        "unknown_heights": int(sum(b.height_m is None for b in scenario.buildings)),
        "route_m": float(np.hypot(*np.diff(scenario.route, axis=0).T).sum()),
        "steps": len(compute),
        "candidates": state.n,
        "create_s": create_s,
        "step_median_ms": float(np.median(compute)),
        "step_max_ms": float(np.max(compute)),
        "min_coverage_median": float(np.median(mins)),
        "steps_min_coverage_zero": len(zero_steps),
        "zero_steps": zero_steps,
        "steps_zero_where_dense_is_not": len(violations),
        "candidates_seeing_the_route": sees,
    }


async def _e2e(quick: bool) -> dict[str, Any]:
    scenario = munich_scenario()
    configs = [
        dataclasses.replace(c, **{**FAST_OVERRIDES, "auto_disarm_s": 120.0})  # type: ignore[arg-type]
        for c in sim_configs(scenario, VEHICLES, "mixed", speedup=1.0)
    ]
    steps = list(range(0, scenario.steps, 5)) if quick else list(range(scenario.steps))
    async with service_on_sims(configs) as (client, link, sims, headers):
        return await _parade(
            client, link, sims, scenario, steps, headers, quick, candidates=CANDIDATES
        )


def plaza_part(steps: int = 20) -> dict[str, Any]:
    """The default solver over a parade across an open plaza and down a street, 4096
    candidates: in the plaza every candidate sees a window of 10 % of the 400 route points,
    in the street 1 %; each step is the next 100 points (5 further on), warm-started from
    the step before, as the service solves them."""
    m, n = 400, CANDIDATES
    out: dict[str, Any] = {}
    for label, width in (("dense_plaza", m // 10), ("sparse_street", m // 100)):
        rng = np.random.default_rng(0)
        A = np.zeros((m, n))
        x = np.linspace(-1.0, 1.0, width)
        for j, s in enumerate(rng.integers(0, m - width, size=n)):
            A[s : s + width, j] = (1.0 - x * x) * rng.uniform(0.3, 1.0)
        guards = rng.uniform(0.0, 600.0, size=(n, 2))
        conflicts = conflict_graph(guards, 10.0)
        total, local = [], []
        warm = None
        for k in range(steps):
            rows = slice(5 * k, 5 * k + 100)
            sel = solve(A[rows], VEHICLES, conflicts=conflicts, warm_start=warm, time_limit_s=10.0)
            warm = sel.selected
            total.append(sel.seconds * 1000.0)
            local.append(sel.seconds_local_search * 1000.0)
        out[f"{label}_median_ms"] = statistics.median(total[1:])
        out[f"{label}_max_ms"] = max(total[1:])
        out[f"{label}_local_search_median_ms"] = statistics.median(local[1:])
        out[f"{label}_local_search_max_ms"] = max(local[1:])
    return out


def measure(quick: bool = False) -> dict[str, Any]:
    """Every part; the targets' verdict in ``meets_targets``."""
    planner = planner_part(quick)
    e2e = asyncio.run(_e2e(quick))
    plaza = plaza_part(8 if quick else 20)
    result = {"planner": planner, "e2e": e2e, "plaza": plaza, "quick": quick}
    result["meets_targets"] = bool(
        planner["create_s"] <= TARGET_CREATE_S
        and planner["step_median_ms"] <= TARGET_STEP_MEDIAN_MS
        and planner["step_max_ms"] <= TARGET_STEP_MAX_MS
        and planner["steps_zero_where_dense_is_not"] == 0
        and e2e["e2e_median_ms"] <= TARGET_E2E_MEDIAN_MS
        and e2e["e2e_p95_ms"] <= TARGET_E2E_P95_MS
        and plaza["dense_plaza_local_search_max_ms"] <= TARGET_STEP_MEDIAN_MS
    )
    return result


def _print(result: dict[str, Any]) -> None:
    p, e, z = result["planner"], result["e2e"], result["plaza"]
    print(
        f"  Munich: {p['buildings']} buildings, {p['vertices']} vertices, {p['unknown_heights']}"
        f" without a height; route {p['route_m']:.0f} m, {p['steps']} steps; {p['candidates']}"
        f" candidates{' (quick)' if result['quick'] else ''}"
    )
    rows = [
        ["mission creation (s)", p["create_s"], "", f"<= {TARGET_CREATE_S:g}"],
        [
            "planner step (ms)",
            p["step_median_ms"],
            p["step_max_ms"],
            f"<= {TARGET_STEP_MEDIAN_MS:g} / {TARGET_STEP_MAX_MS:g}",
        ],
        [
            "e2e route -> last goto (ms)",
            e["e2e_median_ms"],
            e["e2e_p95_ms"],
            f"<= {TARGET_E2E_MEDIAN_MS:g} / {TARGET_E2E_P95_MS:g} (p95)",
        ],
        ["dense plaza solve (ms)", z["dense_plaza_median_ms"], z["dense_plaza_max_ms"], ""],
        [
            "  of it local search (ms)",
            z["dense_plaza_local_search_median_ms"],
            z["dense_plaza_local_search_max_ms"],
            "<= 50",
        ],
        ["sparse street solve (ms)", z["sparse_street_median_ms"], z["sparse_street_max_ms"], ""],
        [
            "  of it local search (ms)",
            z["sparse_street_local_search_median_ms"],
            z["sparse_street_local_search_max_ms"],
            "",
        ],
    ]
    print(table(["metric", "median", "max", "target"], rows))
    print(
        f"  min coverage median {p['min_coverage_median']:.3f}; steps with min coverage 0:"
        f" {p['steps_min_coverage_zero']}, of them where a free position does better:"
        f" {p['steps_zero_where_dense_is_not']}"
    )
    seeing = p["candidates_seeing_the_route"]
    print(
        f"  candidates that see the route: {seeing['route']} of {p['candidates']} placed for it,"
        f" {seeing['uniform']} of as many uniform ones"
    )
    if e["incomplete_dispatches"]:
        print(f"  dispatches not complete within {SENT_WAIT_S:.0f} s: {e['incomplete_dispatches']}")
    print(f"  targets met: {result['meets_targets']}")


def run(ctx: Any) -> dict[str, Any]:
    """The ``python -m benchmarks`` hook."""
    result = measure(bool(getattr(ctx, "quick", False)))
    _print(result)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.real_city")
    parser.add_argument("--quick", action="store_true", help="every 7th / 5th step only")
    parser.add_argument("--planner-only", action="store_true", help="no simulated fleet")
    args = parser.parse_args(argv)
    print(f"== {NAME}: {DESCRIPTION}")
    if args.planner_only:
        result = {"planner": planner_part(args.quick)}
        print(result["planner"])
        return 0
    _print(measure(args.quick))
    return 0


if __name__ == "__main__":
    sys.exit(main())
