"""End-to-end service latency: ``POST .../route`` to the last goto sent, 12 simulated vehicles.

The production app (:func:`service.assembly.build_app`) runs in this process with its real
parts: SQLite on a temporary file, the planner, the dispatcher and MAVSDK over loopback UDP to
12 simulated vehicles (fast flavour: 40 m/s). An httpx client calls it through ASGI (no TCP).
The mission is the report's study with ``n = 2048`` candidates, 12 robots, auto-dispatch on.

Measured per route update of the 37-step parade:

* **e2e latency** -- from just before the client sends ``POST /v1/missions/{id}/route`` to
  the moment the dispatcher sends the *last* vehicle's first command of the new plan (its
  goto, written to the command log just before the fleet sends it), i.e. until all 12
  vehicles have been commanded; later gotos of the same order (the next waypoints) wait for
  the vehicle to reach the previous one and are flight time, not service latency; a step whose
  vehicles are not all commanded within ``SENT_WAIT_S`` counts as that long (and fails the
  targets);
* the **planner's own step time** (the plan's ``compute_ms``) beside it, so the service's
  overhead shows;
* **route updates per second** with dispatch off: a second mission (auto-dispatch off) fed
  the 37 updates back to back by one client.

Before the timed parade one warm-up update lifts the vehicles off (takeoffs) and is not
counted; between timed steps the benchmark waits until the vehicles are where they were sent
(at most 5 s), as in a parade whose updates come every few seconds.

``python -m benchmarks.service_latency [--quick]`` runs it alone; ``run(ctx)`` is the hook of
``python -m benchmarks``; :func:`measure` (``quick: bool``) returns the numbers.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from collections.abc import Sequence
from typing import Any

import httpx

from benchmarks.sim_service import service_on_sims, wait
from fleet.sim import FAST_OVERRIDES, fleet_configs
from fleet.types import GeoPosition
from planner.scenarios import report_city
from service.scenario_geojson import scenario_frame, scenario_mission_body, scenario_route_bodies

NAME = "service_latency"
DESCRIPTION = "e2e POST route -> last goto sent, 12 simulated vehicles, n=2048; updates/s"

VEHICLES = 12
CANDIDATES = 2048
TARGET_MEDIAN_MS = 150.0
TARGET_P95_MS = 300.0
#: How long a step waits for every vehicle's first command before it counts as incomplete.
SENT_WAIT_S = 10.0
_FAST_SIM: dict[str, float] = {**FAST_OVERRIDES, "auto_disarm_s": 120.0}


def _percentile(values: Sequence[float], q: float) -> float:
    ordered = sorted(values)
    if not ordered:
        return float("nan")
    k = (len(ordered) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (k - lo)


async def _measure(quick: bool) -> dict[str, Any]:
    scenario = report_city()
    frame = scenario_frame(scenario)
    lon, lat = frame.to_lonlat([20.0, 15.0]).tolist()
    home = GeoPosition(lat, lon, scenario.geodetic_origin[2])
    # the overrides are SimConfig float fields; mypy cannot tell them from first_sysid: int
    configs = fleet_configs(VEHICLES, "mixed", home, spacing_m=15.0, **_FAST_SIM)  # type: ignore[arg-type]
    steps = list(range(scenario.steps)) if not quick else list(range(0, scenario.steps, 5))
    async with service_on_sims(configs) as (client, link, sims, headers):
        return await _parade(client, link, sims, scenario, steps, headers, quick)


async def _parade(
    client: httpx.AsyncClient,
    link: Any,
    sims: Any,
    scenario: Any,
    steps: list[int],
    headers: dict[str, str],
    quick: bool,
    candidates: int = CANDIDATES,
) -> dict[str, Any]:
    vehicles = [f"d{i}" for i in range(1, VEHICLES + 1)]
    body = scenario_mission_body(
        scenario, vehicles=vehicles, robots=VEHICLES, candidates=candidates, auto_dispatch=True
    )
    r = await client.post("/v1/missions", json=body, headers=headers)
    r.raise_for_status()
    mission = r.json()["id"]
    routes = scenario_route_bodies(scenario, steps=[steps[0], *steps])
    dispatcher = link.dispatcher

    def settled() -> bool:
        return all(dispatcher.state(v) in ("arrived", "failed", "idle") for v in vehicles)

    async def post(route: dict[str, Any]) -> tuple[float, float, dict[str, Any]]:
        start = time.monotonic()
        r = await client.post(f"/v1/missions/{mission}/route", json=route, headers=headers)
        r.raise_for_status()
        return start, time.monotonic(), r.json()

    # warm-up: take off and settle (not timed)
    await post(routes[0])
    await wait(settled, 30.0)
    latencies: list[float] = []
    latencies_unhindered: list[float] = []
    waits: list[int] = []
    partials: list[int] = []
    answered: list[float] = []
    started: list[float] = []
    spread: list[list[float]] = []
    compute: list[float] = []
    incomplete = 0
    unsettled = 0
    formation: list[float] = []
    for route in routes[1:]:
        start, answered_at, plan = await post(route)
        seq = plan["properties"]["seq"]
        compute.append(float(plan["properties"]["compute_ms"]))
        robots = int(plan["properties"]["robots"])

        def sent(seq: int = seq, robots: int = robots) -> bool:
            return any(
                rec.seq == seq and len(rec.first_sent_s) + len(rec.on_station) >= robots
                for rec in dispatcher.history
                if rec.mission_id == mission
            )

        if await wait(sent, SENT_WAIT_S):
            record = next(
                rec for rec in dispatcher.history if rec.mission_id == mission and rec.seq == seq
            )
            last = record.last_first_command_s
            assert last is not None
            latencies.append((last - start) * 1000.0)
            unhindered = record.last_unhindered_first_command_s
            if unhindered is not None:
                latencies_unhindered.append((unhindered - start) * 1000.0)
            waits.append(len(record.waited))
            partials.append(len(record.partial))
            answered.append((answered_at - start) * 1000.0)
            started.append((record.started_s - start) * 1000.0)
            firsts = sorted((t - start) * 1000.0 for t in record.first_sent_s.values())
            spread.append(firsts)
        else:
            # a vehicle never commanded counts, as the wait's length (a lower bound): leaving
            # it out would flatter the percentiles with the worst steps removed
            incomplete += 1
            latencies.append(SENT_WAIT_S * 1000.0)
        if await wait(settled, 5.0):
            formation.append((time.monotonic() - start) * 1000.0)
        else:
            unsettled += 1

    # throughput with dispatch off: a second mission, the same updates back to back
    body_off = {**body, "auto_dispatch": False, "name": "throughput"}
    r = await client.post("/v1/missions", json=body_off, headers=headers)
    r.raise_for_status()
    mission_off = r.json()["id"]
    t0 = time.perf_counter()
    for route in routes[1:]:
        r = await client.post(f"/v1/missions/{mission_off}/route", json=route, headers=headers)
        r.raise_for_status()
    throughput = len(routes[1:]) / (time.perf_counter() - t0)

    result: dict[str, Any] = {
        "vehicles": VEHICLES,
        "candidates": candidates,
        "steps": len(routes) - 1,
        "e2e_median_ms": statistics.median(latencies) if latencies else float("nan"),
        "e2e_p95_ms": _percentile(latencies, 0.95),
        "e2e_max_ms": max(latencies) if latencies else float("nan"),
        "e2e_unhindered_median_ms": statistics.median(latencies_unhindered)
        if latencies_unhindered
        else float("nan"),
        "e2e_unhindered_p95_ms": _percentile(latencies_unhindered, 0.95),
        "steps_with_airspace_waits": sum(1 for w in waits if w),
        "steps_with_partial_first_gotos": sum(1 for p in partials if p),
        "planner_median_ms": statistics.median(compute),
        "planner_p95_ms": _percentile(compute, 0.95),
        "incomplete_dispatches": incomplete,
        "steps_still_flying_at_next_update": unsettled,
        "formation_complete_median_ms": statistics.median(formation) if formation else float("nan"),
        "route_answer_median_ms": statistics.median(answered) if answered else float("nan"),
        "dispatch_start_median_ms": statistics.median(started) if started else float("nan"),
        "first_commands_ms": spread,
        "updates_per_s_dispatch_off": throughput,
        "target_median_ms": TARGET_MEDIAN_MS,
        "target_p95_ms": TARGET_P95_MS,
        "quick": quick,
    }
    result["meets_targets"] = bool(
        result["e2e_median_ms"] <= TARGET_MEDIAN_MS
        and result["e2e_p95_ms"] <= TARGET_P95_MS
        and incomplete == 0
    )
    return result


def measure(quick: bool = False) -> dict[str, Any]:
    """Run the benchmark (``quick``: every 5th step only) and return its numbers."""
    return asyncio.run(_measure(quick))


def _print(result: dict[str, Any]) -> None:
    print(
        f"  {result['vehicles']} vehicles, n={result['candidates']}, {result['steps']} steps"
        f"{' (quick)' if result['quick'] else ''}"
    )
    print("  metric                        median      p95    target")
    print(
        f"  e2e POST route -> last goto  {result['e2e_median_ms']:7.1f}"
        f"  {result['e2e_p95_ms']:7.1f}"
        f"   <= {TARGET_MEDIAN_MS:.0f} / {TARGET_P95_MS:.0f} ms"
    )
    print(
        f"  e2e, vehicles not held       {result['e2e_unhindered_median_ms']:7.1f}"
        f"  {result['e2e_unhindered_p95_ms']:7.1f}   (steps with a first command held"
        f" for airspace: {result['steps_with_airspace_waits']})"
    )
    print(
        f"  steps where a first goto flew the clear part of its motion only:"
        f" {result['steps_with_partial_first_gotos']}"
    )
    print(
        f"  formation complete (median ms, steps done within 5 s):"
        f" {result['formation_complete_median_ms']:.0f}"
        f" ({result['steps'] - result['steps_still_flying_at_next_update']}"
        f" of {result['steps']})"
    )
    print(
        f"  planner step (compute_ms)    {result['planner_median_ms']:7.1f}"
        f"  {result['planner_p95_ms']:7.1f}"
    )
    print(
        f"  service overhead (median)    "
        f"{result['e2e_median_ms'] - result['planner_median_ms']:7.1f}"
    )
    print(
        f"  route answered / dispatch started (median ms): "
        f"{result['route_answer_median_ms']:.1f} / {result['dispatch_start_median_ms']:.1f}"
    )
    print(f"  route updates/s, dispatch off: {result['updates_per_s_dispatch_off']:.1f}")
    if result["incomplete_dispatches"]:
        print(
            f"  dispatches not complete within {SENT_WAIT_S:.0f} s (counted as"
            f" {SENT_WAIT_S:.0f} s): {result['incomplete_dispatches']}"
        )
    print(f"  targets met: {result['meets_targets']}")


def run(ctx: Any) -> dict[str, Any]:
    """The ``python -m benchmarks`` hook: ``ctx.quick`` picks the quick mode."""
    result = measure(bool(getattr(ctx, "quick", False)))
    _print(result)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.service_latency")
    parser.add_argument("--quick", action="store_true", help="every 5th parade step only")
    args = parser.parse_args(argv)
    print(f"== {NAME}: {DESCRIPTION}")
    _print(measure(args.quick))
    return 0


if __name__ == "__main__":
    sys.exit(main())
