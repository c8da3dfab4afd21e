"""Formations at the real autopilots' speeds: 12 simulated vehicles at PX4's and ArduCopter's
defaults, the report's parade with an update every 60 s of parade time.

The simulated vehicles fly at their flavour's default speeds and accelerations (PX4 5 m/s,
3 m/s^2; ArduCopter 10 m/s, 2.5 m/s^2; fleet.sim), run ``SPEEDUP`` times faster than life
by scaling every rate alike (speeds x X, accelerations x X^2: the same trajectories in 1/X of
the time), half of them PX4, half ArduCopter. The app is the production one
(:mod:`benchmarks.sim_service`). Per route update:

* **formation time** -- from the route POST until every vehicle of the plan has arrived at its
  guard (the dispatcher's pilots say so);
* **planned time** -- the slowest vehicle's flight as the pilot flies it (a climb to its
  transit layer, the planner path one leg at a time, the descent, or the direct hop), each
  motion at that vehicle's own speeds and accelerations (:mod:`planner.kinematics`, the
  parameters read from the vehicle), with no wait for the others;
* holds and failed orders (none allowed: a vehicle still making progress is never failed).

Then the takeover latency: a PX4 pilot's stick override and an ArduCopter battery failsafe,
each timed from the simulated change to the service marking the vehicle taken over, and to the
last command the service sent it.

Times are reported in parade (real-life) seconds: wall seconds x SPEEDUP. The next update
comes 60 s after the last, or when the formation is complete if that takes longer (the first
ones, from the ground, do: takeoffs climb at 1.5 m/s on PX4).
Target (issue #12): every formation completes, no hold, formation <= 1.3 x planned.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import statistics
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

from benchmarks.sim_service import scale_to_speedup, service_on_sims, wait
from fleet.sim import fleet_configs
from fleet.types import GeoPosition, Performance
from planner.scenarios import report_city
from service.dispatch.legs import flight_time_s
from service.dispatch.pilot import FlightOrder, route_from
from service.scenario_geojson import scenario_frame, scenario_mission_body, scenario_route_bodies

NAME = "real_speeds"
DESCRIPTION = "formations at PX4 / ArduCopter default speeds, 12 vehicles, 60 s updates"

VEHICLES = 12
CANDIDATES = 1024
SPEEDUP = 5.0
UPDATE_S = 60.0  # parade time between route updates
TARGET_RATIO = 1.3


def _configs(home: GeoPosition) -> list[Any]:
    configs = fleet_configs(VEHICLES, "mixed", home, spacing_m=15.0)
    return [scale_to_speedup(cfg, SPEEDUP) for cfg in configs]


def planned_s(order: FlightOrder, here: GeoPosition, perf: Performance, tol_m: float) -> float:
    """The order flown alone, stop-and-go, at the vehicle's speeds (the pilot's motions)."""
    rest = route_from(order, here, tol_m)
    alt = order.guard_amsl_m if order.hop else order.layer_amsl_m
    points = [here]
    if not order.hop:
        points.append(GeoPosition(here.lat, here.lon, alt))
    points.extend(GeoPosition(w.lat, w.lon, alt) for w in rest)
    if not order.hop:
        points.append(GeoPosition(order.guard.lat, order.guard.lon, order.guard_amsl_m))
    return sum(flight_time_s(perf, a, b) for a, b in itertools.pairwise(points))


async def _measure(quick: bool) -> dict[str, Any]:
    scenario = report_city()
    frame = scenario_frame(scenario)
    lon, lat = frame.to_lonlat([20.0, 15.0]).tolist()
    home = GeoPosition(lat, lon, scenario.geodetic_origin[2])
    steps = list(range(scenario.steps)) if not quick else list(range(0, scenario.steps, 6))
    async with service_on_sims(_configs(home)) as (client, link, sims, headers):
        vehicles = [f"d{i}" for i in range(1, VEHICLES + 1)]
        body = scenario_mission_body(
            scenario, vehicles=vehicles, robots=VEHICLES, candidates=CANDIDATES
        )
        body["auto_dispatch"] = True
        r = await client.post("/v1/missions", json=body, headers=headers)
        r.raise_for_status()
        mission = r.json()["id"]
        dispatcher = link.dispatcher
        fleet = link.fleet
        tol = dispatcher.config.arrive_tolerance_m
        rows: list[dict[str, Any]] = []
        for route in scenario_route_bodies(scenario, steps=steps):
            start = time.monotonic()
            r = await client.post(f"/v1/missions/{mission}/route", json=route, headers=headers)
            r.raise_for_status()
            seq = r.json()["properties"]["seq"]

            def dispatched(seq: int = seq) -> bool:
                pilots = [dispatcher.pilot(v) for v in vehicles]
                return all(p.order is not None and p.order.seq == seq for p in pilots)

            await wait(dispatched, 5.0)
            here = {v: t.position for v, t in fleet.telemetry().items()}
            plans = []
            for v in vehicles:
                order = dispatcher.pilot(v).order
                pos = here.get(v)
                if order is not None and order.seq == seq and pos is not None:
                    plans.append(planned_s(order, pos, fleet.performance(v), tol))

            def arrived(seq: int = seq) -> bool:
                return all(
                    dispatcher.pilot(v).order is not None
                    and dispatcher.pilot(v).order.seq == seq  # type: ignore[union-attr]
                    and dispatcher.state(v) in ("arrived", "failed")
                    for v in vehicles
                )

            complete = await wait(arrived, 4 * UPDATE_S / SPEEDUP)
            took = (time.monotonic() - start) * SPEEDUP
            failed = [v for v in vehicles if dispatcher.state(v) == "failed"]
            rows.append(
                {
                    "seq": seq,
                    "formation_s": took if complete else None,
                    "planned_s": max(plans) * SPEEDUP if plans else None,
                    "failed": failed,
                }
            )
            left = UPDATE_S / SPEEDUP - (time.monotonic() - start)
            if left > 0:
                await wait(lambda: False, left, poll_s=0.1)
        holds = [c for c in dispatcher.store.commands(mission_id=mission) if c.command == "hold"]
        for hold in holds:  # each says why its order failed
            print(f"  hold {hold.vehicle}: {hold.payload}")
        takeovers: dict[str, dict[str, Any]] = {}
        for vid, change in (("d1", "rc_override"), (f"d{VEHICLES}", "battery")):
            t0_wall, t0 = datetime.now(UTC), time.monotonic()
            handle = next(h for h in sims.handles if f"d{h.sysid}" == vid)
            if change == "rc_override":
                handle.rc_override()
            else:
                handle.failsafe(change)

            def taken(vid: str = vid) -> bool:
                return vid in dispatcher.taken_over

            seen = await wait(taken, 5.0)
            await wait(lambda: False, 2.0)
            sent = [c.sent_at for c in dispatcher.store.commands(vehicle=vid)]
            takeovers[vid] = {
                "change": change,
                "detected_s": dispatcher.taken_over[vid].at_s - t0 if seen else None,
                "last_command_after_s": (max(sent) - t0_wall).total_seconds(),
                "reason": dispatcher.taken_over[vid].reason if seen else None,
            }
    done = [row for row in rows if row["formation_s"] is not None and row["planned_s"]]
    ratios = [row["formation_s"] / row["planned_s"] for row in done]
    result: dict[str, Any] = {
        "vehicles": VEHICLES,
        "speedup": SPEEDUP,
        "steps": rows,
        "incomplete": len(rows) - len(done),
        "failed_orders": sum(len(row["failed"]) for row in rows),
        "holds": len(holds),
        "ratio_median": statistics.median(ratios) if ratios else float("nan"),
        "ratio_max": max(ratios) if ratios else float("nan"),
        "takeovers": takeovers,
        "quick": quick,
    }
    result["meets_targets"] = bool(
        result["incomplete"] == 0
        and result["failed_orders"] == 0
        and result["holds"] == 0
        and result["ratio_max"] <= TARGET_RATIO
        and all(
            t["detected_s"] is not None and t["last_command_after_s"] <= 1.0
            for t in takeovers.values()
        )
    )
    return result


def _print(result: dict[str, Any]) -> None:
    print(
        f"  {result['vehicles']} vehicles (PX4 5 m/s, ArduCopter 10 m/s defaults), simulated"
        f" {result['speedup']:g}x faster than life; times in parade seconds"
    )
    print("  seq  formation  planned  ratio  failed")
    for row in result["steps"]:
        f, p = row["formation_s"], row["planned_s"]
        ratio = f"{f / p:5.2f}" if f is not None and p else "  -  "
        fs = f"{f:9.1f}" if f is not None else "  never  "
        ps = f"{p:7.1f}" if p else "     - "
        print(f"  {row['seq']:3d}  {fs}  {ps}  {ratio}  {','.join(row['failed']) or '-'}")
    print(
        f"  ratio formation / planned: median {result['ratio_median']:.2f},"
        f" max {result['ratio_max']:.2f} (target <= {TARGET_RATIO}); incomplete"
        f" {result['incomplete']}, failed orders {result['failed_orders']},"
        f" holds {result['holds']}"
    )
    for vid, t in result["takeovers"].items():
        detected = "not seen" if t["detected_s"] is None else f"{t['detected_s']:.2f} s"
        print(
            f"  takeover {vid} ({t['change']}): detected after {detected} (wall), last"
            f" command {t['last_command_after_s']:+.2f} s after the change; {t['reason']}"
        )
    print(f"  targets met: {result['meets_targets']}")


def measure(quick: bool = False) -> dict[str, Any]:
    return asyncio.run(_measure(quick))


def run(ctx: Any) -> dict[str, Any]:
    """The ``python -m benchmarks`` hook: ``ctx.quick`` plays every 6th step only."""
    result = measure(bool(getattr(ctx, "quick", False)))
    _print(result)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.real_speeds")
    parser.add_argument("--quick", action="store_true", help="every 6th parade step only")
    args = parser.parse_args(argv)
    print(f"== {NAME}: {DESCRIPTION}")
    _print(measure(args.quick))
    return 0


if __name__ == "__main__":
    sys.exit(main())
