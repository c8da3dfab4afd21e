"""Fly a plan: a pilot per vehicle, the airspace they share and the command log.

:meth:`Dispatcher.dispatch` gives every guard's vehicle a
:class:`~service.dispatch.pilot.FlightOrder` (its planner path, the camera yaw, the guard
altitude and a transit layer chosen for this plan from where the vehicles are now,
:func:`planner.layers.plan_layers`) and hands it to the vehicle's
:class:`~service.dispatch.pilot.Pilot`. It answers with a result per vehicle: the outcome of
the first command of its order (its takeoff or first goto), failures included as values; what
happens later (arrival, a refusal on the way, a lost link) is a ``dispatch_vehicle`` event and
a command-log entry. A vehicle whose order fails holds where it is. Every command is written
to the store's command log before it is sent and completed with its result
(:meth:`Dispatcher.command`). How the vehicles keep apart: ``docs/dispatch.md``.

A vehicle someone else flies is noticed by :meth:`Dispatcher.watch` within a poll (and by every
pilot command, before it goes out; :mod:`service.dispatch.takeover_watch`) and from then on sent
nothing until an operator's ``resume``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Awaitable, Callable, Coroutine, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from fleet.manager import Fleet
from fleet.safety import SafetyGate
from fleet.types import CommandOutcome, GeoPosition, HealthState, Telemetry
from planner.layers import plan_layers
from service.actor import actor_name
from service.dispatch.airspace import XYZ, Airspace
from service.dispatch.config import DispatchConfig
from service.dispatch.gate import Footprints, mission_gate
from service.dispatch.layers import TYPICAL_LAYERS, Layers, mission_layers
from service.dispatch.legs import horizontal_m
from service.dispatch.limits import VehicleLimits
from service.dispatch.pilot import DispatchRecord, FlightOrder, Pilot, route_from
from service.dispatch.takeover_watch import TakeoverWatch
from service.dispatch.transit_camera import WatchYaw, angle_deg
from service.errors import UnavailableError
from service.events import EventBus, EventKind
from service.metrics import Metrics
from service.schemas import (
    CommandResultPublic,
    DispatchPublic,
    GuardFeature,
    MissionPublic,
    PlanPublic,
)
from service.store import CommandRecord, Store

__all__ = ["LIVE_CACHE_S", "Dispatcher"]

logger = logging.getLogger(__name__)

#: Seconds one snapshot of the vehicles' live positions serves the airspace checks.
LIVE_CACHE_S = 0.02
#: Commands that start a flight go out only once the command log has their row; the others
#: (hold, land, return, fence, speeds) make a vehicle safer and go out even when it cannot.
NEEDS_RECORD = frozenset({"goto", "takeoff", "arm"})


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
        # the mission each vehicle last flew for: an operator's command to the vehicle (hold,
        # land, resume ...) is logged under it, so the mission's command log tells it all
        self._mission_of: dict[str, int] = {}
        #: vehicles a relief flight holds (service.relief_flights): no plan's order for them
        self.busy: Callable[[], set[str]] = set
        self._text_seq: dict[str, int] = {}
        #: what the missions set on the vehicles themselves (fence, return altitude, speed)
        self.limits = VehicleLimits(fleet, self.config, self.command, self._in_background)
        # per mission: its footprints and, with a geofence, its gate (a real city's take a
        # hundred milliseconds or more to build; a mission's spec never changes)
        self._footprints: dict[int, Footprints] = {}
        self._gates: dict[int, SafetyGate] = {}
        self._watch_task: asyncio.Task[None] | None = None
        self._background: set[asyncio.Task[None]] = set()
        #: who else flies a vehicle (service.dispatch.takeover_watch): its ``taken_over``
        #: are in ``manual`` too, and its ``on_takeover`` hook re-plans (the fleet link's)
        self.takeovers = TakeoverWatch(
            fleet, self.config, self.manual, self.release, self.command, self._in_background,
            metrics=metrics, bus=bus,
        )  # fmt: skip
        self.taken_over = self.takeovers.taken_over
        #: where a vehicle of a mission on its way looks, ``(mission, here) -> compass yaw``
        #: (None: it sees nothing of the parade from there); unset, a flight keeps its guard's
        #: yaw (the fleet link sets it to the missions', :mod:`service.transit_yaw`)
        self.watch_yaw: WatchYaw | None = None

    # -- queries ------------------------------------------------------------------------

    def pilot(self, vehicle_id: str) -> Pilot:
        if vehicle_id not in self._pilots:
            self._pilots[vehicle_id] = Pilot(self, vehicle_id)
        return self._pilots[vehicle_id]

    def state(self, vehicle_id: str) -> str:
        pilot = self._pilots.get(vehicle_id)
        return "idle" if pilot is None else pilot.state

    def state_for(self, vehicle_id: str, mission_id: int) -> str:
        """Its pilot's state for an order of ``mission_id`` (``idle`` when its order, if any,
        is another mission's); no pilot is started by asking."""
        pilot = self._pilots.get(vehicle_id)
        if pilot is None or pilot.order is None or pilot.order.mission_id != mission_id:
            return "idle"
        return pilot.state

    def waiting_for(self, vehicle_id: str) -> str | None:
        """The vehicle whose airspace (or, refused by the safety gate, whose target)
        ``vehicle_id``'s pilot is waiting for now, if any."""
        pilot = self._pilots.get(vehicle_id)
        return pilot.blocker if pilot is not None and pilot.state == "flying" else None

    def refused_for(self, vehicle_id: str) -> str | None:
        """The vehicle whose target the safety gate refused ``vehicle_id``'s last goto for,
        while it flies that order and no goto of it has gone out since."""
        pilot = self._pilots.get(vehicle_id)
        return pilot.refused_for if pilot is not None and pilot.state == "flying" else None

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

    # -- someone else flies it -----------------------------------------------------------

    def check_vehicles(self) -> None:
        """One pass of :meth:`watch`: publish new STATUSTEXTs, free what landed vehicles
        reserved, notice takeovers (:meth:`TakeoverWatch.judge`)."""
        for vehicle_id, t in self.fleet.telemetry().items():
            texts = self.fleet.status_texts(vehicle_id, self._text_seq.get(vehicle_id, 0))
            for text in texts:
                if self.bus is not None:
                    self.bus.publish(
                        EventKind.STATUSTEXT,
                        {"severity": text.severity, "text": text.text},
                        vehicle=vehicle_id,
                    )
            if texts:
                self._text_seq[vehicle_id] = texts[-1].seq
            self._release_if_down(vehicle_id, t)
            self.takeovers.judge(vehicle_id, t)

    def _release_if_down(self, vehicle_id: str, t: Telemetry) -> None:
        """A vehicle on the ground that no pilot is flying frees what it reserved in the air:
        a landing keeps its hover point until it is down, and nothing freed it after that --
        in the 3-hour benchmark flights home waited for the point over a landed vehicle's home
        until they failed, and a guard landed under its reserve."""
        if t.in_air or self.airspace.reservation(vehicle_id) is None:
            return
        pilot = self._pilots.get(vehicle_id)
        if pilot is not None and pilot.state == "flying":
            return  # its take-off: reserved before the arming
        if self.fleet.health(vehicle_id) is HealthState.LOST:
            return  # its last telemetry: it may still be flying
        self.airspace.release(vehicle_id)

    async def watch(self) -> None:
        """Check every vehicle each ``poll_s`` (runs until cancelled)."""
        while True:
            try:
                self.check_vehicles()
            except Exception:  # the watch must outlive a bad snapshot
                logger.exception("vehicle watch failed")
            await asyncio.sleep(self.config.poll_s)

    def start_watch(self) -> None:
        """Run :meth:`watch` in the background (idempotent)."""
        if self._watch_task is None or self._watch_task.done():
            self._watch_task = asyncio.get_running_loop().create_task(
                self.watch(), name="dispatch-watch"
            )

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

        The log row names the mission (``order``'s, ``mission_id``, or else the one the
        vehicle last flew for) and the actor (the order's, or the current request's token
        name, :func:`service.actor.actor_name`). A goto, take-off or arm whose row cannot be
        written is not sent (a refusal, ``StoreUnavailable``); anything else goes out anyway.

        With ``gate``, the fleet's safety gate is set to it for this command (no await
        between setting it and the fleet's check, so concurrent missions cannot mix gates).
        """
        vid = order.vehicle_id if order is not None else vehicle_id
        assert vid is not None
        mid = order.mission_id if order is not None else mission_id
        if mid is None:
            mid = self._mission_of.get(vid)
        else:
            self._mission_of[vid] = mid
        async with self._command_locks.setdefault(vid, asyncio.Lock()):
            if order is not None and vid not in self.manual:
                # the freshest telemetry decides: a goto now would switch it back (MAVSDK's
                # goto sets Hold / GUIDED first) and undo the pilot's or the failsafe's mode
                mode = self.takeovers.foreign_mode(vid)
                if mode is not None:
                    self.takeovers.take_over(vid, mode)
            if order is not None and vid in self.manual:
                # taken over while this pilot command waited: it must not go out
                taken = self.taken_over.get(vid)
                return CommandOutcome(
                    vid,
                    command,
                    ok=False,
                    error=f"{vid}: taken over ({taken.reason})"
                    if taken is not None
                    else f"{vid}: under manual control",
                    error_type="TakenOver" if taken is not None else "ManualControl",
                )
            actor = order.actor if order is not None else actor_name()
            try:
                record: CommandRecord | None = self.store.log_command(
                    vid, command, payload, mission_id=mid, actor=actor
                )
            except UnavailableError as exc:
                # no durable record, no new flight: a goto or take-off waits for the store (the
                # vehicle holds where it is); a hold, land or return goes out regardless
                record = None
                logger.error("%s %s to %s not in the command log: %s", actor, command, vid, exc)
                if command in NEEDS_RECORD:
                    return self._refused_unlogged(vid, command, payload, mid, exc)
            if order is not None and order.record is not None and command in ("goto", "takeoff"):
                order.record.first_sent_s.setdefault(vid, time.monotonic())
            if gate is not None:
                self.fleet.safety = gate
            sending = self.takeovers.sending(vid, command)
            try:
                sent = await send(self.fleet)
                outcome = sent[vid] if isinstance(sent, dict) else sent
            except Exception as exc:  # the fleet returns outcomes; this is a backstop
                outcome = CommandOutcome(
                    vid, command, ok=False, error=str(exc), error_type=type(exc).__name__
                )
            finally:
                sending.answered_s = time.monotonic()
        word = _result_word(outcome)
        if record is not None:
            try:
                self.store.finish_command(record.id, word, outcome.error)
            except UnavailableError as exc:
                logger.error("result of command %d (%s) not logged: %s", record.id, word, exc)
        if self.metrics is not None:
            self.metrics.inc("paradeguard_commands_total", command=command, result=word)
        if not outcome.ok:
            self._publish_refusal(command, payload, outcome, mid)
        return outcome

    def _refused_unlogged(
        self,
        vid: str,
        command: str,
        payload: dict[str, Any],
        mission_id: int | None,
        exc: UnavailableError,
    ) -> CommandOutcome:
        """The outcome of a command not sent because its log row could not be written."""
        outcome = CommandOutcome(
            vid,
            command,
            ok=False,
            error=f"{vid}: {command} not sent: the command log cannot be written ({exc.reason})",
            error_type="StoreUnavailable",
        )
        if self.metrics is not None:
            self.metrics.inc("paradeguard_commands_total", command=command, result="unlogged")
        self._publish_refusal(command, payload, outcome, mission_id)
        return outcome

    def _publish_refusal(
        self, command: str, payload: dict[str, Any], outcome: CommandOutcome, mid: int | None
    ) -> None:
        if self.bus is not None:
            self.bus.publish(
                EventKind.COMMAND_REFUSED,
                {
                    "command": command,
                    "payload": payload,
                    "error": outcome.error,
                    "error_type": outcome.error_type,
                },
                mission=mid,
                vehicle=outcome.vehicle_id,
            )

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
        gate, footprints = self._mission_gate(mission, positions)
        layers = mission_layers(mission, self.config)
        loop = asyncio.get_running_loop()
        futures: dict[str, asyncio.Future[CommandResultPublic]] = {}
        orders: list[FlightOrder] = []
        busy = self.busy()
        for feature in guards:
            vid = feature.properties.vehicle
            coords = feature.geometry.coordinates
            guard = GeoPosition(coords[1], coords[0], layers.guard_amsl_m)
            raw = props.paths.get(vid) or []
            path = [GeoPosition(p[1], p[0], layers.guard_amsl_m) for p in raw]
            future: asyncio.Future[CommandResultPublic] = loop.create_future()
            futures[vid] = future
            refusal = self._refusal(vid)
            if refusal is None and vid in busy:
                # a plan made before the vehicle's sortie began (a re-plan or route update
                # racing the relief): it must not be sent back to a guard on its way home --
                # seen in the 3-hour benchmark, a tired guard flown back 211 m from home
                refusal = CommandResultPublic(
                    vehicle=vid, command="goto", ok=False, error_type="ReliefSortie",
                    error=f"{vid}: in a relief sortie (flying home, landing, resting or "
                    "relieving a guard)",
                )  # fmt: skip
            if refusal is not None:
                future.set_result(refusal)
                continue
            yaw = float(feature.properties.heading_deg)
            if self._holds(mission.id, vid, guard, yaw):
                # on station at this very guard already: a new order would only send a zero
                # hop (and, with plans every few seconds, most of the command log)
                future.set_result(CommandResultPublic(vehicle=vid, command="on_station", ok=True))
                record.on_station.add(vid)
                continue
            orders.append(
                self._order(mission, vid, [*path, guard], yaw, layers, gate, footprints,
                            future, record, seq=props.seq, revision=props.revision)
            )  # fmt: skip
        on_layer = self._plan_layers(orders, layers)
        # vehicles flying on a layer re-plan first: they are moving, the others can wait
        for order in sorted(orders, key=lambda o: o.vehicle_id not in on_layer):
            self.pilot(order.vehicle_id).assign(order)
        self.limits.send(mission, orders, gate, layers)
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

    def _refusal(self, vid: str) -> CommandResultPublic | None:
        """Why ``vid`` cannot be given an order now (not in the fleet, manual), or None."""
        if vid not in self.fleet.specs:
            return CommandResultPublic(
                vehicle=vid,
                command="goto",
                ok=False,
                error=f"{vid}: not in the fleet",
                error_type="UnknownVehicle",
            )
        if vid in self.manual:
            return CommandResultPublic(
                vehicle=vid,
                command="goto",
                ok=False,
                error=f"{vid}: under manual control (send 'resume' to hand it back)",
                error_type="ManualControl",
            )
        return None

    def _holds(self, mission_id: int, vid: str, guard: GeoPosition, yaw_deg: float) -> bool:
        """Whether ``vid``'s pilot has arrived at ``guard`` (within a decimetre, the same yaw
        within a degree) for this mission and the vehicle is still there."""
        pilot = self._pilots.get(vid)
        if pilot is None or pilot.state != "arrived" or pilot.order is None:
            return False
        order = pilot.order
        if order.mission_id != mission_id or horizontal_m(order.guard, guard) > 0.1:
            return False
        if abs(order.guard.alt_amsl_m - guard.alt_amsl_m) > 0.01:
            return False
        if angle_deg(order.yaw_deg, yaw_deg) > 1.0:
            return False
        here = self.fleet.telemetry(vid)[vid]
        return (
            here.in_air
            and here.position is not None
            and horizontal_m(here.position, guard) <= self.config.arrive_tolerance_m
        )

    def _order(
        self,
        mission: MissionPublic,
        vid: str,
        path: list[GeoPosition],
        yaw_deg: float,
        layers: Layers,
        gate: SafetyGate,
        footprints: Footprints,
        future: asyncio.Future[CommandResultPublic],
        record: DispatchRecord | None,
        *,
        seq: int,
        revision: int,
    ) -> FlightOrder:
        """The order flying ``vid`` along ``path`` (at the guard altitude, its target last)."""
        if len(path) > 1 and horizontal_m(path[-2], path[-1]) <= 0.01:
            del path[-2]  # the planner's path ends at the target already
        return FlightOrder(
            mission_id=mission.id,
            seq=seq,
            revision=revision,
            vehicle_id=vid,
            path=path,
            yaw_deg=yaw_deg,
            guard_amsl_m=layers.guard_amsl_m,
            layer_amsl_m=layers.guard_amsl_m,
            min_separation_m=mission.min_separation_m,
            gate=gate,
            footprints=footprints,
            first=future,
            record=record,
            actor=actor_name(),
        )

    def _mission_gate(
        self, mission: MissionPublic, positions: list[GeoPosition]
    ) -> tuple[SafetyGate, Footprints]:
        """The mission's gate (its geofence's, or one grown around ``positions`` and every
        vehicle) and its footprints, built once per mission."""
        for t in self.fleet.telemetry().values():
            if t.position is not None:
                positions.append(t.position)
        gate = self._gates.get(mission.id)
        if gate is None:
            gate = mission_gate(mission, self.config, positions)
            if mission.geofence is not None:  # without one the fence grows with the plan
                self._gates[mission.id] = gate
        footprints = self._footprints.get(mission.id)
        if footprints is None:
            footprints = self._footprints[mission.id] = Footprints(mission)
        return gate, footprints

    async def fly(
        self,
        mission: MissionPublic,
        vehicle_id: str,
        path: Sequence[GeoPosition],
        yaw_deg: float,
        *,
        seq: int,
        revision: int,
    ) -> asyncio.Future[CommandResultPublic]:
        """Fly one vehicle outside a plan (a relief to its waiting spot, a tired guard home):
        along ``path`` (``(lat, lon)`` waypoints, its target last) at the mission's guard
        altitude, by the same pilot, airspace, layers and gate as a plan. The future holds
        the outcome of the order's first command; its arrival shows as the pilot's state."""
        future: asyncio.Future[CommandResultPublic] = asyncio.get_running_loop().create_future()
        refusal = self._refusal(vehicle_id)
        if refusal is not None:
            future.set_result(refusal)
            return future
        layers = mission_layers(mission, self.config)
        gate, footprints = self._mission_gate(mission, list(path))
        waypoints = [GeoPosition(p.lat, p.lon, layers.guard_amsl_m) for p in path]
        order = self._order(mission, vehicle_id, waypoints, yaw_deg, layers, gate, footprints,
                            future, None, seq=seq, revision=revision)  # fmt: skip
        # the relief schedule timed this flight's climb and descent for TYPICAL_LAYERS: the
        # top layer instead cost a flight home a minute and landed it under its reserve (the
        # 3-hour benchmark's run Q); a wait for airspace at that height costs seconds
        order.highest_layer = TYPICAL_LAYERS
        self._plan_layers([order], layers)
        self.pilot(vehicle_id).assign(order)
        # a relief taking off for its waiting spot has the mission's fence and return
        # altitude before it is handed the guard (SITL: a spare flew 90 s without them)
        self.limits.send(mission, [order], gate, layers)
        return future

    def _in_background(self, work: Coroutine[Any, Any, None]) -> None:
        task = asyncio.get_running_loop().create_task(work)
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    async def return_home(self, vehicle_id: str, *, mission_id: int, reason: str) -> CommandOutcome:
        """The autopilot's own return (RTL) for a vehicle whose flight home by the pilot failed:
        it climbs to the return altitude the mission set on it (one separation from every other
        vehicle's, above the layers) and lands at home. Its pilot stops; the mode is the
        service's own, not a takeover."""
        outcome = await self._in_own_mode(
            vehicle_id, "rtl", "return_to_launch", lambda f: f.return_to_launch(vehicle_id),
            mission_id=mission_id, reason=reason,
        )  # fmt: skip
        self.airspace.release(vehicle_id)
        return outcome

    async def land(self, vehicle_id: str, *, mission_id: int, reason: str) -> CommandOutcome:
        """Land ``vehicle_id`` where it is (a relieved guard over its home): its pilot stops
        and its airspace is kept until it is down (then :meth:`watch` frees it)."""
        return await self._in_own_mode(
            vehicle_id, "land", "land", lambda f: f.land(vehicle_id),
            mission_id=mission_id, reason=reason,
        )  # fmt: skip

    async def _in_own_mode(
        self,
        vehicle_id: str,
        mode: str,
        command: str,
        send: Callable[[Fleet], Awaitable[CommandOutcome | dict[str, CommandOutcome]]],
        *,
        mission_id: int,
        reason: str,
    ) -> CommandOutcome:
        """Stop the vehicle's pilot and send ``command``, which leaves it in ``mode`` (one of
        :data:`service.dispatch.takeover_watch.OWN_MODES`): the service's own, not a takeover
        (:meth:`TakeoverWatch.accept`)."""
        pilot = self._pilots.get(vehicle_id)
        if pilot is not None:
            pilot.stop()
        self.takeovers.accept(vehicle_id, mode)
        outcome = await self.command(
            None, command, {"reason": reason}, send, vehicle_id=vehicle_id, mission_id=mission_id
        )
        if not outcome.ok:
            self.takeovers.unaccept(vehicle_id, mode)
        return outcome

    def _plan_layers(self, orders: Sequence[FlightOrder], layers: Layers) -> set[str]:
        """Set each order's hop flag and transit layer (:func:`planner.layers.plan_layers`)
        from where its vehicle is now; the vehicles flying on a layer.

        The mission's other vehicles still flying an earlier order (a relief, a guard flying
        home, the rest of a dispatch that did not re-plan them) are placed too, pinned to the
        layer their order flies: without them a vehicle sent alone would be put on the layer
        one of them crosses, and the two could each wait for the other to clear. So are
        those holding where their order ended (a guard, a relief waiting beside one): a
        vehicle sent alone was given a hop through one (the 3-hour benchmark's run X: a
        flight home waited for "8.0 m from d1's position", failed, and landed under its
        reserve)."""
        if not orders:
            return set()
        telemetry = self.fleet.telemetry()
        entries = [self._track(order, telemetry.get(order.vehicle_id), layers) for order in orders]
        caps = [order.highest_layer for order in orders]
        given = {o.vehicle_id for o in orders}
        for vid, pilot in self._pilots.items():
            other = pilot.order
            if vid in given or other is None or pilot.state not in ("flying", "arrived"):
                continue
            if other.mission_id != orders[0].mission_id:
                continue
            t = telemetry.get(vid)
            if pilot.state == "arrived":
                if t is None or t.position is None or not t.in_air:
                    continue
                # where it holds, as it is: a point no hop may pass within the separation of
                entries.append(self._track(other, t, layers))
                caps.append(None)
                continue
            track, flat, pin = self._track(other, t, layers)
            layered = abs(other.layer_amsl_m - layers.guard_amsl_m) > 1e-6 and not other.hop
            pin = layers.nearest(other.layer_amsl_m) if layered else pin
            entries.append((track, flat and not layered, pin))
            caps.append(other.highest_layer)
        tracks = [e[0] for e in entries]
        level = [e[1] for e in entries]
        pinned = [e[2] for e in entries]
        separation = max(orders[0].min_separation_m, 1.0)
        plan = plan_layers(tracks, level, separation, max(layers.count, 1), pinned, caps)
        for order, hop, layer in zip(orders, plan.hop, plan.layer, strict=False):
            order.hop = hop
            order.layer_amsl_m = layers.altitude(layer)
        on_layer = {o.vehicle_id for o, pin in zip(orders, pinned, strict=False) if pin is not None}
        if plan.broken:
            logger.info(
                "mission %s seq %s: %d layer constraints broken (vehicles cross each other's"
                " columns); the airspace check orders them in time",
                orders[0].mission_id,
                orders[0].seq,
                plan.broken,
            )
        return on_layer

    def _track(
        self, order: FlightOrder, t: Telemetry | None, layers: Layers
    ) -> tuple[npt.NDArray[np.float64], bool, int | None]:
        """An order's track in the airspace frame from where its vehicle is, whether the
        vehicle holds at the guard altitude, and the layer it is on (None: none)."""
        cfg = self.config
        here = t.position if t is not None else None
        in_air = t is not None and t.in_air
        level, pin = False, None
        if here is None:
            waypoints = order.path
        else:
            route = route_from(order, here, cfg.arrive_tolerance_m)
            at_guard = len(route) == 1 and horizontal_m(here, route[0]) <= cfg.arrive_tolerance_m
            waypoints = [here] if at_guard else [here, *route]
            # mid-climb or mid-descent, it is where that move ends (Pilot._start_or_settle)
            end = self.vertical_destination(order.vehicle_id, here) if in_air else None
            alt = here.alt_amsl_m if end is None else end
            flat = abs(alt - layers.guard_amsl_m) <= cfg.arrive_alt_tolerance_m
            level = in_air and flat
            # in the air above the guard altitude: on (or a few metres from) a layer
            pin = layers.nearest(alt) if in_air and not flat else None
        track = np.array([self.airspace.xyz(w)[:2] for w in waypoints], dtype=float)
        return track, level, pin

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
        """Hand a vehicle back to the planner and the dispatcher. The mode it is in now is
        accepted until the service's own commands have switched it to one of theirs."""
        self.manual.discard(vehicle_id)
        self.takeovers.resume(vehicle_id)

    def _hold_reservation(self, vehicle_id: str) -> None:
        t = self.fleet.telemetry(vehicle_id)[vehicle_id]
        if t.position is not None and t.in_air:
            point = self.airspace.xyz(t.position)
            self.airspace.reserve(vehicle_id, point, point, "position")
        else:
            self.airspace.release(vehicle_id)

    async def hold_after_failure(self, order: FlightOrder, result: CommandResultPublic) -> None:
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

    def publish_vehicle(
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
        for task in list(self._background):
            task.cancel()
        if self._watch_task is not None:
            self._watch_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._watch_task
            self._watch_task = None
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
