"""One vehicle's flight of its latest order: take off if needed, then its path a goto at a time.

A :class:`Pilot` (a task per vehicle) flies the :class:`FlightOrder` a dispatch gave it: arm
and take off to its transit layer if on the ground, fly the planner path one goto per
waypoint, descend at the guard to the guard altitude -- or, when the dispatch planned a direct
hop, fly the path at the guard altitude. Each motion is reserved in the
:class:`~service.dispatch.airspace.Airspace` as far as it is clear and sent through the
mission's safety gate; a newer order pre-empts the current one at once. See
``docs/dispatch.md``.

What a pilot needs from its dispatcher (tolerances, the shared airspace, the fleet, the
command log, its events) is the :class:`Controller` protocol, which
:class:`service.dispatch.dispatcher.Dispatcher` satisfies: this module does not import it.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Literal, Protocol

from fleet.altitude import offset_position
from fleet.errors import SafetyViolation
from fleet.manager import Fleet
from fleet.safety import SafetyGate, SafetyRule
from fleet.types import (
    CommandOutcome,
    GeoPosition,
    GotoTarget,
    HealthState,
    Telemetry,
)
from planner.kinematics import travel_time_s
from service.actor import SERVICE_ACTOR
from service.dispatch.airspace import XYZ, Airspace
from service.dispatch.config import DispatchConfig
from service.dispatch.gate import Footprints
from service.dispatch.legs import (
    along,
    corner_depth_m,
    distance3_m,
    flight_time_s,
    horizontal_m,
    step_away,
    turn_cos,
)
from service.dispatch.transit_camera import TransitCamera, WatchYaw
from service.schemas import CommandResultPublic

__all__ = [
    "Controller",
    "DispatchRecord",
    "FlightOrder",
    "Pilot",
    "route_from",
]

logger = logging.getLogger(__name__)


@dataclass
class DispatchRecord:
    """Timing of one dispatch: when it started and when each vehicle's first command went.

    The dispatcher makes it and its orders carry it (:attr:`FlightOrder.record`): the pilots
    note which first commands waited or went part of the way."""

    mission_id: int
    seq: int
    started_s: float
    first_sent_s: dict[str, float] = field(default_factory=dict)
    #: vehicles whose first command waited for clear airspace (another vehicle's reservation)
    waited: set[str] = field(default_factory=set)
    #: vehicles whose first goto went to the clear part of their first motion only
    partial: set[str] = field(default_factory=set)
    #: vehicles already on station at their guard: sent nothing (the plan reached them at once)
    on_station: set[str] = field(default_factory=set)

    @property
    def last_first_command_s(self) -> float | None:
        return max(self.first_sent_s.values()) if self.first_sent_s else None

    @property
    def last_unhindered_first_command_s(self) -> float | None:
        """Like :attr:`last_first_command_s`, over the vehicles that did not wait."""
        times = [t for v, t in self.first_sent_s.items() if v not in self.waited]
        return max(times) if times else None


@dataclass
class FlightOrder:
    """What one vehicle is told to do by one plan."""

    mission_id: int
    seq: int
    revision: int
    vehicle_id: str
    path: list[GeoPosition]  # at the guard altitude, guard last
    yaw_deg: float
    guard_amsl_m: float
    layer_amsl_m: float
    min_separation_m: float
    gate: SafetyGate
    footprints: Footprints
    first: asyncio.Future[CommandResultPublic] = field(repr=False)
    record: DispatchRecord | None = field(default=None, repr=False)
    #: the dispatch planned a direct hop at the guard altitude (:func:`planner.layers.plan_layers`)
    hop: bool = False
    #: the highest transit layer it may be given (None: any): a relief's flight is timed for
    #: :data:`service.dispatch.layers.TYPICAL_LAYERS`
    highest_layer: int | None = None
    #: whose request the plan answers (a token's name, or the service): the command log's actor
    actor: str = SERVICE_ACTOR

    @property
    def guard(self) -> GeoPosition:
        return self.path[-1]


#: The motions that keep the vehicle's altitude.
_LEVEL = frozenset({"leg", "hop"})


class _Preempted(Exception):
    """A newer order arrived."""


class _NotClear(Exception):
    """A motion that had to be clear at once is not (airspace or the gate's separation)."""


class _OffRoute(_NotClear):
    """The vehicle is no longer where its first motion was routed from (it flew on with its
    previous goto while the motion waited for airspace), and from where it is now that leg
    would cut a footprint: route again from here."""


class _OrderFailed(Exception):
    def __init__(self, result: CommandResultPublic) -> None:
        super().__init__(result.error)
        self.result = result


@dataclass
class _Motion:
    target: GeoPosition
    what: str  # "climb", "leg", "descent", "hop"
    final: bool = False
    #: the next motion starts this far before the target (a corner flown without stopping)
    lookahead_m: float = 0.0
    #: how far this motion may stray from its segment (it starts inside a cut corner)
    margin_m: float = 0.0
    #: the corner it cuts (the previous motion's target), when ``margin_m`` > 0
    corner: GeoPosition | None = None
    #: where the vehicle was when this (first) level motion was routed; a leg clear from there
    #: is flown from where the vehicle is when its goto goes, so it is checked again then
    routed_from: GeoPosition | None = None


class Controller(Protocol):
    """What a :class:`Pilot` needs from whoever dispatches it (the
    :class:`~service.dispatch.dispatcher.Dispatcher` satisfies it)."""

    config: DispatchConfig
    airspace: Airspace
    fleet: Fleet
    #: ``(mission, here) -> compass yaw`` a vehicle on its way turns to (None: keep its own)
    watch_yaw: WatchYaw | None

    def live_positions(self, exclude: str | None = None) -> dict[str, XYZ]:
        """Positions of the airborne vehicles (not ``exclude``) in the airspace frame."""

    def vertical_destination(self, vehicle_id: str, here: GeoPosition) -> float | None:
        """The altitude AMSL a vehicle at ``here`` is climbing or descending to, if any."""

    async def command(
        self,
        order: FlightOrder,
        command: str,
        payload: dict[str, Any],
        send: Callable[[Fleet], Awaitable[CommandOutcome | dict[str, CommandOutcome]]],
        *,
        gate: SafetyGate | None = None,
    ) -> CommandOutcome:
        """Log, send and complete one command of ``order``'s vehicle; its outcome."""

    def publish_vehicle(
        self, order: FlightOrder, status: str, result: CommandResultPublic | None
    ) -> None:
        """Publish a ``dispatch_vehicle`` event: the order ``arrived`` or ``failed``."""

    async def hold_after_failure(self, order: FlightOrder, result: CommandResultPublic) -> None:
        """Hold the vehicle of a failed order where it is."""

    def waiting_for(self, vehicle_id: str) -> str | None:
        """The vehicle whose airspace ``vehicle_id``'s pilot is waiting for now, if any."""

    def refused_for(self, vehicle_id: str) -> str | None:
        """The vehicle whose target the gate keeps ``vehicle_id``'s motion from, if any."""


class Pilot:
    """One vehicle's flight of its latest order (a task per vehicle)."""

    def __init__(self, dispatcher: Controller, vehicle_id: str) -> None:
        self.dispatcher = dispatcher
        self.vehicle_id = vehicle_id
        self._next: FlightOrder | None = None
        self._wake = asyncio.Event()
        self.order: FlightOrder | None = None
        self.state = "idle"
        #: why its last order failed (None until one does)
        self.failure: str | None = None
        #: the vehicle its last airspace check found in the way (None: clear), or the one whose
        #: target the safety gate refused its last goto for
        self.blocker: str | None = None
        #: the vehicle whose target the gate keeps its motion from (a goto refused, or backed
        #: off short of it); None once a whole motion goes
        self.refused_for: str | None = None
        #: where its camera looks on the way (turned by the waits of an order whose goto went)
        self.camera = TransitCamera(
            vehicle_id,
            dispatcher.config,
            lambda: self._telemetry().position,
            lambda: self.dispatcher.watch_yaw,
        )
        self._task = asyncio.get_running_loop().create_task(self._run(), name=f"pilot-{vehicle_id}")

    # -- control ------------------------------------------------------------------------

    def assign(self, order: FlightOrder) -> None:
        """Fly ``order`` from now on (pre-empts the current one)."""
        if self._next is not None and not self._next.first.done():
            self._next.first.set_result(self._pending_result("superseded by a newer plan"))
        self._next = order
        self._wake.set()

    def stop(self) -> None:
        """Drop the current and pending order (a manual command took over)."""
        if self._next is not None and not self._next.first.done():
            self._next.first.set_result(self._pending_result("cancelled by a manual command"))
        self._next = None
        self._stop_requested = True
        self._wake.set()

    async def close(self) -> None:
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task
        await self.camera.close()

    def _pending_result(self, reason: str) -> CommandResultPublic:
        return CommandResultPublic(
            vehicle=self.vehicle_id, command="goto", ok=False, error=reason, error_type="Pending"
        )

    # -- the task -----------------------------------------------------------------------

    _stop_requested = False
    _waiting: tuple[int, str] | None = None

    async def _run(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            order, self._next = self._next, None
            self._stop_requested = False
            if order is None:
                self.order = None
                self.state = "idle"
                continue
            self.order = order
            self.refused_for = None
            try:
                self.state = "flying"
                await self._fly(order)
                self.state = "arrived"
                self.dispatcher.publish_vehicle(order, "arrived", None)
            except _Preempted:
                if not order.first.done():
                    order.first.set_result(self._pending_result("superseded before moving"))
                continue
            except _OrderFailed as exc:
                self.state = "failed"
                self.failure = exc.result.error
                if not order.first.done():
                    order.first.set_result(exc.result)
                self.dispatcher.publish_vehicle(order, "failed", exc.result)
                await self.dispatcher.hold_after_failure(order, exc.result)
            except asyncio.CancelledError:
                if not order.first.done():
                    order.first.set_result(self._pending_result("dispatcher closed"))
                raise
            except Exception as exc:  # a bug here must not kill the pilot
                logger.exception("pilot %s failed", self.vehicle_id, extra=self._extra)
                result = CommandResultPublic(
                    vehicle=self.vehicle_id,
                    command="dispatch",
                    ok=False,
                    error=str(exc),
                    error_type=type(exc).__name__,
                )
                self.state = "failed"
                self.failure = result.error
                if not order.first.done():
                    order.first.set_result(result)
                self.dispatcher.publish_vehicle(order, "failed", result)

    @property
    def _extra(self) -> dict[str, Any]:
        return {"vehicle_id": self.vehicle_id}

    def _check_interrupt(self) -> None:
        if self._next is not None:
            raise _Preempted
        if self._stop_requested:
            raise _Preempted

    def _telemetry(self) -> Telemetry:
        return self.dispatcher.fleet.telemetry(self.vehicle_id)[self.vehicle_id]

    def _check_lost(self, order: FlightOrder, command: str) -> None:
        if self.dispatcher.fleet.health(self.vehicle_id) is HealthState.LOST:
            raise _OrderFailed(
                CommandResultPublic(
                    vehicle=self.vehicle_id,
                    command=command,
                    ok=False,
                    error=f"{self.vehicle_id}: lost while flying mission {order.mission_id}",
                    error_type="VehicleLost",
                )
            )

    async def _fly(self, order: FlightOrder) -> None:
        telemetry = self._telemetry()
        if not telemetry.in_air or telemetry.position is None:
            await self._take_off(order, telemetry)
            telemetry = self._telemetry()
        assert telemetry.position is not None
        motions = self._motions(order, telemetry.position)
        settle = self._settle(order, telemetry.position)
        if settle is not None and motions[0].what != "hop":
            motions = await self._start_or_settle(order, motions, settle)
        motions = await self._brake_first(order, motions)
        if motions and motions[0].what == "hop":
            try:
                await self._move(order, motions[0], clear="all")
            except _NotClear:
                # another vehicle is still near the hop, or the gate keeps the guard for one:
                # go by the layer at once rather than wait
                telemetry = self._telemetry()
                assert telemetry.position is not None
                motions = self._motions(order, telemetry.position, hop=False)
            else:
                # on its way at the guard altitude: the other legs of the hop wait if need be
                motions = motions[1:]
        while motions:
            try:
                await self._move(order, motions[0])
            except _OffRoute:
                # it drifted on its previous goto while waiting: route from where it is now
                telemetry = self._telemetry()
                assert telemetry.position is not None
                motions = self._motions(order, telemetry.position, hop=False)
                continue
            motions = motions[1:]
        await self._face_guard(order)

    # -- the camera on the way ----------------------------------------------------------

    async def _face_guard(self, order: FlightOrder) -> None:
        """On station: the guard's yaw (a turn that fails twice fails the order: the guard
        would watch the wrong way)."""
        failed = await self.camera.on_station(order, order.yaw_deg, partial(self._turn, order))
        if failed is not None:
            raise _OrderFailed(CommandResultPublic.from_outcome(failed))

    async def _turn(self, order: FlightOrder, yaw_deg: float, why: str) -> CommandOutcome:
        return await self.dispatcher.command(
            order,
            "turn",
            {"yaw_deg": round(yaw_deg, 1), "why": why},
            lambda f: f.turn(self.vehicle_id, yaw_deg),
        )

    async def _brake_first(self, order: FlightOrder, motions: list[_Motion]) -> list[_Motion]:
        """The motions to fly, after braking first if the vehicle's momentum would sweep it
        too close to another.

        A vehicle given a new order while it flies fast does not fly the straight segment
        to its first target: it turns in an arc, carried on along its course, inside the
        triangle of where it is, its stopping point and the target (ArduCopter SITL,
        re-planned at 10 m/s: 0.84 m inside a segment clear by 0.10 m, 9.16 m from a guard;
        PX4 SITL at 9.6 m/s: 12 m inside, 0.38 m from one). The stopping point is
        ``v t + v^2 / 2a`` ahead, ``t`` :attr:`DispatchConfig.brake_reaction_s` for the
        command's way and the autopilot's jerk limit (PX4 SITL stopped 24 m on where
        ``v^2 / 2a`` said 15). When that triangle's far sides are not clear by the
        separation, the vehicle first flies on to the stopping point (the way it is going, at
        its altitude) and slows down there; its motions start from there: straight to the
        first target if that is clear, else back to where it braked first."""
        cfg = self.dispatcher.config
        t = self._telemetry()
        here, velocity = t.position, t.velocity_ned_m_s
        if not motions or here is None or velocity is None or motions[0].what not in _LEVEL:
            return motions
        first = motions[0]
        if abs(first.target.alt_amsl_m - here.alt_amsl_m) > cfg.arrive_alt_tolerance_m:
            return motions
        speed = math.hypot(velocity[0], velocity[1])
        accel = self.dispatcher.fleet.performance(self.vehicle_id).accel_m_s2
        if speed < cfg.brake_speed_m_s or not math.isfinite(accel) or accel <= 0:
            return motions
        ahead = speed * cfg.brake_reaction_s + speed * speed / (2.0 * accel)
        stop = offset_position(here, velocity[0] / speed * ahead, velocity[1] / speed * ahead)
        if corner_depth_m(here, stop, first.target) < cfg.arrive_tolerance_m:
            return motions  # on its way there already: the segment is what it flies
        why = self._clear(order, stop, first.target) or self._clear(order, here, stop)
        if why is None:
            return motions
        if order.gate.check(self.vehicle_id, stop) is not None:
            return motions  # the gate would refuse the stop: fly as routed
        logger.info(
            "%s brakes %.0f m on before its new course (%.1f m/s): %s",
            self.vehicle_id,
            ahead,
            speed,
            why,
            extra=self._extra,
        )
        try:
            await self._move(order, _Motion(stop, "leg"), clear="start")
        except _NotClear:
            return motions

        def slow(t: Telemetry) -> bool:
            v = t.velocity_ned_m_s
            return v is not None and math.hypot(v[0], v[1]) < cfg.brake_speed_m_s

        # "there" within the arrival tolerance can still be 8 m/s (PX4 SITL): the way on is
        # judged once it has slowed down
        await self._wait_for(order, slow, "goto", "slow down", stop, speed / accel)
        there = self._telemetry().position
        assert there is not None
        if self._clear(order, there, first.target) is None:
            return self._motions(order, there)
        # the way on from the stop passes the other too close: back to where it braked, from
        # where the first motion was clear, and on as routed from there
        back = _Motion(GeoPosition(here.lat, here.lon, there.alt_amsl_m), "leg")
        return [back, *self._motions(order, here)]

    def _settle(self, order: FlightOrder, here: GeoPosition) -> _Motion | None:
        """The rest of the climb or descent the vehicle is in the middle of (its airspace is
        reserved already), or ``None``."""
        end = self.dispatcher.vertical_destination(self.vehicle_id, here)
        if end is None:
            return None
        settle = _vertical(here, end)
        # over a footprint (a vertical move is never started there, but the vehicle may have
        # drifted over one since) the rest of the move could end in its keep-out, or out of
        # the fence: the motions leave it level first instead
        return None if self._refused_in_place(order, settle.target) else settle

    async def _start_or_settle(
        self, order: FlightOrder, motions: list[_Motion], settle: _Motion
    ) -> list[_Motion]:
        """Fly the first motion of a vehicle re-planned mid-climb or mid-descent, or end that
        vertical move first; the motions left to fly.

        The vehicle ends its vertical move when it hops from the guard altitude it is
        descending to (the layers counted it there), or when its first motion cannot start at
        once (it would hold where it is, between layers, across the others' legs); the rest of
        that move is its own airspace, so it goes at once. In the second case, if even that is
        refused (the gate keeps the spot for another vehicle's target), it waits for its first
        motion as usual.
        """
        tolerance = self.dispatcher.config.arrive_alt_tolerance_m
        if order.hop and abs(settle.target.alt_amsl_m - order.guard_amsl_m) <= tolerance:
            await self._move(order, settle)
        else:
            try:
                await self._move(order, motions[0], clear="start")
            except _NotClear:
                pass
            else:
                return motions[1:]
            try:
                await self._move(order, settle, clear="start")
            except _NotClear:
                return motions
        here = self._telemetry().position
        assert here is not None
        return self._motions(order, here)

    def _motions(self, order: FlightOrder, here: GeoPosition, *, hop: bool = True) -> list[_Motion]:
        """The gotos that take the vehicle from ``here`` along the order's path."""
        cfg = self.dispatcher.config
        rest = route_from(order, here, cfg.arrive_tolerance_m)
        guard = order.guard
        at_guard_alt = abs(here.alt_amsl_m - order.guard_amsl_m) <= cfg.arrive_alt_tolerance_m
        if hop and order.hop and at_guard_alt:
            # whether it is clear is the hop's own first check (_move(clear="all"))
            hops = [_Motion(GeoPosition(w.lat, w.lon, order.guard_amsl_m), "hop") for w in rest]
            hops[0].routed_from = here
            hops[-1].final = True
            self._round_corners(order, here, hops)
            return hops
        layer = order.layer_amsl_m
        motions: list[_Motion] = []
        legs = [_Motion(GeoPosition(w.lat, w.lon, layer), "leg") for w in rest]
        if abs(here.alt_amsl_m - layer) > cfg.arrive_alt_tolerance_m:
            vertical = _vertical(here, layer)
            # the first waypoint whose spot on the layer the gate allows: the path's start,
            # put back in front by route_from, is where the vehicle was when planned -- over
            # a roof on a higher layer, say -- and on this layer may lie in its keep-out
            allowed = next(
                (i for i, leg in enumerate(legs) if not self._refused_in_place(order, leg.target)),
                len(legs) - 1,
            )
            if self._refused_in_place(order, vertical.target) or allowed > 0:
                # over a footprint, the new altitude is inside its keep-out (a lower layer
                # under its roof's ceiling, or any altitude over a building of unknown
                # height), or a hair out of the fence (a leg along its edge, overshot: the
                # 3-hour benchmark's order refused 0.3 m out); or the way back onto the path
                # is: leave it level at the altitude it holds (the way it came), and change
                # altitude at the first waypoint allowed on the layer (the planner keeps its
                # waypoints clear of every footprint and inside the fence)
                for w in rest[: allowed + 1]:
                    motions.append(_Motion(GeoPosition(w.lat, w.lon, here.alt_amsl_m), "leg"))
                motions.append(_vertical(motions[-1].target, layer))
                legs = legs[allowed + 1 :]
            else:
                motions.append(vertical)
        motions.extend(legs)
        if abs(layer - order.guard_amsl_m) > 1e-6:
            motions.append(
                _Motion(GeoPosition(guard.lat, guard.lon, order.guard_amsl_m), "descent")
            )
        first_level = next((m for m in motions if m.what == "leg"), None)
        if first_level is not None and first_level is motions[0]:
            first_level.routed_from = here
        elif first_level is not None and motions[0].what != "leg":
            # after a vertical move at ``here``: the leg starts there
            first_level.routed_from = motions[0].target
        motions[-1].final = True
        self._round_corners(order, here, motions)
        return motions

    def _refused_in_place(self, order: FlightOrder, target: GeoPosition) -> bool:
        """Whether the gate would refuse ``target`` for where it is (a keep-out: a footprint
        below its ceiling; or out of the geofence): such a goto is never built."""
        refusal = order.gate.check(self.vehicle_id, target)
        return refusal is not None and refusal.rule in (SafetyRule.KEEP_OUT, SafetyRule.GEOFENCE)

    def _round_corners(self, order: FlightOrder, here: GeoPosition, motions: list[_Motion]) -> None:
        """Give each corner between two level motions a lookahead (``DispatchConfig.
        corner_lookahead_max_m``): the vehicle turns towards the next waypoint before it
        stops at this one. The lookahead is at most the vehicle's stopping distance at
        cruise (so braking along the first leg would end before the corner: it turns inside
        the triangle of the corner), half of either leg, and only where that triangle keeps
        half the clearance from the footprints; the next motion keeps the separation plus
        the triangle's depth from the others. Corners sharper than 90 degrees are flown
        stop-and-go, as are all corners of a vehicle with no acceleration limit (nothing to
        gain)."""
        cfg = self.dispatcher.config
        perf = self.dispatcher.fleet.performance(self.vehicle_id)
        if cfg.corner_lookahead_max_m <= 0 or not math.isfinite(perf.accel_m_s2):
            return
        stop = perf.cruise_m_s**2 / (2.0 * perf.accel_m_s2)
        previous = here
        for motion, following in itertools.pairwise(motions):
            start, corner, after = previous, motion.target, following.target
            previous = corner
            level = motion.what == following.what and motion.what in ("leg", "hop")
            if not level:
                continue
            a, b = horizontal_m(start, corner), horizontal_m(corner, after)
            if min(a, b) < 1e-6 or turn_cos(start, corner, after) < -0.01:  # > 90 degrees
                continue
            lookahead = min(stop, cfg.corner_lookahead_max_m, a / 2.0, b / 2.0)
            while lookahead >= cfg.min_step_m:
                entry = along(corner, start, lookahead / a)
                if order.footprints.corner_is_clear(entry, corner, after):
                    motion.lookahead_m = lookahead
                    following.margin_m = corner_depth_m(entry, corner, after)
                    following.corner = corner
                    break
                lookahead /= 2.0

    def _clear(
        self, order: FlightOrder, a: GeoPosition, b: GeoPosition, margin_m: float = 0.0
    ) -> str | None:
        d = self.dispatcher
        conflict = d.airspace.conflict(
            self.vehicle_id,
            d.airspace.xyz(a),
            d.airspace.xyz(b),
            order.min_separation_m + margin_m,
            d.live_positions(exclude=self.vehicle_id),
        )
        self.blocker = None if conflict is None else conflict.vehicle_id
        return None if conflict is None else str(conflict)

    async def _give_way(self, order: FlightOrder, here: GeoPosition) -> bool:
        """Two vehicles each waiting for the other -- one hovering on the other's way, waiting
        for the part of that way the other reserved (a take-off column under a flight home
        when the layers cannot keep them apart, the 3-hour benchmark's home area), or refused
        by the safety gate for a target within the separation of the other's (a flight home's
        descent beside a climb that waits for that descent): neither moves until one order
        fails. The one with more battery (the later id on a tie) climbs one separation out of
        the other's way (or, under the ceiling, descends one, never below the guard altitude),
        or else, when the gate keeps one of the two from the other's target and they are
        within the separation, hops level straight away from the other (:func:`step_away`);
        then it holds until the other goes on (:meth:`_let_pass`). True when it gave way (its
        motions are then routed again from there), False when it is not its turn or no move
        is clear."""
        other = self.blocker
        if other is None or self.dispatcher.waiting_for(other) != self.vehicle_id:
            return False
        fleet = self.dispatcher.fleet
        mine, theirs = (fleet.telemetry(v)[v].battery_percent for v in (self.vehicle_id, other))
        if (mine if mine is not None else 100.0, self.vehicle_id) < (
            theirs if theirs is not None else 100.0,
            other,
        ):
            return False  # the other gives way
        step = max(order.min_separation_m, 1.0)
        tolerance = self.dispatcher.config.arrive_alt_tolerance_m
        moves: list[tuple[_Motion, float]] = []
        for alt in (here.alt_amsl_m + step, here.alt_amsl_m - step):
            if alt >= order.guard_amsl_m - tolerance:  # never under the guard altitude
                moves.append((_vertical(here, alt), step))
        d = self.dispatcher
        there = d.fleet.telemetry(other)[other].position
        crossed = self.refused_for == other or d.refused_for(other) == self.vehicle_id
        if there is not None and crossed:
            # a vertical move is no way out of the gate's horizontal target separation; for
            # two waits for airspace it is (a hop there only churned: move, route, wait again)
            cfg = d.config
            margin = cfg.stop_margin_m + cfg.arrive_tolerance_m
            away = step_away(here, there, order.min_separation_m, margin)
            if away is not None:
                moves.append((_Motion(away, "hop"), horizontal_m(here, away)))
        for move, metres in moves:
            if order.gate.check(self.vehicle_id, move.target):
                continue  # over the ceiling, in a roof's keep-out, out of the fence
            try:
                await self._move(order, move, clear="all")
            except _NotClear:
                continue
            logger.info("%s gave way to %s: %s %.0f m", self.vehicle_id, other, move.what,
                        metres, extra=self._extra)  # fmt: skip
            await self._let_pass(order, other)
            return True
        self.blocker = other
        return False

    async def _let_pass(self, order: FlightOrder, other: str) -> None:
        """Hold where it gave way until ``other`` no longer waits for this vehicle (it has
        reserved its way on), at most the airspace patience. Routed again at once, the one
        that gave way climbed straight back into the other's way before it moved (real SITL,
        PX4 and ArduCopter: descent, climb, descent ... until both orders failed)."""
        self.blocker = None
        end = time.monotonic() + self._airspace_patience_s()
        while self.dispatcher.waiting_for(other) == self.vehicle_id:
            if time.monotonic() >= end:
                return
            # past ``end`` + 1 s _poll would fail the order; the loop returns first
            await self._poll(order, "goto", end + 1.0, "", "AirspaceBusy")

    async def _wait_clear(
        self, order: FlightOrder, a: GeoPosition, b: GeoPosition, command: str
    ) -> None:
        patience = self._airspace_patience_s()
        end = time.monotonic() + patience
        while (why := self._clear(order, a, b)) is not None:
            self._note_wait(order, command, why)
            await self._poll(
                order,
                command,
                end,
                f"airspace not clear for {patience:.0f} s: {why}",
                "AirspaceBusy",
            )

    def _airspace_patience_s(self) -> float:
        """How long to wait for clear airspace: ``airspace_wait_s`` plus the time the
        slowest vehicle of the fleet takes to fly the longest reservation (whose holder may
        be what blocks the way; at 5 m/s a 1 km leg holds its airspace for 200 s)."""
        d = self.dispatcher
        cruise = min(
            (d.fleet.performance(v).cruise_m_s for v in d.fleet.vehicle_ids), default=math.inf
        )
        longest = d.airspace.longest_m()
        return d.config.airspace_wait_s + (longest / cruise if math.isfinite(cruise) else 0.0)

    def _note_wait(self, order: FlightOrder, command: str, why: str | None) -> None:
        """Log a wait for airspace once per motion, and mark a first command that waited."""
        key = (id(order), command)
        if self._waiting == key:
            return
        self._waiting = key
        logger.info(
            "%s waits for airspace (%s%s): %s",
            self.vehicle_id,
            command,
            "" if order.first.done() else ", first",
            why,
            extra=self._extra,
        )
        if order.record is not None and not order.first.done():
            order.record.waited.add(self.vehicle_id)

    async def _take_off(self, order: FlightOrder, telemetry: Telemetry) -> None:
        d = self.dispatcher
        cfg = d.config
        here = telemetry.position
        home = telemetry.home or here
        if here is None or home is None:
            raise _OrderFailed(
                CommandResultPublic(
                    vehicle=self.vehicle_id,
                    command="takeoff",
                    ok=False,
                    error="no position yet: cannot take off",
                    error_type="NoPosition",
                )
            )
        top = GeoPosition(here.lat, here.lon, order.layer_amsl_m)
        await self._wait_clear(order, here, top, "takeoff")
        d.airspace.reserve(self.vehicle_id, d.airspace.xyz(here), d.airspace.xyz(top), "takeoff")
        alt_rel = order.layer_amsl_m - home.alt_amsl_m
        for attempt in range(1, cfg.launch_attempts + 1):
            outcome = None
            if not self._telemetry().armed:
                outcome = await d.command(order, "arm", {}, lambda f: f.arm(self.vehicle_id))
            if outcome is None or outcome.ok:
                outcome = await d.command(
                    order,
                    "takeoff",
                    {"alt_rel_m": alt_rel},
                    lambda f: f.takeoff(alt_rel, self.vehicle_id),
                    gate=order.gate,
                )
            if outcome.ok:
                break
            # the vehicle said no (not ready yet): again, a few seconds on; the gate, a lost
            # link or manual control: no
            if outcome.error_type != "CommandError" or attempt == cfg.launch_attempts:
                raise _OrderFailed(CommandResultPublic.from_outcome(outcome))
            retry = time.monotonic() + cfg.launch_retry_s
            while time.monotonic() < retry:
                await self._poll(order, outcome.command, math.inf, "", "")
        assert outcome is not None
        result = CommandResultPublic.from_outcome(outcome)
        if not order.first.done():
            order.first.set_result(result)

        def up(t: Telemetry) -> bool:
            return (
                t.in_air
                and t.position is not None
                and t.position.alt_amsl_m >= order.layer_amsl_m - cfg.arrive_alt_tolerance_m
            )

        perf = d.fleet.performance(self.vehicle_id)
        climb = order.layer_amsl_m - here.alt_amsl_m
        expected = float(travel_time_s(max(climb, 0.0), perf.takeoff_m_s, perf.accel_z_m_s2))
        await self._wait_for(
            order, up, "takeoff", f"reach {alt_rel:.0f} m after takeoff", top, expected
        )
        d.airspace.reserve(self.vehicle_id, d.airspace.xyz(top), d.airspace.xyz(top), "position")

    async def _move(
        self, order: FlightOrder, motion: _Motion, *, clear: Literal["all", "start"] | None = None
    ) -> None:
        """Fly one motion: at once as far as the airspace is clear, the rest as it clears.

        ``clear="all"`` (a hop): unless the whole motion is clear at once, raise
        :class:`_NotClear` (the caller goes by the layer instead). ``clear="start"``: unless
        at least a step of it can be commanded at once, raise :class:`_NotClear`.
        """
        d = self.dispatcher
        cfg = d.config
        commanded: GeoPosition | None = None
        patience = self._airspace_patience_s()
        end = time.monotonic() + patience
        while True:
            here, off_level = self._here_off_level(motion)
            if commanded is None and self._drifted_off(order, motion, here):
                raise _OffRoute
            # the segment starts at the motion's altitude, the vehicle within the tolerance of
            # it: the separation holds from where it really is (ArduCopter SITL began a leg
            # 0.6 m under its layer and passed 9.7 m over a guard a layer below)
            margin = motion.margin_m + off_level
            goal, why = self._clear_goal(order, here, motion.target, margin)
            refused = False
            if motion.corner is not None and commanded is None and goal is not motion.target:
                # the cut corner is not clear with its margin: finish the corner instead (the
                # vehicle is still flying to it) and fly this leg plainly from there
                await self._reach_corner(order, motion.corner)
                motion.margin_m, motion.corner = 0.0, None
                continue
            worth = goal is not None and self._worth_commanding(here, goal, commanded, motion)
            if clear == "all" and goal is not motion.target:
                raise _NotClear
            if clear == "start" and commanded is None and not worth:
                raise _NotClear
            if worth:
                assert goal is not None
                flying = d.airspace.reservation(self.vehicle_id)
                d.airspace.reserve(
                    self.vehicle_id, d.airspace.xyz(here), d.airspace.xyz(goal), motion.what, margin
                )
                outcome = await self._goto(order, motion, goal)
                if outcome.ok:
                    commanded = goal
                    if goal is motion.target:
                        self.refused_for = None
                    end = time.monotonic() + patience
                    if not order.first.done():
                        order.first.set_result(CommandResultPublic.from_outcome(outcome))
                        if goal is not motion.target and order.record is not None:
                            order.record.partial.add(self.vehicle_id)
                    if goal is motion.target:
                        start = here
                        break
                else:
                    # the goto did not go out: the vehicle flies what it flew before
                    d.airspace.restore(self.vehicle_id, flying)
                    separation = outcome.error_type == SafetyViolation.__name__ and (
                        f"({SafetyRule.SEPARATION})" in (outcome.error or "")
                    )
                    if separation and (clear == "all" or (clear == "start" and commanded is None)):
                        raise _NotClear
                    if not separation:
                        raise _OrderFailed(CommandResultPublic.from_outcome(outcome))
                    # the gate keeps that spot for another vehicle's target: retry -- and if
                    # that vehicle waits for this one's airspace, one of the two gives way
                    why, refused = outcome.error, True
                    self.blocker = self.refused_for = outcome.other_vehicle
            if goal is not motion.target or refused:
                self._note_wait(order, f"goto {motion.what}", why)
                if clear is None and await self._give_way(order, here):
                    raise _OffRoute  # route again from above the other's way
            await self._poll(
                order,
                "goto",
                end,
                f"airspace not clear for {patience:.0f} s: {why}",
                "AirspaceBusy",
            )

        # a corner flown without stopping: done at its lookahead, where the next goto goes
        near = max(cfg.arrive_tolerance_m, motion.lookahead_m)

        def arrived(t: Telemetry) -> bool:
            p = t.position
            return (
                p is not None
                and horizontal_m(p, motion.target) <= near
                and abs(p.alt_amsl_m - motion.target.alt_amsl_m) <= cfg.arrive_alt_tolerance_m
            )

        await self._wait_for(
            order,
            arrived,
            "goto",
            f"reach its {motion.what} target",
            motion.target,
            self._flight_time_s(start, motion.target),
        )
        point = d.airspace.xyz(motion.target)
        if motion.lookahead_m > 0.0:
            # still on its way to the corner until the next goto turns it: keep the rest
            d.airspace.reserve(
                self.vehicle_id, d.airspace.xyz(self._here(motion)), point, motion.what
            )
        else:
            d.airspace.reserve(self.vehicle_id, point, point, "position")

    def _drifted_off(self, order: FlightOrder, motion: _Motion, here: GeoPosition) -> bool:
        """Whether the first level motion, clear of the footprints from where it was routed,
        would cut one from ``here`` (the vehicle flew on with its previous goto meanwhile).
        A motion routed where no clear way was known is flown as routed (no re-route loop)."""
        start = motion.routed_from
        if start is None or horizontal_m(start, here) <= self.dispatcher.config.arrive_tolerance_m:
            return False
        footprints = order.footprints
        return footprints.leg_is_clear(start, motion.target) and not footprints.leg_is_clear(
            here, motion.target
        )

    async def _reach_corner(self, order: FlightOrder, corner: GeoPosition) -> None:
        """Wait for the vehicle to arrive at the corner its last goto sent it to."""
        cfg = self.dispatcher.config

        def there(t: Telemetry) -> bool:
            p = t.position
            return p is not None and horizontal_m(p, corner) <= cfg.arrive_tolerance_m

        here = self._telemetry().position or corner
        await self._wait_for(
            order, there, "goto", "reach a corner", corner, self._flight_time_s(here, corner)
        )
        point = self.dispatcher.airspace.xyz(corner)
        self.dispatcher.airspace.reserve(self.vehicle_id, point, point, "position")

    def _here(self, motion: _Motion) -> GeoPosition:
        """Where the vehicle is, snapped to the motion's altitude on a level move (the segment
        at the altitude it holds within tolerance)."""
        return self._here_off_level(motion)[0]

    def _here_off_level(self, motion: _Motion) -> tuple[GeoPosition, float]:
        """:meth:`_here`, and how far the vehicle really is from that altitude (0 when it was
        not snapped)."""
        actual = self._telemetry().position or motion.target
        off = abs(actual.alt_amsl_m - motion.target.alt_amsl_m)
        if off <= self.dispatcher.config.arrive_alt_tolerance_m:
            return GeoPosition(actual.lat, actual.lon, motion.target.alt_amsl_m), off
        return actual, 0.0

    def _clear_goal(
        self, order: FlightOrder, here: GeoPosition, target: GeoPosition, margin_m: float = 0.0
    ) -> tuple[GeoPosition | None, str | None]:
        """``(target, None)`` when ``here -> target`` is clear; else the farthest point of it
        clear by the stop margin too (:attr:`DispatchConfig.stop_margin_m`; ``None`` if none)
        and why the rest is not clear."""
        d = self.dispatcher
        why = self._clear(order, here, target, margin_m)
        f = 1.0
        if why is not None:
            f = d.airspace.clear_fraction(
                self.vehicle_id,
                d.airspace.xyz(here),
                d.airspace.xyz(target),
                order.min_separation_m + margin_m + d.config.stop_margin_m,
                d.live_positions(exclude=self.vehicle_id),
            )
        if not f:
            return None, why
        # the gate keeps every other vehicle's target: back off along the segment to the
        # farthest point it accepts (a goto it refuses would only be retried)
        length = distance3_m(here, target)
        step = d.config.min_step_m / max(length, 1e-9)
        claims = d.fleet.current_targets()

        def refused(goal: GeoPosition) -> SafetyViolation | None:
            return order.gate.check_batch(
                {self.vehicle_id: GotoTarget(goal, order.yaw_deg)}, current_targets=claims
            ).get(self.vehicle_id)

        backed_off = False
        while f > 0.0:
            goal = target if f >= 1.0 else along(here, target, f)
            refusal = refused(goal)
            if refusal is None and backed_off:
                # the gate stopped it at the separation from another target: the stop margin
                # too, as for the airspace above
                f -= d.config.stop_margin_m / max(length, 1e-9)
                if f <= 0.0:
                    return None, why
                short = along(here, target, f)
                return (short, why) if refused(short) is None else (goal, why)
            if refusal is None:
                return goal, why
            if refusal.rule != SafetyRule.SEPARATION and goal is target:
                return goal, why  # the target itself: the goto says so and the order fails
            # a part of the motion the gate refuses (another vehicle's target, or a keep-out
            # the segment crosses): never sent, back off to a point it accepts
            why = str(refusal)
            if refusal.other is not None:
                self.refused_for = refusal.other
                self.blocker = self.blocker or refusal.other
            backed_off = True
            f -= step
        return None, why

    def _worth_commanding(
        self,
        here: GeoPosition,
        goal: GeoPosition,
        commanded: GeoPosition | None,
        motion: _Motion,
    ) -> bool:
        """Send ``goal``? The whole motion always; a clear part only when it takes the vehicle
        :attr:`DispatchConfig.min_step_m` on, and, while it flies to a clear part already
        sent, not before it is about to stop there (no goto at every poll)."""
        if goal is motion.target:
            return True
        step = self.dispatcher.config.min_step_m
        if distance3_m(here, goal) < step:
            return False
        if commanded is None:
            return True
        return distance3_m(here, commanded) <= 2.0 * step and distance3_m(commanded, goal) >= step

    async def _goto(self, order: FlightOrder, motion: _Motion, goal: GeoPosition) -> CommandOutcome:
        final = motion.final and goal is motion.target
        yaw = self.camera.goto_yaw(order.mission_id, order.yaw_deg, final=final)
        target = GotoTarget(goal, yaw)
        outcome = await self.dispatcher.command(
            order,
            "goto",
            {
                "lat": goal.lat,
                "lon": goal.lon,
                "alt_amsl_m": goal.alt_amsl_m,
                "yaw_deg": yaw,
                "motion": motion.what,
                "final": final,
                "partial": goal is not motion.target,
            },
            lambda f: f.goto(self.vehicle_id, target),
            gate=order.gate,
        )
        if outcome.ok:
            self.camera.went(order, yaw)
        return outcome

    def _flight_time_s(self, a: GeoPosition, b: GeoPosition) -> float:
        """How long the vehicle takes from ``a`` to ``b`` at its own speeds."""
        return flight_time_s(self.dispatcher.fleet.performance(self.vehicle_id), a, b)

    async def _wait_for(
        self,
        order: FlightOrder,
        done: Callable[[Telemetry], bool],
        command: str,
        what: str,
        target: GeoPosition,
        expected_s: float,
    ) -> None:
        """Wait until ``done``: due after ``expected_s`` (scaled, with a margin); past that
        only a vehicle that stopped coming closer to ``target`` fails."""
        cfg = self.dispatcher.config
        start = time.monotonic()
        due = start + cfg.deadline_factor * expected_s + cfg.deadline_margin_s
        best, progressed = math.inf, start
        while not done(t := self._telemetry()):
            now = time.monotonic()
            if t.position is not None:
                left = distance3_m(t.position, target)
                if left <= best - cfg.progress_m:
                    best, progressed = left, now
            end = max(due, progressed + cfg.stall_s)
            await self._poll(
                order,
                command,
                end,
                f"did not {what}: {best:.0f} m to go and no closer for {cfg.stall_s:.0f} s, "
                f"{now - start:.0f} s after the goto (flight time {expected_s:.0f} s)",
                "CommandTimeout",
            )

    async def _poll(
        self, order: FlightOrder, command: str, end: float, error: str, error_type: str
    ) -> None:
        """One step of a wait: stop if pre-empted or lost, fail past ``end``, else re-aim the
        camera if due (:meth:`TransitCamera.look`) and sleep (a new order or a stop wakes it
        at once)."""
        self._check_interrupt()
        self._check_lost(order, command)
        if time.monotonic() >= end:
            raise _OrderFailed(
                CommandResultPublic(
                    vehicle=self.vehicle_id,
                    command=command,
                    ok=False,
                    error=error,
                    error_type=error_type,
                )
            )
        self.camera.look(order, order.mission_id, partial(self._turn, order))
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._wake.wait(), self.dispatcher.config.poll_s)


def route_from(order: FlightOrder, here: GeoPosition, tolerance_m: float) -> list[GeoPosition]:
    """The waypoints of ``order`` a vehicle at ``here`` flies to, the guard last.

    The planner started the path where the vehicle was when it planned; from anywhere else
    the vehicle goes straight to the second waypoint unless that leg would cut a footprint,
    then back onto the path at its start (which lies on the leg it was flying).
    """
    path = order.path
    rest = path[1:] if len(path) > 1 else [path[0]]
    if horizontal_m(here, path[0]) > tolerance_m and not order.footprints.leg_is_clear(
        here, rest[0]
    ):
        rest = [path[0], *rest]
    return rest


def _vertical(here: GeoPosition, alt_amsl_m: float) -> _Motion:
    """The climb or descent from ``here`` straight up or down to ``alt_amsl_m``."""
    what = "climb" if alt_amsl_m > here.alt_amsl_m else "descent"
    return _Motion(GeoPosition(here.lat, here.lon, alt_amsl_m), what)
