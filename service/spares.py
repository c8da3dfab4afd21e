"""``paradeguard spares``: how many spare vehicles an event needs (:mod:`planner.endurance`).

The event is ``--event-min`` long, or a route of ``--route-km`` walked at ``--parade-speed``.
A battery hovers ``--endurance-min`` from full, landing with ``--reserve-pct`` of it left (as
the fleet file's ``endurance_min`` and ``reserve_percent``); a leg to a guard takes
``--transit-min``, or ``--distance-m`` at ``--speed``. Prints the spares, the bound, the
steady-state counts and the first hours of the relief schedule; ``--json`` prints it all as
JSON. Bad options exit 2 with the option named.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from planner.endurance import SparesProblem, SparesResult, leg_s, spares_required
from planner.errors import PlannerInputError
from planner.relief import ReliefPlan
from service.endurance_view import BatteryModel
from service.settings import Settings

#: The landing reserve the service's relief view assumes where the fleet file gives none.
DEFAULT_RESERVE_PCT: float = Settings.model_fields["relief_reserve_percent"].default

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
        default=DEFAULT_RESERVE_PCT,
        help=f"battery left on landing, %% ({DEFAULT_RESERVE_PCT:g}: the service's default)",
    )
    parser.add_argument("--swap-min", type=float, default=10.0, help="landed to ready (10)")
    leg = parser.add_mutually_exclusive_group()
    leg.add_argument("--transit-min", type=float, help="home to guard, minutes (default 2)")
    leg.add_argument("--distance-m", type=float, help="home to guard, metres (with --speed)")
    parser.add_argument("--speed", type=float, help="transit speed, m/s (with --distance-m)")
    parser.add_argument("--takeoff-s", type=float, default=30.0, help="take-off, s (30)")
    parser.add_argument("--landing-s", type=float, default=60.0, help="landing, s (60)")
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


def _problem(args: argparse.Namespace) -> SparesProblem:
    if args.route_km is not None:
        if args.parade_speed is None:
            raise _OptionError("--parade-speed", "is required with --route-km")
        km = _positive("--route-km", args.route_km)
        event_s = km * 1000.0 / _positive("--parade-speed", args.parade_speed)
    else:
        event_s = _positive("--event-min", args.event_min) * 60.0
    if args.distance_m is not None:
        if args.speed is None:
            raise _OptionError("--speed", "is required with --distance-m")
        distance = args.distance_m
        if not (math.isfinite(distance) and distance >= 0):
            raise _OptionError("--distance-m", f"must be a finite number >= 0, got {distance}")
        out_s = leg_s(distance, _positive("--speed", args.speed))
    else:
        out_s = 2.0 * 60.0 if args.transit_min is None else args.transit_min * 60.0
    if not (math.isfinite(args.reserve_pct) and 0 <= args.reserve_pct < 100):
        raise _OptionError("--reserve-pct", f"must be in [0, 100), got {args.reserve_pct}")
    endurance = _positive("--endurance-min", args.endurance_min)
    return SparesProblem(
        guards=args.guards,
        event_s=event_s,
        endurance_s=BatteryModel(endurance, args.reserve_pct).fresh_s,
        swap_s=args.swap_min * 60.0,
        out_s=out_s,
        takeoff_s=args.takeoff_s,
        landing_s=args.landing_s,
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
