"""``paradeguard spares``: how many spare vehicles an event needs (:mod:`planner.endurance`).

The event is ``--event-min`` long, or a route of ``--route-km`` walked at ``--parade-speed``.
A battery hovers ``--endurance-min`` from full, landing with ``--reserve-pct`` of it left (as
the fleet file's ``endurance_min`` and ``reserve_percent``; by default the service's, 30 % once
an ArduPilot is in the fleet). The flights are timed as the live relief schedule times them
(:mod:`service.relief_view`): a leg home-guard is ``--distance-m`` flown
:data:`service.relief_view.DETOUR` times longer at ``--speed`` with the acceleration of the
slowest ``--autopilot`` (or ``--transit-min`` as given), the take-off climbs to the transit
layer (``--transit-m``) at its take-off speed and comes down onto the guard (``--altitude-m``),
the landing climbs back to the layer and descends; ``--takeoff-s`` / ``--landing-s`` override
those. Prints the spares, the bound, the steady-state counts and the first hours of the relief
schedule; ``--json`` prints it all as JSON. Bad options exit 2 with the option named.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from typing import Any

from fleet.autopilots import flavour_for
from fleet.types import Autopilot, Performance
from planner.endurance import SparesProblem, SparesResult, spares_required
from planner.errors import PlannerInputError
from planner.relief import ReliefPlan
from service.dispatch.layers import TYPICAL_LAYERS
from service.endurance_view import BatteryModel, default_reserve_percent
from service.relief_view import leg_time_s, vertical_times_s
from service.scenario_geojson import SCENARIO_CAMERA
from service.schemas import MissionBase
from service.settings import Settings

#: The landing reserve the service's relief view assumes where the fleet file gives none.
DEFAULT_RESERVE_PCT: float = Settings.model_fields["relief_reserve_percent"].default
#: The guard height above ground where none is given (the built-in scenarios' camera).
DEFAULT_ALTITUDE_M = SCENARIO_CAMERA["altitude_m"]
#: Transit layers are a separation apart (service.dispatch.layers), the mission's default.
DEFAULT_SEPARATION_M: float = MissionBase.model_fields["min_separation_m"].default
_AUTOPILOTS = {"px4": Autopilot.PX4, "ardupilot": Autopilot.ARDUPILOT}

#: SparesProblem's fields -> the options they come from, to name the option at fault.
_OPTION = {
    "guards": "--guards",
    "event_s": "--event-min",
    "endurance_s": "--endurance-min",
    "swap_s": "--swap-min",
    "out_s": "--transit-min",
    "takeoff_s": "--takeoff-s",
    "landing_s": "--landing-s",
    "overlap_s": "--overlap-s",
    "margin_s": "--margin-s",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--guards", type=int, default=6, help="guards kept on station (6)")
    event = parser.add_mutually_exclusive_group(required=True)
    event.add_argument("--event-min", type=float, help="event duration, minutes")
    event.add_argument("--route-km", type=float, help="route length, km (with --parade-speed)")
    parser.add_argument("--parade-speed", type=float, help="parade speed, m/s (with --route-km)")
    parser.add_argument(
        "--endurance-min", type=float, default=25.0, help="hover minutes on a full battery (25)"
    )
    parser.add_argument(
        "--reserve-pct",
        type=float,
        help=f"battery left on landing, %% (the service's default: {DEFAULT_RESERVE_PCT:g}, "
        "30 with an ArduPilot)",
    )
    parser.add_argument("--swap-min", type=float, default=10.0, help="landed to ready (10)")
    parser.add_argument(
        "--autopilot",
        action="append",
        choices=sorted(_AUTOPILOTS),
        help="the fleet's autopilots, repeatable (px4); times are the slowest one's defaults",
    )
    leg = parser.add_mutually_exclusive_group()
    leg.add_argument("--transit-min", type=float, help="home to guard, minutes (default 2)")
    leg.add_argument("--distance-m", type=float, help="home to guard, straight metres")
    parser.add_argument(
        "--speed", type=float, help="transit speed, m/s (the slowest autopilot's cruise)"
    )
    parser.add_argument(
        "--altitude-m",
        type=float,
        default=DEFAULT_ALTITUDE_M,
        help=f"guard height above ground, m ({DEFAULT_ALTITUDE_M:g})",
    )
    parser.add_argument(
        "--transit-m",
        type=float,
        help=f"transit height above ground, m (the guard's + {TYPICAL_LAYERS} layers of "
        f"{DEFAULT_SEPARATION_M:g} m)",
    )
    parser.add_argument("--takeoff-s", type=float, help="take-off, s (from the heights)")
    parser.add_argument("--landing-s", type=float, help="landing, s (from the heights)")
    parser.add_argument("--overlap-s", type=float, default=30.0, help="handover overlap, s (30)")
    parser.add_argument("--margin-s", type=float, default=30.0, help="relief margin, s (30)")
    parser.add_argument(
        "--hours", type=float, default=1.0, help="hours of the schedule to print (1)"
    )
    parser.add_argument("--json", action="store_true", help="print JSON")


class _OptionError(Exception):
    def __init__(self, option: str, reason: str) -> None:
        super().__init__(f"{option}: {reason}")


def _positive(option: str, value: float | None) -> float:
    if value is None or not (math.isfinite(value) and value > 0):
        raise _OptionError(option, f"must be a finite number > 0, got {value}")
    return value


def _slowest(autopilots: list[Autopilot]) -> Performance:
    """Each figure of the autopilots' default performances at its slowest."""
    perfs = [flavour_for(a).default_performance for a in autopilots]
    figures = [f.name for f in dataclasses.fields(Performance) if f.name != "source"]
    return Performance(**{f: min(getattr(p, f) for p in perfs) for f in figures})


def _problem(args: argparse.Namespace) -> SparesProblem:
    if args.route_km is not None:
        if args.parade_speed is None:
            raise _OptionError("--parade-speed", "is required with --route-km")
        km = _positive("--route-km", args.route_km)
        event_s = km * 1000.0 / _positive("--parade-speed", args.parade_speed)
    else:
        event_s = _positive("--event-min", args.event_min) * 60.0
    autopilots = [_AUTOPILOTS[a] for a in (args.autopilot or ["px4"])]
    perf = _slowest(autopilots)
    if args.distance_m is not None:
        distance = args.distance_m
        if not (math.isfinite(distance) and distance >= 0):
            raise _OptionError("--distance-m", f"must be a finite number >= 0, got {distance}")
        speed = perf.cruise_m_s if args.speed is None else _positive("--speed", args.speed)
        out_s = leg_time_s(distance, speed, perf.accel_m_s2)
    else:
        if args.speed is not None:
            raise _OptionError("--speed", "needs --distance-m")
        out_s = 2.0 * 60.0 if args.transit_min is None else args.transit_min * 60.0
    altitude = _positive("--altitude-m", args.altitude_m)
    transit = altitude + TYPICAL_LAYERS * DEFAULT_SEPARATION_M
    if args.transit_m is not None:
        transit = _positive("--transit-m", args.transit_m)
        if transit < altitude:
            raise _OptionError(
                "--transit-m", f"must be >= --altitude-m {altitude:g}, got {transit}"
            )
    takeoff, landing = vertical_times_s(altitude, transit, [(perf.takeoff_m_s, perf.descent_m_s)])
    reserve = args.reserve_pct
    if reserve is None:
        reserve = max(default_reserve_percent(a, DEFAULT_RESERVE_PCT) for a in autopilots)
    if not (math.isfinite(reserve) and 0 <= reserve < 100):
        raise _OptionError("--reserve-pct", f"must be in [0, 100), got {reserve}")
    endurance = _positive("--endurance-min", args.endurance_min)
    return SparesProblem(
        guards=args.guards,
        event_s=event_s,
        endurance_s=BatteryModel(endurance, reserve).fresh_s,
        swap_s=args.swap_min * 60.0,
        out_s=out_s,
        takeoff_s=takeoff if args.takeoff_s is None else args.takeoff_s,
        landing_s=landing if args.landing_s is None else args.landing_s,
        overlap_s=args.overlap_s,
        margin_s=args.margin_s,
    )


def _plan_json(plan: ReliefPlan) -> dict[str, Any]:
    return {
        "all_held_fraction": plan.all_held_fraction,
        "lost_guard_s": plan.lost_s,
        "late_reliefs": len(plan.late),
        "least_margin_s": min((o.margin_s for o in plan.orders), default=None),
        "short_from_s": plan.short_from_s,
        "gaps": [{"guard": g.guard, "start_s": g.start_s, "end_s": g.end_s} for g in plan.gaps],
        "orders": [
            {
                "guard": o.guard,
                "vehicle": o.vehicle,
                "relieves": o.relieves,
                "launch_s": o.launch_s,
                "arrival_s": o.arrival_s,
                "leave_by_s": o.leave_by_s,
                "margin_s": o.margin_s,
            }
            for o in plan.orders
        ],
    }


def _as_json(result: SparesResult) -> dict[str, Any]:
    p = result.problem
    return {
        "guards": p.guards,
        "event_s": p.event_s,
        "usable_endurance_s": p.endurance_s,
        "transit_s": p.out_s,
        "station_s": p.station_s,
        "relief_every_s": p.relief_every_s,
        "cycle_s": p.cycle_s,
        "spares": result.spares,
        "vehicles": result.vehicles,
        "lower_bound": result.lower_bound,
        "optimal": result.optimal,
        "unstaggered": result.unstaggered,
        "steady_staggered": p.steady_staggered,
        "steady_unstaggered": p.steady_unstaggered,
        "stagger_s": result.stagger_s,
        "plan": _plan_json(result.plan),
        "fewer": None if result.fewer is None else _plan_json(result.fewer),
    }


def _minutes(seconds: float) -> str:
    return f"{seconds / 60.0:6.1f}"


def _text(result: SparesResult, hours: float) -> str:
    p = result.problem
    proof = "no schedule can do with fewer" if result.optimal else "the schedule's least"
    lines = [
        f"spares required: {result.spares} ({result.vehicles} vehicles for {p.guards} guards "
        f"over {p.event_s / 60:.0f} min; {proof})",
        f"lower bound: {result.lower_bound}; steady state: {p.steady_staggered} staggered, "
        f"{p.steady_unstaggered} in waves; this event without stagger: {result.unstaggered}",
        f"a sortie: {p.station_s / 60:.1f} min on station, a guard relieved every "
        f"{p.relief_every_s / 60:.1f} min, a vehicle back every {p.cycle_s / 60:.1f} min; "
        f"stagger {result.stagger_s:.0f} s",
    ]
    fewer = result.fewer
    if fewer is not None:
        lines.append(
            f"with {result.spares - 1} spares: all {p.guards} guards held "
            f"{100 * fewer.all_held_fraction:.1f} % of the time, "
            f"{fewer.lost_s / 60:.1f} guard-min lost, {len(fewer.late)} reliefs late"
            + (
                f" (first at {fewer.late[0].arrival_s / 60:.1f} min, guard {fewer.late[0].guard})"
                if fewer.late
                else ""
            )
        )
    lines.append(f"schedule, first {hours:g} h (minutes from the start):")
    lines.append("  launch  arrive leave-by  margin  guard  relief -> relieves")
    for o in result.plan.orders:
        if o.launch_s > hours * 3600.0:
            break
        lines.append(
            f"  {_minutes(o.launch_s)}  {_minutes(o.arrival_s)}  {_minutes(o.leave_by_s)}  "
            f"{_minutes(o.margin_s)}  {o.guard:5d}  {o.vehicle} -> {o.relieves}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    try:
        problem = _problem(args)
        result = spares_required(problem)
    except _OptionError as err:
        print(f"paradeguard spares: error: {err}", file=sys.stderr)
        return 2
    except PlannerInputError as err:
        option = _OPTION.get(err.field, err.field)
        print(f"paradeguard spares: error: {option}: {err.reason}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(_as_json(result), indent=1))
    else:
        print(_text(result, args.hours))
    return 0
