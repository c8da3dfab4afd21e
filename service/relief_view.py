"""A mission's relief schedule from its vehicles now (pure: no asyncio, no fleet calls).

:func:`relief_schedule` maps each of the mission's vehicles to a
:class:`planner.relief.VehicleStatus`, computes the flight times, runs
:func:`planner.relief.plan_reliefs` and returns what the API and the dashboard show
(:class:`service.relief_schemas.ReliefPublic`). The guards are the latest plan's; a vehicle is

* ``on_station`` at its guard of the latest plan when its pilot has **arrived** there,
  ``flying_out`` while its pilot **flies** there (shown so; planned as holding its guard
  from now, its flight home counted from the guard: the fly-out of a dispatch is not an
  endurance shortfall);
* ``unavailable`` when the watchdog holds it lost, an operator or someone else took it, or
  its battery or position is unknown on the ground (nothing to plan a sortie on);
* else, airborne: ``returning`` in a return or land mode, ``standby`` otherwise (an airborne
  spare); on the ground: ``swapping`` while its usable time is under
  :data:`SWAP_BELOW_FRACTION` of a fresh battery's (the crew is taken to swap it now, ready
  one swap later; the estimate slides until the telemetry shows the fresh battery), ``ready``
  otherwise, with the battery it has.

An airborne vehicle whose battery is unknown is counted with **no** usable time left: the
schedule relieves it at once rather than trust a battery nobody can read.

Flight times are straight legs :data:`DETOUR` times longer at each vehicle's cruise speed
and acceleration (:func:`planner.relief.flight_times_s`) between its position, its home and the
guards, in the mission's local frame. Take-off is the climb to the transit height
(``transit_m``: vehicles take off to a transit layer above the guards) at the vehicle's
take-off speed, the descent from it onto the guard, plus :data:`ARM_S`; landing the climb from
the guard to the transit height, the descent from it plus :data:`TOUCHDOWN_S` (the slowest of
the mission's vehicles: the times are fleet-wide). Seen on ArduCopter SITL: counted from the
guard height, a relief taking off to a 50 m layer at 2.5 m/s came after its tired guard had to
leave.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from datetime import UTC, datetime

import numpy as np
import numpy.typing as npt

from fleet.types import GeoPosition, Telemetry
from planner.errors import PlannerError
from planner.relief import (
    FleetState,
    ReliefPlan,
    ReliefTimes,
    VehicleState,
    VehicleStatus,
    flight_times_s,
    plan_reliefs,
)
from service.endurance_view import BatteryModel, Remaining, usable_remaining
from service.errors import FieldError
from service.frames import LocalFrame
from service.relief_schemas import (
    ReliefGapPublic,
    ReliefOrderPublic,
    ReliefPublic,
    ReliefTimesPublic,
    ReliefVehiclePublic,
)

__all__ = [
    "ARM_S",
    "SWAP_BELOW_FRACTION",
    "TOUCHDOWN_S",
    "ReliefMission",
    "VehicleNow",
    "leg_time_s",
    "position_enu",
    "relief_schedule",
    "vertical_times_s",
]

FloatArray = npt.NDArray[np.float64]

#: A landed vehicle under this share of a fresh battery's usable time is being swapped.
SWAP_BELOW_FRACTION = 0.5
#: Seconds from the take-off command to climbing (arming, checks) and from over the ground
#: to disarmed (touch-down, the land detector), added to the vertical legs.
ARM_S = 5.0
TOUCHDOWN_S = 5.0
#: Flight modes of a vehicle on its way down or home (fleet.autopilots' names).
_HOMEWARD_MODES = frozenset({"rtl", "land", "return_to_launch", "smart_rtl"})
#: Flights count this many times the straight leg: paths bend round buildings and layers, and
#: forward flight drains ~10 % more than hover (fleet.endurance.DrainRates); with straight
#: legs the 3-hour benchmark's guards relieved on time landed at 16-20 % for a 20 % reserve.
DETOUR = 1.25
#: Share of the steady state's spacing between reliefs the next reliefs are staggered by.
STAGGER_SHARE = 0.5
#: Phases of a relief flight (service.relief_flights) counted at the guard it takes over.
_RELIEVING = frozenset({"out", "waiting", "handing"})


@dataclass(frozen=True)
class ReliefMission:
    """A mission's latest plan as the relief schedule needs it.

    ``guards`` are ``(vehicle, east, north)`` of the plan's guards in its order (a guard's index
    is its place here), in ``frame``.
    """

    mission: int
    seq: int
    revision: int
    frame: LocalFrame
    vehicles: tuple[str, ...]
    robots: int
    altitude_m: float
    guards: tuple[tuple[str, float, float], ...]
    #: height above ground a vehicle transits at (the dispatcher's layers; None: the guard's)
    transit_m: float | None = None
    #: the service flies its reliefs (:mod:`service.relief_flights`)
    flown: bool = False


@dataclass(frozen=True)
class VehicleNow:
    """One vehicle now, read from the fleet on the event loop.

    ``dispatch`` is its pilot's state for this mission's order (``arrived``, ``flying``,
    ``failed``; ``idle`` when it has none for this mission); ``held`` why the service may not
    use it (``lost``, ``manual``, ``taken over``), ``None`` when it may.
    """

    vehicle: str
    telemetry: Telemetry
    model: BatteryModel
    cruise_m_s: float
    accel_m_s2: float
    takeoff_m_s: float
    descent_m_s: float
    home: GeoPosition | None
    dispatch: str = "idle"
    held: str | None = None
    #: its part in a relief being flown (:mod:`service.relief_flights`): the phase, the vehicle
    #: it relieves (a relief's) and since when (epoch s)
    sortie: tuple[str, str | None, float] | None = None


@dataclass(frozen=True)
class _Row:
    """A vehicle the schedule uses: its status, and where it is and its home (ENU)."""

    now: VehicleNow
    status: VehicleStatus
    shown: VehicleState
    remaining: Remaining
    here: FloatArray
    home: FloatArray
    note: str | None


def _iso(t: float) -> datetime:
    return datetime.fromtimestamp(t, UTC)


def position_enu(frame: LocalFrame, p: GeoPosition | None) -> FloatArray | None:
    """``p`` in ``frame``, ``(2,)`` ENU; None when unknown or beyond the frame."""
    if p is None:
        return None
    try:
        return frame.to_enu(np.array([p.lon, p.lat]), field="position").reshape(2)
    except FieldError:
        return None  # beyond the mission's frame: no leg to plan from there


def vertical_times_s(
    altitude_m: float, transit_m: float | None, rates: Iterable[tuple[float, float]]
) -> tuple[float, float]:
    """A sortie's take-off and landing, seconds (module docstring), for the slowest of
    ``rates`` (each vehicle's take-off climb and descent, m/s): what the live schedule and
    ``paradeguard spares`` both count."""
    # up to the transit layer and down onto the guard; home on the layer, then down from it
    top = max(altitude_m, transit_m or 0.0)
    above = top - altitude_m
    pairs = list(rates)
    up = max((top / climb + above / descent for climb, descent in pairs), default=0.0)
    # the climb from the guard to the layer belongs to the flight home too
    down = max((above / climb + top / descent for climb, descent in pairs), default=0.0)
    return ARM_S + up, TOUCHDOWN_S + down


def leg_time_s(distance_m: float, speed_m_s: float, accel_m_s2: float = math.inf) -> float:
    """A straight ``distance_m``'s flight time as the live schedule counts it (:data:`DETOUR`)."""
    return float(
        flight_times_s(
            np.zeros((1, 2)),
            np.array([[distance_m, 0.0]]),
            speed_m_s=speed_m_s,
            accel_m_s2=accel_m_s2,
            detour=DETOUR,
        )[0, 0]
    )


def relief_times(
    mission: ReliefMission,
    vehicles: list[VehicleNow],
    swap_s: float,
    overlap_s: float = 30.0,
    margin_s: float = 30.0,
) -> ReliefTimes:
    """The fleet-wide durations (module docstring): the slowest vehicle's climb and descent."""
    takeoff, landing = vertical_times_s(
        mission.altitude_m, mission.transit_m, [(v.takeoff_m_s, v.descent_m_s) for v in vehicles]
    )
    return ReliefTimes(
        takeoff_s=takeoff,
        landing_s=landing,
        swap_s=swap_s,
        overlap_s=overlap_s,
        margin_s=margin_s,
    )


def _status(
    mission: ReliefMission,
    v: VehicleNow,
    guard: int | None,
    times: ReliefTimes,
    now_s: float,
    guard_en: FloatArray,
) -> _Row | ReliefVehiclePublic:
    """``v``'s row for the planner, or, for a vehicle it does not plan with, its public line."""
    t = v.telemetry
    remaining = usable_remaining(t, v.model)
    here = position_enu(mission.frame, t.position)
    home = position_enu(mission.frame, v.home)
    airborne = t.in_air
    home = home if home is not None else (here if not airborne else None)
    here = here if here is not None else (home if not airborne else None)
    fresh = v.model.fresh_s

    def left_out(note: str) -> ReliefVehiclePublic:
        return _public_line(v, "unavailable", guard, remaining, now_s, note)

    if v.held is not None:
        return left_out(v.held)
    phase = None if v.sortie is None else v.sortie[0]
    if phase == "failed":
        return left_out("its relief order failed: send 'ready' once it can fly")
    if here is None or home is None:
        return left_out("position unknown")
    seconds = remaining.seconds
    note: str | None = None
    state: VehicleState
    shown: VehicleState | None = None  # what the operator sees, when not the planner's state
    home_shift = 0.0
    until: float | None = None
    mine = guard is not None
    kw = {"speed_m_s": v.cruise_m_s, "accel_m_s2": v.accel_m_s2, "detour": DETOUR}
    if phase in ("out", "waiting", "handing") and guard is not None:
        # a relief on its way to (or waiting beside) the guard of the vehicle it relieves
        if phase != "out":
            state, note = "on_station", "waiting beside the guard for the handover"
        else:
            state = "flying_out"
            until = now_s + float(flight_times_s(here, guard_en, **kw)[0, 0])
            until += 0.0 if airborne else times.takeoff_s
            note = f"relief on its way: on station in about {until - now_s:.0f} s"
    elif phase in ("home", "landing") and airborne:
        state, note = "returning", "relieved: flying home to land"
    elif phase in ("home", "landing", "resting") and not airborne:
        since = v.sortie[2] if v.sortie is not None else now_s
        state, note = "swapping", "landed after its sortie: waiting for a fresh battery"
        until = max(since + times.swap_s, now_s)
    elif mine and v.dispatch == "arrived" and airborne:
        state = "on_station"
    elif mine and v.dispatch == "flying":
        # Counted on station from now: the minute of a dispatch's fly-out is not a shortfall of
        # the fleet's endurance (the planner would call the guard empty until it arrives, and
        # every dispatch would read "cannot keep S guards up"). Its battery is what it has now,
        # and its leave-by is counted from its guard home, so its relief is due on time.
        # (As the planner's on_station, not flying_out with until now: a guard given up would
        # make a flying_out vehicle an airborne spare that never swaps, an on_station one goes
        # home and comes back charged.)
        state, shown = "on_station", "flying_out"
        arrival = float(flight_times_s(here, guard_en, **kw)[0, 0])
        arrival += 0.0 if airborne else times.takeoff_s
        note = f"on station in about {arrival:.0f} s"
        # on station the planner counts its flight home from where it is: from its guard
        home_shift = float(flight_times_s(guard_en, home, **kw)[0, 0]) - float(
            flight_times_s(here, home, **kw)[0, 0]
        )
    elif airborne:
        state = "returning" if t.flight_mode in _HOMEWARD_MODES else "standby"
    elif seconds is None:
        return left_out("battery unknown")
    elif seconds < SWAP_BELOW_FRACTION * fresh:
        state, until, note = "swapping", now_s + times.swap_s, "battery low: to be swapped"
    else:
        state = "ready"
    if seconds is None and state != "swapping":  # only airborne (or taking off) states
        seconds, note = 0.0, "battery unknown: counted as empty"
    status = VehicleStatus(
        vehicle=v.vehicle,
        state=state,
        endurance_s=fresh,
        remaining_s=None if seconds is None else seconds - home_shift,
        guard=guard if state in ("on_station", "flying_out") else None,
        until_s=until,
    )
    return _Row(v, status, shown or state, remaining, here, home, note)


def _public_line(
    v: VehicleNow,
    state: VehicleState,
    guard: int | None,
    remaining: Remaining,
    now_s: float,
    note: str | None,
    leave_by_s: float | None = None,
) -> ReliefVehiclePublic:
    airborne = v.telemetry.in_air and state != "unavailable"
    return ReliefVehiclePublic(
        vehicle=v.vehicle,
        state=state,
        guard=guard,
        battery_percent=v.telemetry.battery_percent,
        remaining_s=None if remaining.seconds is None else round(remaining.seconds, 1),
        remaining_source=remaining.source,
        reserve_percent=v.model.reserve_percent,
        endurance_s=round(v.model.fresh_s, 1),
        reserve_at=(
            _iso(now_s + remaining.seconds) if airborne and remaining.seconds is not None else None
        ),
        leave_by=None if leave_by_s is None else _iso(leave_by_s),
        note=note,
    )


def _short_message(plan: ReliefPlan) -> str | None:
    if plan.short_from_s is None:
        return None
    when = _iso(plan.short_from_s).strftime("%H:%M:%SZ")
    until = _iso(plan.until_s).strftime("%H:%M:%SZ")
    return (
        f"the fleet cannot keep {plan.guards} guards up from {when}: "
        f"{plan.guards_kept} can be kept to {until}"
    )


def relief_schedule(
    mission: ReliefMission,
    vehicles: Mapping[str, VehicleNow],
    *,
    now_s: float,
    horizon_s: float,
    swap_s: float,
    max_orders: int = 50,
    overlap_s: float = 30.0,
    margin_s: float = 30.0,
    stagger_s: float | None = None,
) -> tuple[ReliefPublic, ReliefPlan | None]:
    """The mission's relief schedule now (module docstring), and the planner's plan (None
    when it could not be made: the answer's ``error`` says why). Times are epoch seconds."""
    if not (math.isfinite(horizon_s) and horizon_s > 0):
        raise ValueError(f"horizon_s must be finite and > 0, got {horizon_s}")
    if max_orders < 0:
        raise ValueError(f"max_orders must be >= 0, got {max_orders}")
    present = [vehicles[v] for v in mission.vehicles if v in vehicles]
    times = relief_times(mission, present, swap_s, overlap_s, margin_s)
    guard_of = {vid: i for i, (vid, _, _) in enumerate(mission.guards)}
    guards_en = np.array([(e, n) for _, e, n in mission.guards], dtype=np.float64).reshape(-1, 2)
    rows: list[_Row] = []
    lines: dict[str, ReliefVehiclePublic] = {}
    for v in present:
        g = guard_of.get(v.vehicle)
        if v.sortie is not None and v.sortie[1] is not None and v.sortie[0] in _RELIEVING:
            g = guard_of.get(v.sortie[1])  # a relief counts at the guard it takes over
        guard_en = guards_en[g] if g is not None else np.zeros(2)
        got = _status(mission, v, g, times, now_s, guard_en)
        if isinstance(got, _Row):
            rows.append(got)
        else:
            lines[v.vehicle] = got
    base: dict[str, object] = {
        "mission": mission.mission,
        "seq": mission.seq,
        "revision": mission.revision,
        "at": _iso(now_s),
        "until": _iso(now_s + horizon_s),
        "guards": len(mission.guards),
        "robots": mission.robots,
        "flown": mission.flown,
        "times": ReliefTimesPublic(
            takeoff_s=round(times.takeoff_s, 1),
            landing_s=round(times.landing_s, 1),
            swap_s=times.swap_s,
            overlap_s=times.overlap_s,
            margin_s=times.margin_s,
        ),
    }

    def ordered_lines(extra: dict[str, ReliefVehiclePublic]) -> list[ReliefVehiclePublic]:
        every = {**lines, **extra}
        return [every[v.vehicle] for v in present if v.vehicle in every]

    plain = {
        r.now.vehicle: _public_line(r.now, r.shown, r.status.guard, r.remaining, now_s, r.note)
        for r in rows
    }
    if not mission.guards or not rows:
        why = "the latest plan has no guards" if not mission.guards else "no vehicle to plan with"
        return _empty(base, ordered_lines(plain), why), None
    try:
        plan = plan_reliefs(_fleet_state(rows, guards_en, times, now_s, horizon_s, stagger_s))
    except PlannerError as exc:
        return _empty(base, ordered_lines(plain), str(exc)), None
    departure = {s.vehicle: s.leave_by_s for s in plan.sorties if s.launch_s is None}
    placed = {
        r.now.vehicle: _public_line(
            r.now,
            r.shown,
            r.status.guard,
            r.remaining,
            now_s,
            r.note,
            departure.get(r.now.vehicle) if r.status.state == "on_station" else None,
        )
        for r in rows
    }
    late = {id(o) for o in plan.late}
    orders = [
        ReliefOrderPublic(
            guard=o.guard,
            vehicle=o.vehicle,
            relieves=o.relieves,
            launch_at=_iso(o.launch_s),
            arrival_at=_iso(o.arrival_s),
            leave_by=_iso(o.leave_by_s),
            reserve_at=None if math.isnan(o.reserve_at_s) else _iso(o.reserve_at_s),
            margin_s=round(o.margin_s, 1),
            from_standby=o.from_standby,
            late=id(o) in late,
        )
        for o in plan.orders[:max_orders]
    ]
    public = ReliefPublic.model_validate(
        {
            **base,
            "guards_kept": plan.guards_kept,
            "kept": list(plan.kept),
            "short": plan.short_from_s is not None,
            "short_from": None if plan.short_from_s is None else _iso(plan.short_from_s),
            "message": _short_message(plan),
            "vehicles": ordered_lines(placed),
            "orders": orders,
            "orders_total": len(plan.orders),
            "gaps": [
                ReliefGapPublic(
                    guard=g.guard,
                    start=_iso(g.start_s),
                    end=_iso(g.end_s),
                    duration_s=round(g.duration_s, 1),
                )
                for g in plan.gaps
            ],
        }
    )
    return public, plan


def _empty(base: dict[str, object], lines: list[ReliefVehiclePublic], why: str) -> ReliefPublic:
    guards = base["guards"]
    assert isinstance(guards, int)
    return ReliefPublic.model_validate(
        {
            **base,
            "guards_kept": 0,
            "kept": [],
            "short": bool(guards),  # guards to hold and no schedule: nobody says they are held
            "vehicles": lines,
            "orders": [],
            "orders_total": 0,
            "gaps": [],
            "error": why,
            "message": f"no relief schedule: {why}" if guards else None,
        }
    )


def _fleet_state(
    rows: list[_Row],
    guards_en: FloatArray,
    times: ReliefTimes,
    now_s: float,
    horizon_s: float,
    stagger_s: float | None = None,
) -> FleetState:
    n_v, n_g = len(rows), len(guards_en)
    to_guard = np.zeros((n_v, n_g))
    home_to_guard = np.zeros((n_v, n_g))
    to_home = np.zeros(n_v)
    for i, r in enumerate(rows):
        kw = {"speed_m_s": r.now.cruise_m_s, "accel_m_s2": r.now.accel_m_s2, "detour": DETOUR}
        airborne = r.status.state in ("on_station", "flying_out", "standby", "returning")
        start = r.here if airborne else r.home
        to_guard[i] = flight_times_s(start, guards_en, **kw)[0]
        home_to_guard[i] = flight_times_s(r.home, guards_en, **kw)[0]
        to_home[i] = float(flight_times_s(r.here, r.home, **kw)[0, 0]) if airborne else 0.0
    if stagger_s is None:
        stagger_s = auto_stagger_s(rows, home_to_guard, times)
    return FleetState(
        now_s=now_s,
        until_s=now_s + horizon_s,
        vehicles=tuple(r.status for r in rows),
        to_guard_s=to_guard,
        home_to_guard_s=home_to_guard,
        to_home_s=to_home,
        times=replace(times, stagger_s=stagger_s),
    )


def auto_stagger_s(rows: list[_Row], home_to_guard: FloatArray, times: ReliefTimes) -> float:
    """The spacing of the next reliefs when the service is not told one: half the time between
    two reliefs of the fleet in the steady state, ``D / S`` with ``D`` a fresh battery's stay at
    a guard (endurance less the take-off, the legs out and home, the landing, the overlap and
    the margin: :attr:`planner.endurance.SparesProblem.relief_every_s`). Without it the guards
    that started together are relieved together, in waves a spare per guard each (seen in the
    3-hour benchmark); ``paradeguard spares`` finds the best stagger for an event."""
    guards = home_to_guard.shape[1] if home_to_guard.ndim == 2 else 0
    if guards < 2 or not rows:
        return 0.0
    fresh = min(r.status.endurance_s for r in rows)
    leg = float(np.mean(home_to_guard))
    stay = fresh - times.takeoff_s - 2.0 * leg - times.landing_s
    every = stay - times.overlap_s - times.margin_s
    return max(0.0, STAGGER_SHARE * every / guards)
