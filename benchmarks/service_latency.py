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

Twice, in one process, each on its own service and simulated fleet: **reactive** (the updates
without a timestamp: each plan is for the route as posted) and **ahead** (the same updates
with the ``properties.timestamp`` of a parade walking :data:`PARADE_SPEED_M_S`, so the
service plans the horizon ahead of the parade, :mod:`service.planning_ahead`). Each plan's
``properties.planned_for.mode`` is counted, so a run says how many of its plans really were
ahead (the first timed update, and steps where the parade stands still, plan as posted). In
the ahead run the mission's ``anticipation.replan_s`` is 0: its predicted re-plans between
updates would be plans no POST waits for, competing for the CPU with the measured ones.

Before the timed parade one warm-up update lifts the vehicles off (takeoffs) and is not
counted; between timed steps the benchmark waits until the vehicles are where they were sent
(at most 5 s), as in a parade whose updates come every few seconds.

``python -m benchmarks.service_latency [--quick] [--modes reactive,ahead]`` runs it alone;
``run(ctx)`` is the hook of ``python -m benchmarks``; :func:`measure` (``quick: bool``,
``modes``) returns the numbers.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime, timedelta
from typing import Any

import httpx

from benchmarks.sim_service import service_on_sims, wait
from fleet.sim import FAST_OVERRIDES, fleet_configs
from fleet.types import GeoPosition
from planner.scenarios import ParadeScenario, report_city
from service.scenario_geojson import scenario_frame, scenario_mission_body, scenario_route_bodies

NAME = "service_latency"
DESCRIPTION = (
    "e2e POST route -> last goto sent, 12 simulated vehicles, n=2048, reactive and ahead plans;"
    " updates/s"
)

VEHICLES = 12
CANDIDATES = 2048
TARGET_MEDIAN_MS = 150.0
TARGET_P95_MS = 300.0
#: How long a step waits for every vehicle's first command before it counts as incomplete.
SENT_WAIT_S = 10.0
#: The ahead run's parade pace, m/s (``benchmarks.realized``'s): a step's timestamp is the
#: parade's walk to it at this pace.
PARADE_SPEED_M_S = 1.3
#: The ahead run's parade clock (in the past: no check takes it for a future observation).
PARADE_EPOCH = datetime(2025, 6, 1, 10, 0, tzinfo=UTC)
MODES: tuple[str, ...] = ("reactive", "ahead")
_FAST_SIM: dict[str, float] = {**FAST_OVERRIDES, "auto_disarm_s": 120.0}


def _percentile(values: Sequence[float], q: float) -> float:
    ordered = sorted(values)
    if not ordered:
        return float("nan")
    k = (len(ordered) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (k - lo)


def parade_times_s(scenario: ParadeScenario) -> list[float]:
    """Each step's parade time, seconds from the first: the walk to it at
    :data:`PARADE_SPEED_M_S` (the head's advance, or the tail's once the head has stopped at
    the route's end)."""
    head = [float(h) for h in scenario.head_m]
    tail = [float(t) for t in scenario.tail_m]
    out = [0.0]
    for k in range(1, len(head)):
        advance = max(head[k] - head[k - 1], tail[k] - tail[k - 1], 0.0)
        out.append(out[-1] + advance / PARADE_SPEED_M_S)
    return out


async def _measure(quick: bool, mode: str = "reactive") -> dict[str, Any]:
    scenario = report_city()
    frame = scenario_frame(scenario)
    lon, lat = frame.to_lonlat([20.0, 15.0]).tolist()
    home = GeoPosition(lat, lon, scenario.geodetic_origin[2])
    # the overrides are SimConfig float fields; mypy cannot tell them from first_sysid: int
    configs = fleet_configs(VEHICLES, "mixed", home, spacing_m=15.0, **_FAST_SIM)  # type: ignore[arg-type]
    steps = list(range(scenario.steps)) if not quick else list(range(0, scenario.steps, 5))
    async with service_on_sims(configs) as (client, link, sims, headers):
        return await _parade(client, link, sims, scenario, steps, headers, quick, mode=mode)


async def _parade(
    client: httpx.AsyncClient,
    link: Any,
    sims: Any,
    scenario: Any,
    steps: list[int],
    headers: dict[str, str],
    quick: bool,
    candidates: int = CANDIDATES,
    mode: str = "reactive",
) -> dict[str, Any]:
    """The timed parade (module docstring); ``mode`` ``ahead``: the updates carry their
    timestamps (the warm-up does not: it is planned as posted)."""
    vehicles = [f"d{i}" for i in range(1, VEHICLES + 1)]
    extra: dict[str, Any] = {}
    if mode == "ahead":
        extra["anticipation"] = {"mode": "ahead", "replan_s": 0.0}
    body = scenario_mission_body(
        scenario,
        vehicles=vehicles,
        robots=VEHICLES,
        candidates=candidates,
        auto_dispatch=True,
        **extra,
    )
    r = await client.post("/v1/missions", json=body, headers=headers)
    r.raise_for_status()
    mission = r.json()["id"]
    routes = scenario_route_bodies(scenario, steps=[steps[0], *steps])
    if mode == "ahead":
        times = parade_times_s(scenario)
        for route, step in zip(routes[1:], steps, strict=True):
            stamp = PARADE_EPOCH + timedelta(seconds=times[step])
            route["properties"]["timestamp"] = stamp.isoformat()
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
    planned_for: dict[str, int] = {}
    ahead_latencies: list[float] = []
    for route in routes[1:]:
        start, answered_at, plan = await post(route)
        seq = plan["properties"]["seq"]
        planned = (plan["properties"].get("planned_for") or {}).get("mode", "none")
        planned_for[planned] = planned_for.get(planned, 0) + 1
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
            if planned == "ahead":
                ahead_latencies.append(latencies[-1])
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
            if planned == "ahead":
                ahead_latencies.append(latencies[-1])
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
        "mode": mode,
        "planned_for": planned_for,
        # the ahead run's steps that were planned ahead only (its first timed update is not)
        "e2e_ahead_plans_median_ms": statistics.median(ahead_latencies)
        if ahead_latencies
        else float("nan"),
        "e2e_ahead_plans_p95_ms": _percentile(ahead_latencies, 0.95),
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


def measure(quick: bool = False, modes: Sequence[str] = MODES) -> dict[str, Any]:
    """Run the benchmark (``quick``: every 5th step only) once per mode of ``modes``, one
    after the other in this process, and return their numbers: the reactive run's at the top
    level (as before the ahead run existed), every run's under ``runs``."""
    runs = {mode: asyncio.run(_measure(quick, mode)) for mode in modes}
    first = runs[modes[0]]
    return {
        **first,
        "runs": runs,
        "meets_targets": all(r["meets_targets"] for r in runs.values()),
    }


def _row(label: str, values: Sequence[str], note: str = "") -> str:
    return f"  {label:<34}" + "".join(f"{v:>20}" for v in values) + (f"   {note}" if note else "")


def _ms(median: float, p95: float) -> str:
    return f"{median:7.1f} / {p95:7.1f}"


def _print(result: dict[str, Any]) -> None:
    runs: dict[str, dict[str, Any]] = result.get("runs") or {result.get("mode", "reactive"): result}
    any_run = next(iter(runs.values()))
    print(
        f"  {any_run['vehicles']} vehicles, n={any_run['candidates']}, {any_run['steps']} steps"
        f"{' (quick)' if any_run['quick'] else ''}; ahead: timestamps of a parade walking"
        f" {PARADE_SPEED_M_S} m/s"
    )
    modes = list(runs)
    print(_row("metric (median / p95 ms)", modes, "target"))
    target = f"<= {TARGET_MEDIAN_MS:.0f} / {TARGET_P95_MS:.0f} ms"
    print(
        _row(
            "e2e POST route -> last goto",
            [_ms(r["e2e_median_ms"], r["e2e_p95_ms"]) for r in runs.values()],
            target,
        )
    )
    if "ahead" in runs:
        print(
            _row(
                "e2e, the steps planned ahead",
                [
                    _ms(r["e2e_ahead_plans_median_ms"], r["e2e_ahead_plans_p95_ms"])
                    for r in runs.values()
                ],
                target,
            )
        )
    print(
        _row(
            "e2e, vehicles not held",
            [_ms(r["e2e_unhindered_median_ms"], r["e2e_unhindered_p95_ms"]) for r in runs.values()],
        )
    )
    print(
        _row(
            "planner step (compute_ms)",
            [_ms(r["planner_median_ms"], r["planner_p95_ms"]) for r in runs.values()],
        )
    )
    print(
        _row(
            "service overhead (median)",
            [f"{r['e2e_median_ms'] - r['planner_median_ms']:7.1f}" for r in runs.values()],
        )
    )
    print(
        _row(
            "plans: ahead / reactive",
            [
                f"{r['planned_for'].get('ahead', 0)} / {r['planned_for'].get('reactive', 0)}"
                for r in runs.values()
            ],
        )
    )
    print(
        _row(
            "route answered / dispatch started",
            [
                f"{r['route_answer_median_ms']:.1f} / {r['dispatch_start_median_ms']:.1f}"
                for r in runs.values()
            ],
        )
    )
    print(
        _row(
            "steps with a first goto held / partial",
            [
                f"{r['steps_with_airspace_waits']} / {r['steps_with_partial_first_gotos']}"
                for r in runs.values()
            ],
        )
    )
    print(
        _row(
            "formation complete ms (done in 5 s)",
            [
                f"{r['formation_complete_median_ms']:.0f}"
                f" ({r['steps'] - r['steps_still_flying_at_next_update']}/{r['steps']})"
                for r in runs.values()
            ],
        )
    )
    print(
        _row(
            "route updates/s, dispatch off",
            [f"{r['updates_per_s_dispatch_off']:.1f}" for r in runs.values()],
        )
    )
    print(
        _row(
            f"dispatches incomplete in {SENT_WAIT_S:.0f} s",
            [str(r["incomplete_dispatches"]) for r in runs.values()],
        )
    )
    print(_row("targets met", [str(r["meets_targets"]) for r in runs.values()]))


def run(ctx: Any) -> dict[str, Any]:
    """The ``python -m benchmarks`` hook: ``ctx.quick`` picks the quick mode."""
    result = measure(bool(getattr(ctx, "quick", False)))
    _print(result)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.service_latency")
    parser.add_argument("--quick", action="store_true", help="every 5th parade step only")
    parser.add_argument(
        "--modes",
        default=",".join(MODES),
        help="comma-separated runs, in order (default: reactive,ahead)",
    )
    args = parser.parse_args(argv)
    modes = [m for m in args.modes.split(",") if m]
    if not modes or any(m not in MODES for m in modes):
        parser.error(f"--modes: each of {', '.join(MODES)}")
    print(f"== {NAME}: {DESCRIPTION}")
    _print(measure(args.quick, modes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
