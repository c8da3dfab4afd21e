"""Flying the relief schedule (issue #14): spares launched, handovers, tired guards home.

Every round of the relief monitor (:mod:`service.relief_monitor`) hands each mission's
schedule (:class:`planner.relief.ReliefPlan`) and its vehicles now to
:meth:`ReliefFlights.step`, which moves every sortie on by one phase when it is due. Only
missions with ``auto_dispatch`` are flown (without it the operator flies the plans, and the
schedule is a view), and only when ``Settings.relief_fly`` is on.

A relief's phases:

``out``
    The schedule's order is due (its launch time a third of the margin away): the spare
    flies (taking off if on the ground) to its waiting spot beside the tired vehicle's guard,
    at the guard altitude (:func:`planner.handover.handover_spot`). If the guard moves (a
    re-plan), the spot follows; if a re-plan puts another guard within the separation of the
    spot, the relief moves to another.
``waiting``
    At its spot. Both hold the guard (the schedule counts both on station). After the overlap
    (``relief_overlap_s``), at once when the tired vehicle's leave-by less the margin has
    come (a late relief shortens the overlap), or at once when a re-plan moves the guard (the
    relief flies there itself, not to a new spot beside it), the tired vehicle is sent home
    and the relief, no longer reserved, is ``handing``.
``handing``
    Once the tired vehicle has climbed or flown the separation away from the guard, the
    latest plan is stored again with the relief holding that guard (a revision with trigger
    ``relief``, :meth:`service.missions.MissionService.hand_over`); its dispatch flies the
    relief the last metres. Then the relief is an ordinary guard.

A relieved (or expired) guard's phases: ``home`` (flying to over its home along the flight
graph, by the same pilot, airspace and gate as every plan), ``landing``, then ``resting`` on
the ground until its battery reads fresh again (:data:`READY_PERCENT`) or an operator sends
``ready``; then it is a spare like the others. A spare whose order fails (a refused arming, a
lost link) is ``failed``: the schedule's next round gives the order to another spare, and it
stays out until an operator sends ``ready``.

An airborne vehicle no plan and no order uses (a re-plan left it out, its relief was
cancelled) is a standby spare: it goes home at its own leave-by (less the margin).

A guard whose leave-by (less the schedule's margin) comes with no relief waiting is sent home
all the same (its reserve is not traded for coverage) and the mission re-plans with the
vehicles left (trigger ``relief``): fewer guards, said in a ``relief_flight`` event, by the
plan's ``robots`` and on the dashboard's Relief card. With its relief still flying out, it
is sent home too, but the relief takes the guard over when it is there (no re-plan; one if
that relief fails). When a spare is back and the latest plan has fewer guards than the
mission's ``robots``, it re-plans again.

Every vehicle in a sortie except a ``handing`` relief is left out of the mission's plans
(:meth:`busy`): a route update must not send a tired vehicle back to work, nor pull a relief
away from the guard it waits at.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from fleet.types import GeoPosition
from planner.errors import PlannerError
from planner.handover import clear_of, handover_spot
from planner.relief import ReliefPlan
from planner.scenarios import polyline_length
from service.dispatch.dispatcher import Dispatcher
from service.missions import MissionService
from service.plan_geojson import guards_of
from service.relief_view import ReliefMission, VehicleNow, leg_time_s, position_enu
from service.schemas import CommandResultPublic, MissionPublic

logger = logging.getLogger(__name__)

__all__ = [
    "ATTR",
    "LAUNCH_LEAD_SHARE",
    "PHASES",
    "READY_PERCENT",
    "REPLAN_ROUNDS",
    "Phase",
    "ReliefFlights",
    "Sortie",
]

#: The ``app.state`` attribute holding the app's relief flights (set by the fleet coupling).
ATTR = "relief_flights"

FloatArray = npt.NDArray[np.float64]
Phase = Literal["out", "waiting", "handing", "home", "landing", "resting", "failed"]
PHASES: tuple[Phase, ...] = ("out", "waiting", "handing", "home", "landing", "resting", "failed")
#: A landed vehicle whose battery reads this much is fresh again: a spare.
READY_PERCENT = 95.0
#: Least rounds of the relief monitor between two re-plans of one mission for its guard count.
REPLAN_ROUNDS = 5
#: An order is launched once its launch time is this share of the margin away: battery
#: estimates wander by a few seconds from round to round, and a launch planned "as late as
#: allowed" would otherwise slide ahead of the clock round after round (seen on the simulated
#: PX4's time_remaining); a third of the 30 s margin is 10 s.
LAUNCH_LEAD_SHARE = 1.0 / 3.0
#: A vehicle this close (horizontally) to its home is over it: it may land.
HOME_TOLERANCE_M = 5.0
#: A flight home still short of home after this many times its flight time (plus a wait for
#: airspace and the margin) is handed to the autopilot's return: in the 3-hour benchmark a
#: relieved guard's flight home never ended and it hovered until its battery was empty.
HOME_OVERDUE_FACTOR = 2.0
#: Flights home the service orders before a failed one goes to the autopilot's return.
HOME_TRIES = 2
#: A guard that moved more than this (a re-plan) moves its relief's waiting spot.
SPOT_MOVE_M = 2.0


@dataclass
class Sortie:
    """One vehicle's part in a relief (mutable: the phase moves on)."""

    vehicle: str
    mission: int
    phase: Phase
    since_s: float
    #: a relief's: the vehicle it relieves, the guard (ENU) and its waiting spot (ENU)
    relieves: str | None = None
    guard_en: tuple[float, float] | None = None
    spot_en: tuple[float, float] | None = None
    first: asyncio.Future[CommandResultPublic] | None = None
    note: str | None = None
    #: a flight home's deadline (epoch s): past it, still airborne, the autopilot returns it
    due_s: float | None = None
    #: flights home ordered so far
    home_tries: int = 0


@dataclass(frozen=True)
class _Round:
    """One mission's round: its spec, its schedule's view of it, its vehicles now, its
    guards (vehicle -> ENU) and the clock."""

    spec: MissionPublic
    mission: ReliefMission
    vehicles: Mapping[str, VehicleNow]
    guards: Mapping[str, tuple[float, float]]
    now_s: float
    #: the schedule's leave-by per guard's vehicle (epoch s; empty without a schedule)
    leave_by: Mapping[str, float]

    def must_leave(self, vehicle: str, margin_s: float) -> bool:
        """Whether ``vehicle``'s leave-by less ``margin_s`` has come."""
        due = self.leave_by.get(vehicle)
        return due is not None and self.now_s >= due - margin_s


class ReliefFlights:
    """Flies the reliefs of every mission (module docstring).

    Parameters
    ----------
    missions
        The mission service (specs, planning states, hand-overs, re-plans).
    dispatcher
        Flies the sorties.
    publish
        Called with ``(mission, vehicle, data)`` for a ``relief_flight`` event.
    overlap_s
        How long a relief waits beside the guard before the tired vehicle leaves.
    margin_s
        A guard with no relief waiting leaves this long before its leave-by (the schedule's
        margin for flight-time error: a relief on time would have relieved it then too).
    period_s
        The relief monitor's period (re-plans for the guard count are spaced by rounds).
    enabled
        ``Settings.relief_fly``.
    """

    def __init__(
        self,
        missions: MissionService,
        dispatcher: Dispatcher,
        publish: Callable[[int, str, dict[str, Any]], None] | None = None,
        *,
        overlap_s: float,
        margin_s: float = 0.0,
        period_s: float = 2.0,
        enabled: bool = True,
    ) -> None:
        for name, value in (("overlap_s", overlap_s), ("margin_s", margin_s)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        self.margin_s = margin_s
        self.period_s = period_s
        self.missions = missions
        self.dispatcher = dispatcher
        self.publish = publish
        self.overlap_s = overlap_s
        self.enabled = enabled
        self.sorties: dict[str, Sortie] = {}
        self._replanned_s: dict[int, float] = {}
        self._tasks: set[asyncio.Task[Any]] = set()

    # -- what the rest of the service asks ---------------------------------------------------

    def busy(self) -> set[str]:
        """Vehicles the plans must leave out (module docstring)."""
        return {v for v, s in self.sorties.items() if s.phase != "handing"}

    def sortie(self, vehicle: str) -> Sortie | None:
        return self.sorties.get(vehicle)

    def _sortie_phase(self, vehicle: str) -> Phase | None:
        s = self.sorties.get(vehicle)
        return None if s is None else s.phase

    def mark_ready(self, vehicle: str) -> bool:
        """An operator says ``vehicle`` has a fresh battery (or is fixed): a spare again.
        False when it is not resting or failed (an airborne sortie is not cut short)."""
        s = self.sorties.get(vehicle)
        if s is None or s.phase not in ("resting", "failed", "landing"):
            return False
        del self.sorties[vehicle]
        self._event(s.mission, vehicle, "ready", note="marked ready by an operator")
        return True

    # -- a round -----------------------------------------------------------------------------

    async def step(
        self,
        mission: ReliefMission,
        plan: ReliefPlan | None,
        vehicles: Mapping[str, VehicleNow],
        now_s: float,
    ) -> None:
        """Move the mission's sorties on and start the ones due (module docstring)."""
        if not self.enabled:
            return
        try:
            spec = self.missions.get(mission.mission)
        except Exception:  # deleted meanwhile
            return
        if not spec.auto_dispatch:
            return
        guards = {vid: (e, n) for vid, e, n in mission.guards}
        r = _Round(spec, mission, vehicles, guards, now_s, {} if plan is None else plan.leave_by_s)
        for s in [s for s in self.sorties.values() if s.mission == mission.mission]:
            v = vehicles.get(s.vehicle)
            if v is not None:
                await self._advance(r, s, v)
        if plan is not None:
            await self._expire(r, plan)
            await self._launch(r, plan)
        self._restore(r)

    async def _advance(
        self,
        r: _Round,
        s: Sortie,
        v: VehicleNow,
    ) -> None:
        spec, mission, vehicles, guards, now_s = r.spec, r.mission, r.vehicles, r.guards, r.now_s
        t = v.telemetry
        if v.held is not None and s.phase in ("handing", "home", "landing"):
            # an operator, a pilot or a failsafe has it now: theirs to bring down
            del self.sorties[s.vehicle]
            self._event(s.mission, s.vehicle, "cancelled", note=v.held)
            return
        if s.phase in ("out", "waiting"):
            failed = s.first is not None and s.first.done() and not s.first.result().ok
            if failed or v.dispatch == "failed" or v.held is not None:
                why = v.held or (s.first.result().error if failed and s.first else None)
                self._fail(s, now_s, why or "its order failed")
                if t.in_air and v.held is None:  # not stranded in the air: home, and land
                    await self._send_home(r, s.vehicle, "failed")
                if self._sortie_phase(s.relieves or "") in ("home", "landing"):
                    # the tired vehicle left already (its reserve came first): its guard is
                    # empty, the mission re-plans with the vehicles left
                    self._replan(s.mission, now_s, force=True)
                return
            assert s.relieves is not None
            guard = guards.get(s.relieves)
            if guard is None:
                # a re-plan gave the tired vehicle no guard: nothing to relieve; the relief is
                # an airborne spare (or still a ground one) for the next plans
                del self.sorties[s.vehicle]
                self._event(s.mission, s.vehicle, "cancelled", relieves=s.relieves,
                            note=f"{s.relieves} holds no guard any more")  # fmt: skip
                return
            moved = s.guard_en is None or math.dist(guard, s.guard_en) > SPOT_MOVE_M
            # the tired vehicle left already (its reserve came first)
            gone = self._sortie_phase(s.relieves) in ("home", "landing")
            if moved and s.phase == "waiting":
                # a re-plan moved the guard its relief waits beside: the relief takes it over
                # now and flies there itself. Flying both on (the tired vehicle to the guard,
                # the relief to a new spot beside it, then the overlap again) left the guard
                # empty when the tired one's reserve came first: twice 19 s in the 3-hour
                # benchmark's run R
                if not gone:
                    await self._send_home(r, s.relieves, "relieved: its guard moved")
                s.phase, s.since_s = "handing", now_s
                return
            if moved or not self._spot_clear(r, s):
                await self._fly_out(r, s, guard)
                return
            if s.phase == "out" and v.dispatch == "arrived":
                s.phase, s.since_s = "waiting", now_s
                self._event(s.mission, s.vehicle, "waiting", relieves=s.relieves)
            if s.phase == "waiting":
                # a relief that came late shortens the overlap, never the tired vehicle's
                # reserve: in the 3-hour benchmark one waited out the whole overlap past its
                # guard's leave-by, and the guard landed under its reserve
                late = r.must_leave(s.relieves, self.margin_s)
                if gone or late or now_s - s.since_s >= self.overlap_s:
                    if not gone:  # (one on its way home already keeps its flight and tries)
                        why = "relieved: reserve" if late else "relieved"
                        await self._send_home(r, s.relieves, why)
                    s.phase, s.since_s = "handing", now_s
        elif s.phase == "handing":
            assert s.relieves is not None and s.spot_en is not None
            leaving = vehicles.get(s.relieves)
            guard = guards.get(s.relieves)
            if guard is None:  # a re-plan came first: it planned the relief already
                del self.sorties[s.vehicle]
                return
            if leaving is not None and not self._clear_of(spec, leaving, guard, mission):
                return  # still climbing out of the relief's way
            lonlat = mission.frame.to_lonlat(np.array(s.spot_en), field="position").reshape(2)
            plan = await self.missions.hand_over(
                s.mission, s.relieves, s.vehicle, (float(lonlat[0]), float(lonlat[1]))
            )
            del self.sorties[s.vehicle]
            if plan is not None:
                self._event(s.mission, s.vehicle, "handed_over", relieves=s.relieves,
                            revision=plan.properties.revision)  # fmt: skip
        elif s.phase == "home":
            refused = s.first is not None and s.first.done() and not s.first.result().ok
            home_en = position_enu(mission.frame, v.home)
            here_en = position_enu(mission.frame, t.position)
            over_home = (
                home_en is not None
                and here_en is not None
                and math.dist(home_en, here_en) <= HOME_TOLERANCE_M
            )
            if s.due_s is not None and now_s > s.due_s and t.in_air and not over_home:
                # whatever holds it up (a pilot waiting, an arrival short of home): the
                # battery does not wait -- the autopilot's return, as for a failed flight
                far = (
                    "?"
                    if home_en is None or here_en is None
                    else f"{math.dist(home_en, here_en):.0f} m"
                )
                why = f"flight home overdue: pilot {v.dispatch}, {far} from home"
                await self._return(s, now_s, why)
                return
            if refused:
                v = replace(v, dispatch="failed")  # its flight home never started
            if v.dispatch == "arrived" and not over_home:
                # the pilot's "arrived" is still its guard's (the order home not taken yet)
                return
            if v.dispatch == "arrived":
                outcome = await self.dispatcher.land(
                    s.vehicle, mission_id=s.mission, reason="relieved: landing at home"
                )
                if outcome.ok:
                    s.phase, s.since_s = "landing", now_s
                    self._event(s.mission, s.vehicle, "landing")
            elif v.dispatch in ("failed", "idle") and t.in_air and s.home_tries < HOME_TRIES:
                why = self._failure(s.vehicle, v.dispatch)
                # its flight home was refused or timed out (the airspace stayed busy): once more
                # from where it is -- a return climbs to the vehicle's own return altitude, up
                # to the ceiling for the last of a large fleet (in the 3-hour benchmark every
                # landing under the reserve came after one)
                await self._send_home(r, s.vehicle, f"again: {why}")
            elif v.dispatch in ("failed", "idle") and t.in_air:
                # ... and again: no third wait on a falling battery -- the autopilot's return,
                # at the altitude the mission gave it alone
                await self._return(s, now_s, self._failure(s.vehicle, v.dispatch))
        elif s.phase == "landing":
            if not t.in_air:
                s.phase, s.since_s = "resting", now_s
                self._event(s.mission, s.vehicle, "landed", battery_percent=t.battery_percent)
        elif s.phase == "resting" and not t.in_air and (t.battery_percent or 0) >= READY_PERCENT:
            del self.sorties[s.vehicle]
            self._event(s.mission, s.vehicle, "ready", battery_percent=t.battery_percent)

    def _spot_clear(self, r: _Round, s: Sortie) -> bool:
        """Whether the relief's waiting spot still keeps the separation from the plan's other
        guards: a re-plan can put a neighbour's guard beside it (seen in the 3-hour benchmark:
        that neighbour, 4.9 m from the spot, and the relief, then handed over, were each
        refused by the safety gate for the other's target for two minutes)."""
        if s.spot_en is None:
            return True
        others = [g for vid, g in r.guards.items() if vid not in (s.relieves, s.vehicle)]
        return bool(clear_of([s.spot_en], others, r.spec.station_separation_m)[0])

    def _clear_of(
        self,
        spec: MissionPublic,
        tired: VehicleNow,
        guard: tuple[float, float],
        mission: ReliefMission,
    ) -> bool:
        """Whether the tired vehicle is the separation away from its guard (3-D)."""
        p = tired.telemetry.position
        here = position_enu(mission.frame, p)
        if p is None or here is None or not tired.telemetry.in_air:
            return True
        dz = p.alt_amsl_m - (spec.origin.ground_alt_amsl_m + mission.altitude_m)
        return math.hypot(*(here - np.asarray(guard)), dz) >= spec.min_separation_m

    async def _expire(
        self,
        r: _Round,
        plan: ReliefPlan,
    ) -> None:
        """Guards at their leave-by with no relief waiting go home (the mission re-plans), and
        airborne spares no order uses at theirs."""
        mission, vehicles, guards, now_s = r.mission, r.vehicles, r.guards, r.now_s
        waiting = {s.relieves for s in self.sorties.values() if s.phase in ("waiting", "handing")}
        coming = {s.relieves for s in self.sorties.values() if s.phase == "out"}
        expired = [
            vid
            for vid in guards
            if r.must_leave(vid, self.margin_s)
            and vid not in waiting
            and self._sortie_phase(vid) not in ("home", "landing")
            and vid in vehicles
            and vehicles[vid].telemetry.in_air
        ]
        for vid in expired:
            await self._send_home(
                r, vid, "reserve: relief on its way" if vid in coming else "reserve: no relief"
            )
        # a relief on its way takes the guard over when it is there (its waiting turns to
        # handing at once): a re-plan now would drop the guard and cancel it, and only the
        # next one would fly it back (the guard unheld for minutes)
        if any(vid not in coming for vid in expired):
            self._replan(mission.mission, now_s, force=True)
        # airborne vehicles no plan or order uses (left out by a re-plan, a cancelled relief):
        # the dispatcher sends them nothing, so they would hover until empty
        for vid, home_by in plan.standby_home_by_s.items():
            v = vehicles.get(vid)
            if vid in guards or vid in self.sorties or v is None or not v.telemetry.in_air:
                continue
            if now_s >= home_by - self.margin_s:
                await self._send_home(r, vid, "standby: reserve")

    async def _launch(
        self,
        r: _Round,
        plan: ReliefPlan,
    ) -> None:
        """Start every order due by the next round."""
        mission, vehicles, guards, now_s = r.mission, r.vehicles, r.guards, r.now_s
        relieved = {
            s.relieves
            for s in self.sorties.values()
            if s.relieves is not None and s.phase in ("out", "waiting", "handing")
        }
        for order in plan.orders:
            if order.launch_s > now_s + LAUNCH_LEAD_SHARE * self.margin_s:
                break  # by launch time
            tired = order.relieves
            if tired is None or tired not in guards or tired in relieved:
                continue
            if order.vehicle in self.sorties or order.vehicle in guards:
                continue
            v = vehicles.get(order.vehicle)
            if v is None or v.held is not None:
                continue
            s = Sortie(order.vehicle, mission.mission, "out", now_s, relieves=tired)
            self.sorties[order.vehicle] = s
            relieved.add(tired)
            await self._fly_out(r, s, guards[tired])

    def _restore(
        self,
        r: _Round,
    ) -> None:
        """Fewer guards than the mission's robots and a spare free, a guard whose vehicle is
        still on the ground after its take-off failed (set aside), or one whose order failed
        in the air: re-plan (and so dispatch) again."""
        spec, mission, vehicles, now_s = r.spec, r.mission, r.vehicles, r.now_s
        failed = [
            vid
            for vid, _, _ in mission.guards
            if vid in vehicles
            and vid not in self.sorties
            and vehicles[vid].dispatch == "failed"
            and vehicles[vid].held is None
        ]
        grounded = [vid for vid in failed if not vehicles[vid].telemetry.in_air]
        for vid in grounded:
            # its pilot tried the take-off already (DispatchConfig.launch_attempts): set it
            # aside as a spare that failed is, and give its guard to another vehicle -- before,
            # nothing tried again until the next route update (seen on ArduCopter SITL: two
            # guards on the ground for 10 minutes after refused armings)
            s = self.sorties[vid] = Sortie(vid, mission.mission, "failed", now_s)
            self._fail(s, now_s, self.dispatcher.pilot(vid).failure or "its take-off failed")
        if failed:
            # one whose order failed in the air (the airspace stayed busy) holds where it is:
            # the re-plan keeps the guards and its dispatch tries again -- before, nothing did
            # until the next route update (the 3-hour benchmark: guards unheld 1-4 min)
            self._replan(mission.mission, now_s, force=bool(grounded))
            return
        if len(mission.guards) >= spec.robots:
            return
        held = {vid for vid, _, _ in mission.guards}
        free = [
            v
            for vid, v in vehicles.items()
            if vid not in held
            and vid not in self.sorties
            and v.held is None
            and (v.telemetry.in_air or (v.telemetry.battery_percent or 0.0) >= READY_PERCENT)
        ]
        if free:
            self._replan(mission.mission, now_s)

    # -- actions -----------------------------------------------------------------------------

    async def _fly_out(
        self,
        r: _Round,
        s: Sortie,
        guard: tuple[float, float],
    ) -> None:
        spec, mission, vehicles, now_s = r.spec, r.mission, r.vehicles, r.now_s
        v = vehicles[s.vehicle]
        state = await self.missions.planning_state(s.mission)
        start = _start_en(mission, v)
        if start is None:
            self._fail(s, now_s, "position unknown")
            return
        assert s.relieves is not None
        taken = [
            o.spot_en
            for o in self.sorties.values()
            if o is not s and o.spot_en is not None and o.mission == s.mission
        ]
        others = np.array(
            [(e, n) for vid, e, n in mission.guards if vid != s.relieves] + taken, dtype=float
        ).reshape(-1, 2)
        tired = vehicles.get(s.relieves)
        leaving_to = None if tired is None else position_enu(mission.frame, tired.home)
        try:
            spot = handover_spot(
                guard, start, others, spec.station_separation_m, state.reachable, leaving_to
            )
        except PlannerError as exc:
            self._fail(s, now_s, f"no waiting spot: {exc}")
            return
        paths, _ = state.flight_graph.paths(start[None, :], spot[None, :])
        s.guard_en, s.spot_en = guard, (float(spot[0]), float(spot[1]))
        s.phase, s.since_s = "out", now_s
        yaw = _heading_of(self.missions, s.mission, s.relieves)
        s.first = await self._fly(spec, mission, s.vehicle, paths[0], yaw)
        self._event(s.mission, s.vehicle, "launched", relieves=s.relieves,
                    airborne=v.telemetry.in_air)  # fmt: skip

    async def _send_home(
        self,
        r: _Round,
        vehicle: str,
        why: str,
    ) -> None:
        spec, mission, vehicles, now_s = r.spec, r.mission, r.vehicles, r.now_s
        v = vehicles.get(vehicle)
        if v is None:
            return
        start = _start_en(mission, v)
        home = position_enu(mission.frame, v.home)
        s = self.sorties.get(vehicle)
        if s is None or s.phase != "home":
            s = self.sorties[vehicle] = Sortie(vehicle, mission.mission, "home", now_s, note=why)
        if start is None or home is None:
            s.note = "position or home unknown: the vehicle's own failsafes decide"
            return
        state = await self.missions.planning_state(mission.mission)
        paths, _ = state.flight_graph.paths(start[None, :], home[None, :])
        yaw = v.telemetry.heading_deg if v.telemetry.heading_deg is not None else 0.0
        s.home_tries += 1
        s.first = await self._fly(spec, mission, vehicle, paths[0], yaw)
        path_m = polyline_length(paths[0])
        flight = leg_time_s(path_m, v.cruise_m_s, v.accel_m_s2)
        # twice the flight, a wait for airspace and the margin: then it is overdue
        wait = self.dispatcher.config.airspace_wait_s
        s.due_s = now_s + HOME_OVERDUE_FACTOR * flight + wait + self.margin_s
        self._event(mission.mission, vehicle, "home", note=why,
                    battery_percent=v.telemetry.battery_percent, path_m=round(path_m, 1),
                    straight_m=round(math.dist(start, home), 1))  # fmt: skip

    async def _fly(
        self,
        spec: MissionPublic,
        mission: ReliefMission,
        vehicle: str,
        path_en: FloatArray,
        yaw_deg: float,
    ) -> asyncio.Future[CommandResultPublic]:
        lonlat = mission.frame.to_lonlat(np.asarray(path_en, dtype=float), field="position")
        alt = spec.origin.ground_alt_amsl_m + mission.altitude_m
        path = [GeoPosition(float(p[1]), float(p[0]), alt) for p in lonlat.reshape(-1, 2)]
        return await self.dispatcher.fly(
            spec, vehicle, path, yaw_deg, seq=mission.seq, revision=mission.revision
        )

    async def _return(self, s: Sortie, now_s: float, why: str) -> None:
        """The autopilot's return for a vehicle on its way home (``why`` in the event); tried
        again next round when refused."""
        outcome = await self.dispatcher.return_home(
            s.vehicle, mission_id=s.mission, reason=f"{why}: return"
        )
        if outcome.ok:
            s.phase, s.since_s = "landing", now_s
            self._event(s.mission, s.vehicle, "returning", note=f"autopilot return: {why}")
        elif s.note != (refused := f"return refused: {outcome.error}"):  # once, not each round
            s.note = refused
            self._event(s.mission, s.vehicle, "return_refused", note=outcome.error or why)

    def _failure(self, vehicle: str, state: str) -> str:
        """``flight home failed: <the pilot's reason>`` (or ``idle``: its order was dropped)."""
        why = self.dispatcher.pilot(vehicle).failure if state == "failed" else None
        return f"flight home {state}" + (f": {why}" if why else "")

    def _fail(self, s: Sortie, now_s: float, why: str) -> None:
        s.phase, s.since_s, s.note = "failed", now_s, why
        logger.warning("relief %s failed: %s", s.vehicle, why,
                       extra={"mission": s.mission, "vehicle_id": s.vehicle})  # fmt: skip
        self._event(s.mission, s.vehicle, "failed", relieves=s.relieves, note=why)

    def _replan(self, mission_id: int, now_s: float, *, force: bool = False) -> None:
        last = self._replanned_s.get(mission_id, -math.inf)
        if not force and now_s - last < REPLAN_ROUNDS * self.period_s:
            return
        self._replanned_s[mission_id] = now_s
        task = asyncio.get_running_loop().create_task(
            self.missions.replan(mission_id, trigger="relief"), name=f"relief-replan-{mission_id}"
        )
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def _event(self, mission: int, vehicle: str, action: str, **data: Any) -> None:
        if self.publish is not None:
            self.publish(mission, vehicle, {"action": action, **data})

    async def close(self) -> None:
        for task in list(self._tasks):
            task.cancel()


def _start_en(mission: ReliefMission, v: VehicleNow) -> FloatArray | None:
    """Where a sortie of ``v`` starts: where it is, or its home on the ground."""
    t = v.telemetry
    return position_enu(mission.frame, t.position if t.position is not None else v.home)


def _heading_of(missions: MissionService, mission_id: int, vehicle: str) -> float:
    """The camera yaw of ``vehicle``'s guard in the latest plan (0 when it has none)."""
    plan = missions.latest_plan(mission_id)
    for g in [] if plan is None else guards_of(plan):
        if g.properties.vehicle == vehicle:
            return float(g.properties.heading_deg)
    return 0.0
