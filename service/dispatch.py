"""Fly a plan: per vehicle, take off if needed, then its planner path one goto at a time.

What a dispatch does
--------------------
For every guard of the plan, the vehicle's :class:`Pilot` receives a :class:`FlightOrder`: its
planner path (waypoints around the footprints, the guard last), the camera yaw and two
altitudes, the **guard altitude** (ground + camera altitude) and the vehicle's **transit
layer**. The pilot then

1. arms and takes off, if the vehicle is on the ground, straight up to its transit layer;
2. flies the path: one goto per waypoint, the next only once telemetry shows the vehicle within
   ``arrive_tolerance_m`` of the last, so no leg cuts a corner of a footprint (the planner's
   legs keep the clearance from every footprint, whatever its height);
3. descends at the guard to the guard altitude; this last goto carries the camera yaw (every
   goto of the order carries it, so the camera already faces the right way on arrival).

Every goto and takeoff passes the fleet's safety gate, configured per mission
(:func:`mission_gate`): geofence = the mission's geofence, keep-outs = the building
footprints, altitude band ``[min_alt_m, max_alt_m]`` above the mission's ground, minimum
separation = the mission's. Every command is written to the store's command log before it is
sent and completed with its result. A dispatch answers with a result per vehicle: the outcome
of the first command of its order (its takeoff or first goto), failures included as values;
what happens later (arrival, a refusal on the way, a lost link) is a ``dispatch_vehicle``
event and a command-log entry. A vehicle whose order fails holds where it is.

Deconfliction: transit layers and airspace reservations
-------------------------------------------------------
Three rules together keep every pair of vehicles at least ``min_separation_m`` apart while they
move (3-D distance), and the test ``tests/service/test_dispatch.py`` checks it on telemetry:

* **Transit layers, chosen per dispatch** (:func:`planner.layers.plan_layers`). The mission has
  layers ``guard altitude + k * spacing``, ``k = 1 .. L``, ``spacing = max(min_separation_m,
  1 m)``, ``L`` as many as fit under ``max_alt_m`` (:class:`Layers`). The lowest is one spacing
  *above* the guard altitude, so a transiting vehicle never meets one holding at its guard.
  For each plan the dispatcher gives every vehicle that must transit a layer from where it is
  now: a vehicle whose track passes over another's climb or descent point flies above it
  (except over the descent of one already high up on a layer: it passes below and the two
  take turns there, rather than climb through every layer below that one); two vehicles one
  of whose tracks passes the other's start or end fly on different layers; the rest share
  the lowest layers (short climbs). Tracks that merely cross share a layer: the reservations
  below make the two take turns at the crossing, a wait of a fraction of a second where one
  more layer would cost a climb and a descent of one spacing each (vertical speed is a
  fraction of horizontal speed). A vehicle in the air above the guard altitude keeps the
  layer nearest to it (a long vertical move mid-air would cross the others' legs); of two
  such on one layer whose tracks are entangled, one moves to the nearest layer that fits, as
  does one whose track passes another's climb when no layer is left for the climber under
  it. Why not lower than one
  spacing: the planner's paths only avoid footprints at the guard altitude or above. Why one
  spacing and not more: the drones of one mission fly the same area, so their barometric
  altitudes err alike and the relative vertical error is ~1 m.
* **Direct hops.** A vehicle holding at the guard altitude whose path keeps the separation
  from every other vehicle's start, end and hop flies it at the guard altitude (no climb and
  descent): the common move between two parade steps. The path avoids the footprints at the
  guard altitude already. If the hop's first leg is not clear when it starts (airspace or the
  gate), the vehicle goes by a layer at once; a later leg waits for its airspace.
* **Airspace reservations** (:class:`Airspace`). Every motion -- a climb, a leg, a descent,
  a hop, the takeoff -- is a 3-D segment; a pilot reserves the part of it that is at least
  ``min_separation_m`` from every other vehicle's reservation (the rest of the segment it is
  flying, ahead of it, or the point it holds at) and from every other airborne vehicle's live
  position, and sends the goto there at once. When the whole motion is clear it goes to its
  end; when only a part is, it flies that part (the goto's log payload says ``partial``) and
  extends it as the airspace ahead clears; when not even a step is, it holds and retries
  (``airspace_wait_s``). So vertical moves, which cross other layers, happen only where no
  leg passes, and two vehicles sharing a layer take turns. A vehicle on the ground reserves
  nothing (homes are the fleet's layout).

The guarantee is on the nominal trajectories (straight segments between the positions the
vehicles hold within ``arrive_tolerance_m`` / ``arrive_alt_tolerance_m``): choose
``min_separation_m`` with the vehicles' position-hold and tracking errors in it. Vehicles the
service does not fly (other software, a lost link) are avoided at their last known position.
A vehicle's first goto is usually sent at once (the clear part of its first motion); one that
cannot move even a step answers ``Pending`` and its outcome follows as an event.

The safety gate adds its own, horizontal, rule on the targets (no goto within the minimum
separation of another vehicle's target); a goto it refuses for separation is retried until
``airspace_wait_s`` (the other vehicle's target moves on), any other refusal fails at once.

A newer plan for a vehicle pre-empts its order at once: the pilot re-plans its motions from
its live position (the planner started the new path where the vehicle was when it planned:
the live position :class:`service.fleet_link.FleetDirectory` reports). If the straight leg
from where the vehicle
is to the new path's second waypoint would cut a footprint (grown by half the clearance), the
pilot first flies back to the new path's start, which lies on the leg it was flying.

A vehicle re-planned in the middle of a climb or descent (its reservation is that vertical
segment) counts, for the layers, as where that move ends: on the layer it climbs or descends
to, or at the guard altitude, from where it may hop. Its pilot ends that move first -- the
rest of it is airspace the vehicle holds already, so the goto goes at once -- when it hops
from the guard altitude it descends to, or when its first motion cannot start at once (a climb
or leg through the others' legs would otherwise leave it waiting between two layers). A goto
that does not go out (the gate refused it) puts the vehicle's previous reservation back: it
still flies its previous goto.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import LineString, Polygon

from fleet.altitude import distance_m, local_frame
from fleet.errors import SafetyViolation
from fleet.manager import Fleet
from fleet.safety import KeepOut, SafetyConfig, SafetyGate, SafetyRule
from fleet.types import CommandOutcome, GeoPosition, GotoTarget, HealthState, Telemetry
from planner.layers import plan_layers
from service.events import EventBus, EventKind
from service.metrics import Metrics
from service.schemas import (
    CommandResultPublic,
    DispatchPublic,
    GuardFeature,
    MissionPublic,
    PlanPublic,
)
from service.store import Store

__all__ = [
    "Airspace",
    "DispatchConfig",
    "DispatchRecord",
    "Dispatcher",
    "FlightOrder",
    "Layers",
    "Pilot",
    "mission_gate",
    "mission_layers",
]

logger = logging.getLogger(__name__)

XYZ = tuple[float, float, float]

#: Seconds one snapshot of the vehicles' live positions serves the airspace checks.
LIVE_CACHE_S = 0.02
#: Bisection steps finding the clear part of a segment (1/1024 of it: a few cm).
PREFIX_BISECTIONS = 10
#: Rounding slack of the airspace check: two layers exactly one separation apart are clear.
SEPARATION_EPS_M = 1e-3


@dataclass(frozen=True)
class DispatchConfig:
    """Tolerances, deadlines and limits of dispatching.

    Parameters
    ----------
    arrive_tolerance_m, arrive_alt_tolerance_m
        A waypoint is reached within this horizontal / vertical distance.
    leg_timeout_s
        Longest wait for one waypoint to be reached.
    airspace_wait_s
        Longest wait for a clear segment or a goto the gate refuses for separation.
    first_command_wait_s
        How long a dispatch answer waits for a vehicle's first command before answering
        ``Pending`` for it (its outcome follows as an event).
    poll_s
        Telemetry polling period of the pilots.
    min_alt_m, max_alt_m
        The gate's altitude band above the mission's ground; transit layers stay below the top.
    fence_margin_m
        Without a mission geofence, the gate's fence is the bounding box of the buildings, the
        plan and the vehicles, grown by this.
    """

    arrive_tolerance_m: float = 2.0
    arrive_alt_tolerance_m: float = 1.5
    leg_timeout_s: float = 120.0
    airspace_wait_s: float = 30.0
    first_command_wait_s: float = 10.0
    poll_s: float = 0.05
    min_alt_m: float = 5.0
    max_alt_m: float = 150.0
    fence_margin_m: float = 200.0

    def __post_init__(self) -> None:
        for name in (
            "arrive_tolerance_m",
            "arrive_alt_tolerance_m",
            "leg_timeout_s",
            "airspace_wait_s",
            "first_command_wait_s",
            "poll_s",
            "fence_margin_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value}")
        if not self.min_alt_m < self.max_alt_m:
            raise ValueError("min_alt_m must be below max_alt_m")

    @property
    def min_step_m(self) -> float:
        """The shortest part of a move worth a goto of its own, and the step by which a goal
        the gate refuses is backed off (the arrival tolerance, at least 1 m)."""
        return max(self.arrive_tolerance_m, 1.0)


# -- geometry -------------------------------------------------------------------------------


def _closest_segment_distance(p1: XYZ, q1: XYZ, p2: XYZ, q2: XYZ) -> float:
    """Least 3-D distance between segments ``p1 q1`` and ``p2 q2`` (points allowed)."""
    d1 = [q1[i] - p1[i] for i in range(3)]
    d2 = [q2[i] - p2[i] for i in range(3)]
    r = [p1[i] - p2[i] for i in range(3)]
    a = sum(v * v for v in d1)
    e = sum(v * v for v in d2)
    f = sum(d2[i] * r[i] for i in range(3))
    eps = 1e-12
    if a <= eps and e <= eps:
        s = t = 0.0
    elif a <= eps:
        s, t = 0.0, min(1.0, max(0.0, f / e))
    else:
        c = sum(d1[i] * r[i] for i in range(3))
        if e <= eps:
            s, t = min(1.0, max(0.0, -c / a)), 0.0
        else:
            b = sum(d1[i] * d2[i] for i in range(3))
            denom = a * e - b * b
            s = min(1.0, max(0.0, (b * f - c * e) / denom)) if denom > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = min(1.0, max(0.0, -c / a)), 0.0
            elif t > 1.0:
                s, t = min(1.0, max(0.0, (b - c) / a)), 1.0
    c1 = [p1[i] + d1[i] * s for i in range(3)]
    c2 = [p2[i] + d2[i] * t for i in range(3)]
    return math.dist(c1, c2)


def _approach(start: XYZ, end: XYZ, p: XYZ, q: XYZ, min_separation_m: float) -> float | None:
    """How close segment ``start -> end`` comes to segment ``p q`` if that breaks the
    separation, else ``None``. Closer than the separation already at ``start`` is allowed when
    the segment gets no closer (the distance along it is convex: least at ``start``)."""
    dist = _closest_segment_distance(start, end, p, q)
    if dist >= min_separation_m - SEPARATION_EPS_M:
        return None
    if dist >= _closest_segment_distance(start, start, p, q) - SEPARATION_EPS_M:
        return None
    return dist


def _remaining_start(res: Reservation, position: XYZ | None) -> XYZ:
    """Where the rest of ``res`` starts for a vehicle at ``position``: the point of the
    segment nearest to it (the segment's start without a position)."""
    if position is None or res.start == res.end:
        return res.start
    d = [res.end[i] - res.start[i] for i in range(3)]
    length2 = sum(v * v for v in d)
    s = sum((position[i] - res.start[i]) * d[i] for i in range(3)) / length2
    s = min(1.0, max(0.0, s))
    return (res.start[0] + d[0] * s, res.start[1] + d[1] * s, res.start[2] + d[2] * s)


@dataclass(frozen=True)
class Reservation:
    """The airspace one vehicle may occupy: segment ``start -> end`` (equal: a point)."""

    vehicle_id: str
    start: XYZ
    end: XYZ
    what: str


class Airspace:
    """Reservations of the vehicles, in one local frame (metres east, north, AMSL)."""

    def __init__(self) -> None:
        self._reservations: dict[str, Reservation] = {}
        self._frame_origin: tuple[float, float] | None = None

    def xyz(self, position: GeoPosition) -> XYZ:
        if self._frame_origin is None:
            self._frame_origin = (position.lat, position.lon)
        east, north = local_frame(*self._frame_origin).to_local(position.lat, position.lon)
        return (east, north, position.alt_amsl_m)

    def reservation(self, vehicle_id: str) -> Reservation | None:
        return self._reservations.get(vehicle_id)

    def reserve(self, vehicle_id: str, start: XYZ, end: XYZ, what: str) -> None:
        self._reservations[vehicle_id] = Reservation(vehicle_id, start, end, what)

    def release(self, vehicle_id: str) -> None:
        self._reservations.pop(vehicle_id, None)

    def restore(self, vehicle_id: str, reservation: Reservation | None) -> None:
        """Put back what :meth:`reservation` answered before a goto that did not go out."""
        if reservation is None:
            self.release(vehicle_id)
        else:
            self._reservations[vehicle_id] = reservation

    def conflict(
        self,
        vehicle_id: str,
        start: XYZ,
        end: XYZ,
        min_separation_m: float,
        live: dict[str, XYZ],
    ) -> str | None:
        """Why segment ``start -> end`` of ``vehicle_id`` is not clear, or ``None``.

        ``live`` holds the positions of the other airborne vehicles; a vehicle with a
        reservation is checked against both its reservation and its live position. Of a
        reservation being flown only what lies ahead of the vehicle counts: it flies towards
        the segment's end and does not come back, so the airspace behind it is free again.

        A vehicle that is already closer than the separation to another (two targets exactly
        one separation apart, held within the position tolerance) may still move if the move
        takes it no closer: otherwise each would wait for the other to leave, for ever.
        """
        for other, res in self._reservations.items():
            if other == vehicle_id:
                continue
            ahead = _remaining_start(res, live.get(other))
            dist = _approach(start, end, ahead, res.end, min_separation_m)
            if dist is not None:
                return f"{dist:.1f} m from {other}'s {res.what}"
        for other, pos in live.items():
            if other == vehicle_id:
                continue
            dist = _approach(start, end, pos, pos, min_separation_m)
            if dist is not None:
                return f"{dist:.1f} m from {other}'s position"
        return None

    def clear_fraction(
        self,
        vehicle_id: str,
        start: XYZ,
        end: XYZ,
        min_separation_m: float,
        live: dict[str, XYZ],
    ) -> float:
        """The largest ``f`` in [0, 1] (to ``2**-PREFIX_BISECTIONS``) for which the segment
        from ``start`` a fraction ``f`` towards ``end`` is clear (:meth:`conflict`; 0: not
        even a step). A longer part is never clearer than a shorter one (the distance from a
        point moving on a line to a segment is convex), so a bisection finds it."""
        if self.conflict(vehicle_id, start, end, min_separation_m, live) is None:
            return 1.0
        lo, hi = 0.0, 1.0
        for _ in range(PREFIX_BISECTIONS):
            mid = (lo + hi) / 2.0
            point = (
                start[0] + (end[0] - start[0]) * mid,
                start[1] + (end[1] - start[1]) * mid,
                start[2] + (end[2] - start[2]) * mid,
            )
            if self.conflict(vehicle_id, start, point, min_separation_m, live) is None:
                lo = mid
            else:
                hi = mid
        return lo


@dataclass(frozen=True)
class Layers:
    """The altitudes of a mission's flights, AMSL: the guard altitude (ground + camera
    altitude) and ``count`` transit layers ``spacing`` apart above it, the lowest one spacing
    above the guard altitude and the highest under the ceiling."""

    guard_amsl_m: float
    spacing_m: float
    count: int

    def nearest(self, alt_amsl_m: float) -> int | None:
        """The layer nearest to ``alt_amsl_m`` (``None`` without layers)."""
        if self.count < 1:
            return None
        k = round((alt_amsl_m - self.guard_amsl_m) / self.spacing_m)
        return int(min(max(k, 1), self.count))

    def altitude(self, layer: int) -> float:
        """AMSL of layer ``layer`` (1 = the lowest; 0 or no room: the guard altitude)."""
        if self.count < 1:
            return self.guard_amsl_m
        return self.guard_amsl_m + min(max(layer, 0), self.count) * self.spacing_m


def mission_layers(mission: MissionPublic, config: DispatchConfig) -> Layers:
    """The layers of ``mission`` (module docstring)."""
    ground = mission.origin.ground_alt_amsl_m
    guard = ground + mission.camera.altitude_m
    spacing = max(mission.min_separation_m, 1.0)
    room = ground + config.max_alt_m - guard
    return Layers(guard, spacing, max(math.floor(room / spacing + 1e-9), 0))


def mission_gate(
    mission: MissionPublic,
    config: DispatchConfig,
    extra_points: Sequence[GeoPosition] = (),
) -> SafetyGate:
    """The safety gate of a mission (module docstring); ``extra_points`` (plan, vehicles)
    widen the default fence when the mission has no geofence."""
    keep_outs = tuple(
        KeepOut(f"building {i}", tuple((p[1], p[0]) for p in feature.geometry.coordinates[0]))
        for i, feature in enumerate(mission.buildings.features)
    )
    if mission.geofence is not None:
        fence = tuple((p[1], p[0]) for p in mission.geofence.coordinates[0])
    else:
        frame = local_frame(mission.origin.lat, mission.origin.lon)
        xs: list[float] = [0.0]
        ys: list[float] = [0.0]
        for keep_out in keep_outs:
            for lat, lon in keep_out.polygon:
                east, north = frame.to_local(lat, lon)
                xs.append(east)
                ys.append(north)
        for point in extra_points:
            east, north = frame.to_local(point.lat, point.lon)
            xs.append(east)
            ys.append(north)
        m = config.fence_margin_m
        corners = [
            (min(xs) - m, min(ys) - m),
            (max(xs) + m, min(ys) - m),
            (max(xs) + m, max(ys) + m),
            (min(xs) - m, max(ys) + m),
        ]
        fence = tuple(frame.to_geo(e, n) for e, n in corners)
    return SafetyGate(
        SafetyConfig(
            geofence=fence,
            ground_amsl_m=mission.origin.ground_alt_amsl_m,
            min_alt_m=config.min_alt_m,
            max_alt_m=config.max_alt_m,
            min_separation_m=mission.min_separation_m,
            keep_outs=keep_outs,
            # transit layers are min_separation_m apart and every move is reserved in 3-D
            # (Airspace), so a target on another layer is not a conflict
            vertical_separation_m=mission.min_separation_m if mission.min_separation_m else None,
        )
    )


class _Footprints:
    """The mission's footprints grown by half the clearance, to test a shortcut leg."""

    def __init__(self, mission: MissionPublic) -> None:
        self._frame = local_frame(mission.origin.lat, mission.origin.lon)
        polygons = [
            Polygon([self._frame.to_local(p[1], p[0]) for p in f.geometry.coordinates[0]])
            for f in mission.buildings.features
        ]
        grown = shapely.union_all(polygons).buffer(mission.clearance_m / 2.0) if polygons else None
        if grown is not None:
            shapely.prepare(grown)
        self._grown = grown

    def leg_is_clear(self, a: GeoPosition, b: GeoPosition) -> bool:
        if self._grown is None:
            return True
        line = LineString([self._frame.to_local(a.lat, a.lon), self._frame.to_local(b.lat, b.lon)])
        return not bool(self._grown.intersects(line))


# -- orders and pilots ----------------------------------------------------------------------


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
    footprints: _Footprints
    first: asyncio.Future[CommandResultPublic] = field(repr=False)
    record: DispatchRecord | None = field(default=None, repr=False)
    #: the dispatch planned a direct hop at the guard altitude (:func:`planner.layers.plan_layers`)
    hop: bool = False

    @property
    def guard(self) -> GeoPosition:
        return self.path[-1]


class _Preempted(Exception):
    """A newer order arrived."""


class _NotClear(Exception):
    """A motion that had to be clear at once is not (airspace or the gate's separation)."""


class _OrderFailed(Exception):
    def __init__(self, result: CommandResultPublic) -> None:
        super().__init__(result.error)
        self.result = result


@dataclass
class _Motion:
    target: GeoPosition
    what: str  # "climb", "leg", "descent", "hop"
    final: bool = False


class Pilot:
    """One vehicle's flight of its latest order (a task per vehicle)."""

    def __init__(self, dispatcher: Dispatcher, vehicle_id: str) -> None:
        self.dispatcher = dispatcher
        self.vehicle_id = vehicle_id
        self._next: FlightOrder | None = None
        self._wake = asyncio.Event()
        self.order: FlightOrder | None = None
        self.state = "idle"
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
            try:
                self.state = "flying"
                await self._fly(order)
                self.state = "arrived"
                self.dispatcher._publish_vehicle(order, "arrived", None)
            except _Preempted:
                if not order.first.done():
                    order.first.set_result(self._pending_result("superseded before moving"))
                continue
            except _OrderFailed as exc:
                self.state = "failed"
                if not order.first.done():
                    order.first.set_result(exc.result)
                self.dispatcher._publish_vehicle(order, "failed", exc.result)
                await self.dispatcher._hold_after_failure(order, exc.result)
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
                if not order.first.done():
                    order.first.set_result(result)
                self.dispatcher._publish_vehicle(order, "failed", result)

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
        settle = self._settle(telemetry.position)
        if settle is not None and motions[0].what != "hop":
            motions = await self._start_or_settle(order, motions, settle)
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
        for motion in motions:
            await self._move(order, motion)

    def _settle(self, here: GeoPosition) -> _Motion | None:
        """The rest of the climb or descent the vehicle is in the middle of (its airspace is
        reserved already), or ``None``."""
        end = self.dispatcher.vertical_destination(self.vehicle_id, here)
        return None if end is None else _vertical(here, end)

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
        rest = _route(order, here, cfg.arrive_tolerance_m)
        guard = order.guard
        at_guard_alt = abs(here.alt_amsl_m - order.guard_amsl_m) <= cfg.arrive_alt_tolerance_m
        if hop and order.hop and at_guard_alt:
            # whether it is clear is the hop's own first check (_move(clear="all"))
            hops = [_Motion(GeoPosition(w.lat, w.lon, order.guard_amsl_m), "hop") for w in rest]
            hops[-1].final = True
            return hops
        layer = order.layer_amsl_m
        motions: list[_Motion] = []
        if abs(here.alt_amsl_m - layer) > cfg.arrive_alt_tolerance_m:
            motions.append(_vertical(here, layer))
        motions.extend(_Motion(GeoPosition(w.lat, w.lon, layer), "leg") for w in rest)
        if abs(layer - order.guard_amsl_m) > 1e-6:
            motions.append(
                _Motion(GeoPosition(guard.lat, guard.lon, order.guard_amsl_m), "descent")
            )
        motions[-1].final = True
        return motions

    def _clear(self, order: FlightOrder, a: GeoPosition, b: GeoPosition) -> str | None:
        d = self.dispatcher
        return d.airspace.conflict(
            self.vehicle_id,
            d.airspace.xyz(a),
            d.airspace.xyz(b),
            order.min_separation_m,
            d.live_positions(exclude=self.vehicle_id),
        )

    async def _wait_clear(
        self, order: FlightOrder, a: GeoPosition, b: GeoPosition, command: str
    ) -> None:
        cfg = self.dispatcher.config
        end = time.monotonic() + cfg.airspace_wait_s
        while (why := self._clear(order, a, b)) is not None:
            self._note_wait(order, command, why)
            await self._poll(
                order,
                command,
                end,
                f"airspace not clear for {cfg.airspace_wait_s:.0f} s: {why}",
                "AirspaceBusy",
            )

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
        if not telemetry.armed:
            outcome = await d.command(order, "arm", {}, lambda f: f.arm(self.vehicle_id))
            if not outcome.ok:
                raise _OrderFailed(CommandResultPublic.from_outcome(outcome))
        alt_rel = order.layer_amsl_m - home.alt_amsl_m
        outcome = await d.command(
            order,
            "takeoff",
            {"alt_rel_m": alt_rel},
            lambda f: f.takeoff(alt_rel, self.vehicle_id),
            gate=order.gate,
        )
        result = CommandResultPublic.from_outcome(outcome)
        if not outcome.ok:
            raise _OrderFailed(result)
        if not order.first.done():
            order.first.set_result(result)

        def up(t: Telemetry) -> bool:
            return (
                t.in_air
                and t.position is not None
                and t.position.alt_amsl_m >= order.layer_amsl_m - cfg.arrive_alt_tolerance_m
            )

        await self._wait_for(order, up, "takeoff", f"reach {alt_rel:.0f} m after takeoff")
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
        end = time.monotonic() + cfg.airspace_wait_s
        while True:
            here = self._here(motion)
            goal, why = self._clear_goal(order, here, motion.target)
            worth = goal is not None and self._worth_commanding(here, goal, commanded, motion)
            if clear == "all" and goal is not motion.target:
                raise _NotClear
            if clear == "start" and commanded is None and not worth:
                raise _NotClear
            if worth:
                assert goal is not None
                flying = d.airspace.reservation(self.vehicle_id)
                d.airspace.reserve(
                    self.vehicle_id, d.airspace.xyz(here), d.airspace.xyz(goal), motion.what
                )
                outcome = await self._goto(order, motion, goal)
                if outcome.ok:
                    commanded = goal
                    end = time.monotonic() + cfg.airspace_wait_s
                    if not order.first.done():
                        order.first.set_result(CommandResultPublic.from_outcome(outcome))
                        if goal is not motion.target and order.record is not None:
                            order.record.partial.add(self.vehicle_id)
                    if goal is motion.target:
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
                    # the gate keeps that spot for another vehicle's target: retry
                    why = outcome.error
            if goal is not motion.target:
                self._note_wait(order, f"goto {motion.what}", why)
            await self._poll(
                order,
                "goto",
                end,
                f"airspace not clear for {cfg.airspace_wait_s:.0f} s: {why}",
                "AirspaceBusy",
            )

        def arrived(t: Telemetry) -> bool:
            p = t.position
            return (
                p is not None
                and _horizontal(p, motion.target) <= cfg.arrive_tolerance_m
                and abs(p.alt_amsl_m - motion.target.alt_amsl_m) <= cfg.arrive_alt_tolerance_m
            )

        await self._wait_for(order, arrived, "goto", f"reach its {motion.what} target")
        point = d.airspace.xyz(motion.target)
        d.airspace.reserve(self.vehicle_id, point, point, "position")

    def _here(self, motion: _Motion) -> GeoPosition:
        """Where the vehicle is, snapped to the motion's altitude on a level move (the segment
        at the altitude it holds within tolerance)."""
        here = self._telemetry().position or motion.target
        if (
            abs(here.alt_amsl_m - motion.target.alt_amsl_m)
            <= self.dispatcher.config.arrive_alt_tolerance_m
        ):
            here = GeoPosition(here.lat, here.lon, motion.target.alt_amsl_m)
        return here

    def _clear_goal(
        self, order: FlightOrder, here: GeoPosition, target: GeoPosition
    ) -> tuple[GeoPosition | None, str | None]:
        """``(target, None)`` when ``here -> target`` is clear; else the farthest clear point
        of it (``None`` if none) and why the rest is not clear."""
        d = self.dispatcher
        why = self._clear(order, here, target)
        f = 1.0
        if why is not None:
            f = d.airspace.clear_fraction(
                self.vehicle_id,
                d.airspace.xyz(here),
                d.airspace.xyz(target),
                order.min_separation_m,
                d.live_positions(exclude=self.vehicle_id),
            )
        if not f:
            return None, why
        # the gate keeps every other vehicle's target: back off along the segment to the
        # farthest point it accepts (a goto it refuses would only be retried)
        length = _distance3(here, target)
        step = d.config.min_step_m / max(length, 1e-9)
        claims = d.fleet.current_targets()
        while f > 0.0:
            goal = target if f >= 1.0 else _along(here, target, f)
            refusal = order.gate.check_batch(
                {self.vehicle_id: GotoTarget(goal, order.yaw_deg)}, current_targets=claims
            ).get(self.vehicle_id)
            if refusal is None or refusal.rule != SafetyRule.SEPARATION:
                return goal, why  # another refusal: the goto says so and the order fails
            why = str(refusal)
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
        if _distance3(here, goal) < step:
            return False
        if commanded is None:
            return True
        return _distance3(here, commanded) <= 2.0 * step and _distance3(commanded, goal) >= step

    async def _goto(self, order: FlightOrder, motion: _Motion, goal: GeoPosition) -> CommandOutcome:
        target = GotoTarget(goal, order.yaw_deg)
        return await self.dispatcher.command(
            order,
            "goto",
            {
                "lat": goal.lat,
                "lon": goal.lon,
                "alt_amsl_m": goal.alt_amsl_m,
                "yaw_deg": order.yaw_deg,
                "motion": motion.what,
                "final": motion.final and goal is motion.target,
                "partial": goal is not motion.target,
            },
            lambda f: f.goto(self.vehicle_id, target),
            gate=order.gate,
        )

    async def _wait_for(
        self, order: FlightOrder, done: Callable[[Telemetry], bool], command: str, what: str
    ) -> None:
        cfg = self.dispatcher.config
        end = time.monotonic() + cfg.leg_timeout_s
        while not done(self._telemetry()):
            await self._poll(
                order,
                command,
                end,
                f"did not {what} within {cfg.leg_timeout_s:.0f} s",
                "CommandTimeout",
            )

    async def _poll(
        self, order: FlightOrder, command: str, end: float, error: str, error_type: str
    ) -> None:
        """One step of a wait: stop if pre-empted or lost, fail past ``end``, else sleep (a new
        order or a stop wakes it at once)."""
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
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._wake.wait(), self.dispatcher.config.poll_s)


def _route(order: FlightOrder, here: GeoPosition, tolerance_m: float) -> list[GeoPosition]:
    """The waypoints of ``order`` a vehicle at ``here`` flies to, the guard last.

    The planner started the path where the vehicle was when it planned; from anywhere else
    the vehicle goes straight to the second waypoint unless that leg would cut a footprint,
    then back onto the path at its start (which lies on the leg it was flying).
    """
    path = order.path
    rest = path[1:] if len(path) > 1 else [path[0]]
    if _horizontal(here, path[0]) > tolerance_m and not order.footprints.leg_is_clear(
        here, rest[0]
    ):
        rest = [path[0], *rest]
    return rest


def _vertical(here: GeoPosition, alt_amsl_m: float) -> _Motion:
    """The climb or descent from ``here`` straight up or down to ``alt_amsl_m``."""
    what = "climb" if alt_amsl_m > here.alt_amsl_m else "descent"
    return _Motion(GeoPosition(here.lat, here.lon, alt_amsl_m), what)


def _along(a: GeoPosition, b: GeoPosition, f: float) -> GeoPosition:
    """The point a fraction ``f`` of the way from ``a`` to ``b`` (short legs: linear in
    lat/lon is exact to well under a millimetre)."""
    return GeoPosition(
        a.lat + (b.lat - a.lat) * f,
        a.lon + (b.lon - a.lon) * f,
        a.alt_amsl_m + (b.alt_amsl_m - a.alt_amsl_m) * f,
    )


def _distance3(a: GeoPosition, b: GeoPosition) -> float:
    return math.hypot(_horizontal(a, b), a.alt_amsl_m - b.alt_amsl_m)


def _horizontal(a: GeoPosition, b: GeoPosition) -> float:
    """Geodesic horizontal distance, metres (a few microseconds; no projection built)."""
    return distance_m(a.lat, a.lon, b.lat, b.lon)


# -- the dispatcher -------------------------------------------------------------------------


@dataclass
class DispatchRecord:
    """Timing of one dispatch: when it started and when each vehicle's first command went."""

    mission_id: int
    seq: int
    started_s: float
    first_sent_s: dict[str, float] = field(default_factory=dict)
    #: vehicles whose first command waited for clear airspace (another vehicle's reservation)
    waited: set[str] = field(default_factory=set)
    #: vehicles whose first goto went to the clear part of their first motion only
    partial: set[str] = field(default_factory=set)

    @property
    def last_first_command_s(self) -> float | None:
        return max(self.first_sent_s.values()) if self.first_sent_s else None

    @property
    def last_unhindered_first_command_s(self) -> float | None:
        """Like :attr:`last_first_command_s`, over the vehicles that did not wait."""
        times = [t for v, t in self.first_sent_s.items() if v not in self.waited]
        return max(times) if times else None


class Dispatcher:
    """Pilots for the fleet's vehicles, the airspace they share and the command log.

    Parameters
    ----------
    fleet
        The connected fleet.
    store
        Where every command is logged.
    bus
        Where dispatch results and refusals are published (optional).
    config
        Tolerances and limits.
    metrics
        Where ``paradeguard_commands_total{command, result}`` is counted (optional).
    """

    def __init__(
        self,
        fleet: Fleet,
        store: Store,
        bus: EventBus | None = None,
        config: DispatchConfig | None = None,
        *,
        metrics: Metrics | None = None,
    ) -> None:
        self.fleet = fleet
        self.store = store
        self.bus = bus
        self.metrics = metrics
        self.config = config if config is not None else DispatchConfig()
        self.airspace = Airspace()
        self._live: tuple[float, dict[str, XYZ]] | None = None
        self._pilots: dict[str, Pilot] = {}
        self.history: list[DispatchRecord] = []
        # Vehicles an operator commanded by hand. They stay out of plans, dispatches and a
        # failed re-plan's hold until ``resume``: a drone told to land must not be sent back
        # to work by the next route update.
        self.manual: set[str] = set()
        # One command at a time per vehicle: an operator's hold must not land between the
        # DO_SET_MODE and DO_REPOSITION of a pilot's goto already on its way.
        self._command_locks: dict[str, asyncio.Lock] = {}

    # -- queries ------------------------------------------------------------------------

    def pilot(self, vehicle_id: str) -> Pilot:
        if vehicle_id not in self._pilots:
            self._pilots[vehicle_id] = Pilot(self, vehicle_id)
        return self._pilots[vehicle_id]

    def state(self, vehicle_id: str) -> str:
        pilot = self._pilots.get(vehicle_id)
        return "idle" if pilot is None else pilot.state

    def live_positions(self, exclude: str | None = None) -> dict[str, XYZ]:
        """Positions of the airborne vehicles (not ``exclude``) in the airspace frame.

        One snapshot serves every pilot for :data:`LIVE_CACHE_S` (a dispatch to 12 vehicles
        checks the airspace a few dozen times within milliseconds; telemetry itself is
        older than that).
        """
        now = time.monotonic()
        if self._live is None or now - self._live[0] > LIVE_CACHE_S:
            snapshot: dict[str, XYZ] = {}
            for vehicle_id, t in self.fleet.telemetry().items():
                if t.position is not None and t.in_air:
                    snapshot[vehicle_id] = self.airspace.xyz(t.position)
            self._live = (now, snapshot)
        return {v: p for v, p in self._live[1].items() if v != exclude}

    def vertical_destination(self, vehicle_id: str, here: GeoPosition) -> float | None:
        """The altitude AMSL a vehicle at ``here`` is climbing or descending to: the end of
        its vertical reservation (a takeoff, climb or descent: level within the arrival
        tolerance, which a descent at the guard starts from), if it is not there yet."""
        res = self.airspace.reservation(vehicle_id)
        cfg = self.config
        if res is None or math.dist(res.start[:2], res.end[:2]) > cfg.arrive_tolerance_m:
            return None
        if abs(res.start[2] - res.end[2]) <= cfg.arrive_alt_tolerance_m:
            return None
        if abs(here.alt_amsl_m - res.end[2]) <= cfg.arrive_alt_tolerance_m:
            return None
        return res.end[2]

    # -- commands -----------------------------------------------------------------------

    async def command(
        self,
        order: FlightOrder | None,
        command: str,
        payload: dict[str, Any],
        send: Callable[[Fleet], Awaitable[CommandOutcome | dict[str, CommandOutcome]]],
        *,
        gate: SafetyGate | None = None,
        vehicle_id: str | None = None,
        mission_id: int | None = None,
    ) -> CommandOutcome:
        """Log, send and complete one command to one vehicle; its outcome (never raises).

        With ``gate``, the fleet's safety gate is set to it for this command (no await
        between setting it and the fleet's check, so concurrent missions cannot mix gates).
        """
        vid = order.vehicle_id if order is not None else vehicle_id
        assert vid is not None
        mid = order.mission_id if order is not None else mission_id
        async with self._command_locks.setdefault(vid, asyncio.Lock()):
            if order is not None and vid in self.manual:
                # taken over while this pilot command waited: it must not go out
                return CommandOutcome(
                    vid,
                    command,
                    ok=False,
                    error=f"{vid}: under manual control",
                    error_type="ManualControl",
                )
            record = self.store.log_command(vid, command, payload, mission_id=mid)
            if order is not None and order.record is not None and command in ("goto", "takeoff"):
                order.record.first_sent_s.setdefault(vid, time.monotonic())
            if gate is not None:
                self.fleet.safety = gate
            try:
                sent = await send(self.fleet)
                outcome = sent[vid] if isinstance(sent, dict) else sent
            except Exception as exc:  # the fleet returns outcomes; this is a backstop
                outcome = CommandOutcome(
                    vid, command, ok=False, error=str(exc), error_type=type(exc).__name__
                )
        word = _result_word(outcome)
        self.store.finish_command(record.id, word, outcome.error)
        if self.metrics is not None:
            self.metrics.inc("paradeguard_commands_total", command=command, result=word)
        if not outcome.ok and self.bus is not None:
            self.bus.publish(
                EventKind.COMMAND_REFUSED,
                {
                    "command": command,
                    "payload": payload,
                    "error": outcome.error,
                    "error_type": outcome.error_type,
                },
                mission=mid,
                vehicle=vid,
            )
        return outcome

    async def dispatch(
        self, mission: MissionPublic, plan: PlanPublic, *, wait: bool = True
    ) -> DispatchPublic:
        """Send ``plan`` to its vehicles; a result per vehicle (see the module docstring)."""
        props = plan.properties
        guards = [f for f in plan.features if isinstance(f, GuardFeature)]
        record = DispatchRecord(mission.id, props.seq, time.monotonic())
        positions: list[GeoPosition] = []
        for feature in guards:
            lon, lat = feature.geometry.coordinates[0], feature.geometry.coordinates[1]
            positions.append(GeoPosition(lat, lon, mission.origin.ground_alt_amsl_m))
        for waypoints in props.paths.values():
            positions.extend(GeoPosition(p[1], p[0], p[2]) for p in waypoints)
        for t in self.fleet.telemetry().values():
            if t.position is not None:
                positions.append(t.position)
        gate = mission_gate(mission, self.config, positions)
        footprints = _Footprints(mission)
        layers = mission_layers(mission, self.config)
        loop = asyncio.get_running_loop()
        futures: dict[str, asyncio.Future[CommandResultPublic]] = {}
        orders: list[FlightOrder] = []
        for feature in guards:
            vid = feature.properties.vehicle
            coords = feature.geometry.coordinates
            guard = GeoPosition(coords[1], coords[0], layers.guard_amsl_m)
            raw = props.paths.get(vid) or []
            path = [GeoPosition(p[1], p[0], layers.guard_amsl_m) for p in raw]
            if not path or _horizontal(path[-1], guard) > 0.01:
                path.append(guard)
            path[-1] = guard
            future: asyncio.Future[CommandResultPublic] = loop.create_future()
            futures[vid] = future
            if vid not in self.fleet.specs:
                future.set_result(
                    CommandResultPublic(
                        vehicle=vid,
                        command="goto",
                        ok=False,
                        error=f"{vid}: not in the fleet",
                        error_type="UnknownVehicle",
                    )
                )
                continue
            if vid in self.manual:
                future.set_result(
                    CommandResultPublic(
                        vehicle=vid,
                        command="goto",
                        ok=False,
                        error=f"{vid}: under manual control (send 'resume' to hand it back)",
                        error_type="ManualControl",
                    )
                )
                continue
            orders.append(
                FlightOrder(
                    mission_id=mission.id,
                    seq=props.seq,
                    revision=props.revision,
                    vehicle_id=vid,
                    path=path,
                    yaw_deg=float(feature.properties.heading_deg),
                    guard_amsl_m=layers.guard_amsl_m,
                    layer_amsl_m=layers.guard_amsl_m,
                    min_separation_m=mission.min_separation_m,
                    gate=gate,
                    footprints=footprints,
                    first=future,
                    record=record,
                )
            )
        on_layer = self._plan_layers(orders, layers)
        # vehicles flying on a layer re-plan first: they are moving, the others can wait
        for order in sorted(orders, key=lambda o: o.vehicle_id not in on_layer):
            self.pilot(order.vehicle_id).assign(order)
        self.history.append(record)
        del self.history[:-100]
        if wait and futures:
            done, _ = await asyncio.wait(futures.values(), timeout=self.config.first_command_wait_s)
            del done
        results = [
            f.result()
            if f.done()
            else CommandResultPublic(
                vehicle=vid,
                command="goto",
                ok=False,
                error="waiting for clear airspace; the outcome follows as an event",
                error_type="Pending",
            )
            for vid, f in futures.items()
        ]
        answer = DispatchPublic(
            mission=mission.id,
            seq=props.seq,
            results=results,
            accepted=sum(1 for r in results if r.ok),
            total=len(results),
        )
        if self.bus is not None:
            self.bus.publish(
                EventKind.DISPATCH,
                {
                    **answer.model_dump(mode="json"),
                    "revision": props.revision,
                    "trigger": props.trigger,
                },
                mission=mission.id,
            )
        return answer

    def _plan_layers(self, orders: Sequence[FlightOrder], layers: Layers) -> set[str]:
        """Set each order's hop flag and transit layer (:func:`planner.layers.plan_layers`)
        from where its vehicle is now; the vehicles flying on a layer."""
        if not orders:
            return set()
        cfg = self.config
        telemetry = self.fleet.telemetry()
        tracks: list[npt.NDArray[np.float64]] = []
        level: list[bool] = []
        pinned: list[int | None] = []
        for order in orders:
            t = telemetry.get(order.vehicle_id)
            here = t.position if t is not None else None
            in_air = t is not None and t.in_air
            if here is None:
                waypoints = order.path
                level.append(False)
                pinned.append(None)
            else:
                route = _route(order, here, cfg.arrive_tolerance_m)
                at_guard = len(route) == 1 and _horizontal(here, route[0]) <= cfg.arrive_tolerance_m
                waypoints = [here] if at_guard else [here, *route]
                # mid-climb or mid-descent, it is where that move ends (Pilot._start_or_settle)
                end = self.vertical_destination(order.vehicle_id, here) if in_air else None
                alt = here.alt_amsl_m if end is None else end
                flat = abs(alt - layers.guard_amsl_m) <= cfg.arrive_alt_tolerance_m
                level.append(in_air and flat)
                # in the air above the guard altitude: on (or a few metres from) a layer
                pinned.append(layers.nearest(alt) if in_air and not flat else None)
            tracks.append(np.array([self.airspace.xyz(w)[:2] for w in waypoints], dtype=float))
        separation = max(orders[0].min_separation_m, 1.0)
        plan = plan_layers(tracks, level, separation, max(layers.count, 1), pinned)
        for order, hop, layer in zip(orders, plan.hop, plan.layer, strict=True):
            order.hop = hop
            order.layer_amsl_m = layers.altitude(layer)
        on_layer = {o.vehicle_id for o, pin in zip(orders, pinned, strict=True) if pin is not None}
        if plan.broken:
            logger.info(
                "mission %s seq %s: %d layer constraints broken (vehicles cross each other's"
                " columns); the airspace check orders them in time",
                orders[0].mission_id,
                orders[0].seq,
                plan.broken,
            )
        return on_layer

    async def hold_vehicles(
        self, vehicle_ids: Sequence[str], *, mission_id: int | None, reason: str
    ) -> list[CommandResultPublic]:
        """Stop the pilots of ``vehicle_ids`` and hold them where they are (lost ones and those
        under manual control skipped: a hold must not stop an operator's landing)."""
        results = []
        for vid in vehicle_ids:
            if vid not in self.fleet.specs or vid in self.manual:
                continue
            pilot = self._pilots.get(vid)
            if pilot is not None:
                pilot.stop()
            if self.fleet.health(vid) is HealthState.LOST:
                continue
            outcome = await self.command(
                None,
                "hold",
                {"reason": reason},
                lambda f, v=vid: f.hold(v),  # type: ignore[misc]
                vehicle_id=vid,
                mission_id=mission_id,
            )
            self._hold_reservation(vid)
            results.append(CommandResultPublic.from_outcome(outcome))
        return results

    def release(self, vehicle_id: str) -> None:
        """A manual command took the vehicle over: stop its pilot, drop its reservation, and
        keep it under manual control until :meth:`resume`."""
        self.manual.add(vehicle_id)
        pilot = self._pilots.get(vehicle_id)
        if pilot is not None:
            pilot.stop()
        self.airspace.release(vehicle_id)

    def resume(self, vehicle_id: str) -> None:
        """Hand a vehicle back to the planner and the dispatcher."""
        self.manual.discard(vehicle_id)

    def _hold_reservation(self, vehicle_id: str) -> None:
        t = self.fleet.telemetry(vehicle_id)[vehicle_id]
        if t.position is not None and t.in_air:
            point = self.airspace.xyz(t.position)
            self.airspace.reserve(vehicle_id, point, point, "position")
        else:
            self.airspace.release(vehicle_id)

    async def _hold_after_failure(self, order: FlightOrder, result: CommandResultPublic) -> None:
        vid = order.vehicle_id
        if self.fleet.health(vid) is HealthState.LOST:
            return  # keep its last reservation: it may still be flying its last goto
        if not self.fleet.telemetry(vid)[vid].in_air:
            self.airspace.release(vid)
            return
        outcome = await self.command(
            order,
            "hold",
            {"reason": result.error or "order failed"},
            lambda f: f.hold(vid),
        )
        del outcome
        self._hold_reservation(vid)

    def _publish_vehicle(
        self, order: FlightOrder, status: str, result: CommandResultPublic | None
    ) -> None:
        if self.bus is None:
            return
        data: dict[str, Any] = {"status": status, "seq": order.seq, "revision": order.revision}
        if result is not None:
            data["result"] = result.model_dump(mode="json")
        self.bus.publish(
            EventKind.DISPATCH_VEHICLE, data, mission=order.mission_id, vehicle=order.vehicle_id
        )

    async def close(self) -> None:
        pilots = list(self._pilots.values())
        self._pilots.clear()
        for pilot in pilots:
            await pilot.close()


def _result_word(outcome: CommandOutcome) -> str:
    if outcome.ok:
        return "ok"
    return {
        "SafetyViolation": "refused",
        "CommandError": "refused",
        "CommandTimeout": "timeout",
        "VehicleLost": "lost",
        "UnknownVehicle": "unknown_vehicle",
    }.get(outcome.error_type or "", "error")
