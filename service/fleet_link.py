"""The fleet inside the service: connect at startup, watch health, re-plan and dispatch.

:func:`fleet_extension` is a lifespan extension (see :data:`service.app.Extension`): it loads
the fleet file (``settings.fleet_file``; none = an empty fleet), builds the
:class:`fleet.manager.Fleet` with MAVSDK adapters on one :class:`fleet.mavsdk_hub.MavsdkHub`,
connects every vehicle (one that does not answer stays ``lost`` until it does), runs the
watchdog, and puts a :class:`FleetLink` on ``app.state.fleet_link``: the fleet, the
:class:`service.dispatch.dispatcher.Dispatcher`, the :class:`service.events.EventBus` and the
:class:`FleetDirectory` (the mission service's :class:`service.missions.VehicleDirectory`).

:func:`coupling_extension` runs after the mission service's extension and joins the two:

* every stored plan is published as a ``plan`` event and, when its mission has
  ``auto_dispatch``, dispatched (as a task: the route update answers without waiting for the
  vehicles);
* a vehicle the watchdog marks lost, or one coming back after being lost, makes every mission
  using it with a route re-plan its latest route (``MissionService.replan``, trigger
  ``vehicle_lost`` / ``vehicle_back``; the mission then plans with the vehicles available),
  then dispatch when ``auto_dispatch``. A ``replan`` event says which vehicle caused it and
  what came of it. When the planner fails, the mission's vehicles hold where they are and a
  ``planner_error`` event says why; nothing here ever raises into the watchdog.
* telemetry snapshots of every vehicle are published about twice a second while someone
  listens, and every watchdog transition as a ``health`` event;
* the realized coverage (:mod:`service.coverage_monitor`) and the relief schedule
  (:mod:`service.relief_monitor`) are kept live in the background, and the reliefs flown
  (:mod:`service.relief_flights`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from functools import partial
from typing import Any

from fastapi import FastAPI

from fleet.fleetfile import load_fleet_file
from fleet.health import HealthConfig
from fleet.manager import Fleet
from fleet.mavsdk_adapter import MavsdkVehicle
from fleet.mavsdk_hub import MavsdkHub
from fleet.types import GeoPosition, HealthEvent, HealthState
from service.background import background
from service.coverage_monitor import MONITOR_ATTR, CoverageMonitor
from service.dispatch.config import DispatchConfig
from service.dispatch.dispatcher import Dispatcher
from service.dispatch.takeover import Takeover
from service.events import EventBus, EventKind
from service.missions import STATE_ATTR, MissionService
from service.relief_flights import ATTR as FLIGHTS_ATTR
from service.relief_flights import ReliefFlights
from service.relief_monitor import MONITOR_ATTR as RELIEF_ATTR
from service.relief_monitor import ReliefMonitor
from service.relief_source import ReliefSource
from service.relief_view import vertical_times_s
from service.schemas import (
    DispatchPublic,
    MissionPublic,
    PlanPublic,
    VehicleControl,
    VehiclePublic,
)
from service.settings import Settings

logger = logging.getLogger(__name__)

#: Where the link sits on ``app.state``.
LINK_ATTR = "fleet_link"


@dataclass(frozen=True)
class FleetOptions:
    """How the service runs its fleet (defaults are for real vehicles).

    Parameters
    ----------
    health
        Watchdog thresholds.
    dispatch
        Dispatch tolerances and limits.
    connect_timeout_s
        How long startup waits for the vehicles (those not connected stay lost).
    command_timeout_s
        The adapters' deadline per command, retries included.
    telemetry_period_s
        Period of the ``telemetry`` events.
    """

    health: HealthConfig = field(default_factory=HealthConfig)
    dispatch: DispatchConfig = field(default_factory=DispatchConfig)
    connect_timeout_s: float = 30.0
    command_timeout_s: float = 8.0
    telemetry_period_s: float = 0.5


class FleetDirectory:
    """:class:`service.missions.VehicleDirectory` over a :class:`Fleet`."""

    def __init__(self, fleet: Fleet, manual: set[str] | None = None) -> None:
        self.fleet = fleet
        self.manual = manual if manual is not None else set()
        #: vehicles a relief flight holds (:meth:`service.relief_flights.ReliefFlights.busy`)
        self.busy: Callable[[], set[str]] = set

    def known(self) -> set[str]:
        return set(self.fleet.vehicle_ids)

    def available(self) -> set[str]:
        """Vehicles the watchdog does not hold lost (connected or degraded), less those an
        operator has taken under manual control and those in a relief flight (a tired guard
        going home, a relief on its way to a guard)."""
        busy = self.busy()
        return {
            v
            for v in self.fleet.vehicle_ids
            if self.fleet.health(v) is not HealthState.LOST
            and v not in self.manual
            and v not in busy
        }

    def speeds(self, vehicle_id: str) -> tuple[float, float] | None:
        if vehicle_id not in self.fleet.specs:
            return None
        perf = self.fleet.performance(vehicle_id)
        return perf.cruise_m_s, perf.accel_m_s2

    def takeoff_s(self, vehicle_id: str, altitude_m: float) -> float:
        if vehicle_id not in self.fleet.specs:
            return 0.0
        if self.fleet.telemetry(vehicle_id)[vehicle_id].in_air:
            return 0.0
        perf = self.fleet.performance(vehicle_id)
        # the relief schedule's take-off (one model): armed, then the climb to the guard
        return vertical_times_s(altitude_m, None, [(perf.takeoff_m_s, perf.descent_m_s)])[0]

    def position_lonlat_amsl(self, vehicle_id: str) -> tuple[float, float, float] | None:
        if vehicle_id not in self.fleet.specs:
            return None
        position = self.fleet.telemetry(vehicle_id)[vehicle_id].position
        return None if position is None else (position.lon, position.lat, position.alt_amsl_m)


class FleetLink:
    """The fleet, its dispatcher and event bus, and the reactions to health changes."""

    def __init__(
        self, fleet: Fleet, dispatcher: Dispatcher, bus: EventBus, options: FleetOptions
    ) -> None:
        self.fleet = fleet
        self.dispatcher = dispatcher
        self.bus = bus
        self.options = options
        self.directory = FleetDirectory(fleet, dispatcher.manual)
        self.missions: MissionService | None = None
        self._seen_alive: set[str] = set()
        self._dispatched: set[tuple[int, int, int]] = set()
        self._tasks: set[asyncio.Task[Any]] = set()
        self._replan_locks: dict[int, asyncio.Lock] = {}
        # missions whose operator dispatch is re-planning now: that plan is flown by the
        # operator's call, so auto-dispatch must not pre-empt it
        self._explicit: set[int] = set()

    # -- vehicles -----------------------------------------------------------------------

    def vehicles(self) -> list[VehiclePublic]:
        telemetry = self.fleet.telemetry()
        out = []
        for vid, t in telemetry.items():
            taken = self.dispatcher.taken_over.get(vid)
            control: VehicleControl = "service"
            if taken is not None:
                control = "taken_over"
            elif vid in self.dispatcher.manual:
                control = "manual"
            out.append(
                VehiclePublic.from_telemetry(
                    t,
                    self.fleet.adapter(vid).autopilot,
                    control,
                    None if taken is None else taken.reason,
                )
            )
        return out

    def on_takeover(self, event: Takeover) -> None:
        """Dispatcher hook (on the loop): re-plan the missions the vehicle served."""
        vid = event.vehicle_id
        self.spawn(self.vehicle_changed(vid, "taken_over"), f"replan-taken-{vid}")

    # -- tasks --------------------------------------------------------------------------

    def spawn(self, coro: Any, name: str) -> asyncio.Task[Any]:
        task: asyncio.Task[Any] = asyncio.get_running_loop().create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    async def close(self) -> None:
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    async def telemetry_loop(self) -> None:
        while True:
            await asyncio.sleep(self.options.telemetry_period_s)
            if self.bus.subscribers:
                try:
                    data = [v.model_dump(mode="json") for v in self.vehicles()]
                except Exception:  # pragma: no cover - telemetry must not stop the loop
                    logger.exception("telemetry snapshot failed")
                    continue
                self.bus.publish(EventKind.TELEMETRY, {"vehicles": data})

    # -- plans and dispatch -------------------------------------------------------------

    def _mission(self, mission_id: int) -> MissionPublic | None:
        if self.missions is None:
            return None
        try:
            return self.missions.get(mission_id)
        except Exception:
            return None

    async def on_plan(self, plan: PlanPublic) -> None:
        """Plan listener: publish it, and dispatch it (as a task) when ``auto_dispatch``."""
        props = plan.properties
        self.bus.publish(EventKind.PLAN, props.model_dump(mode="json"), mission=props.mission)
        mission = self._mission(props.mission)
        if mission is not None and mission.auto_dispatch and mission.id not in self._explicit:
            self._mark_dispatched(plan)
            self.spawn(self._dispatch_quietly(mission, plan), f"dispatch-{props.mission}")

    def _mark_dispatched(self, plan: PlanPublic) -> None:
        props = plan.properties
        if len(self._dispatched) > 10_000:  # only recent plans are ever re-planned
            self._dispatched.clear()
        self._dispatched.add((props.mission, props.seq, props.revision))

    async def dispatch(self, mission: MissionPublic, plan: PlanPublic) -> DispatchPublic:
        """Send ``plan`` (``POST .../dispatch`` and re-plans); a result per vehicle."""
        self._mark_dispatched(plan)
        return await self.dispatcher.dispatch(mission, plan)

    async def dispatch_latest(self, mission: MissionPublic) -> DispatchPublic | None:
        """An operator's dispatch: hand the mission's vehicles under manual control back,
        re-plan with them if there were any, and fly the latest plan (None: no plan)."""
        assert self.missions is not None
        plan = self.missions.latest_plan(mission.id)
        manual = [v for v in mission.vehicles if v in self.dispatcher.manual]
        if manual and plan is not None:
            for vehicle_id in manual:
                self.dispatcher.resume(vehicle_id)
            self._explicit.add(mission.id)
            try:
                replanned = await self.missions.replan(mission.id, trigger="manual")
            finally:
                self._explicit.discard(mission.id)
            plan = replanned if replanned is not None else plan
        return None if plan is None else await self.dispatch(mission, plan)

    async def _dispatch_quietly(self, mission: MissionPublic, plan: PlanPublic) -> None:
        try:
            await self.dispatcher.dispatch(mission, plan)
        except Exception as exc:
            logger.exception("dispatch failed", extra={"mission": mission.id})
            self.bus.publish(
                EventKind.PLANNER_ERROR,
                {"stage": "dispatch", "error": str(exc), "error_type": type(exc).__name__},
                mission=mission.id,
            )

    # -- health -------------------------------------------------------------------------

    def on_health(self, event: HealthEvent) -> None:
        """Watchdog callback (sync, on the loop): publish, and re-plan on lost / back."""
        self.bus.publish(
            EventKind.HEALTH,
            {
                "previous": event.previous.value,
                "current": event.current.value,
                "reason": event.reason,
            },
            vehicle=event.vehicle_id,
        )
        vid = event.vehicle_id
        if event.current is HealthState.LOST and event.previous is not HealthState.LOST:
            self.spawn(self.vehicle_changed(vid, "vehicle_lost"), f"replan-lost-{vid}")
        elif event.previous is HealthState.LOST and vid in self._seen_alive:
            self.spawn(self.vehicle_changed(vid, "vehicle_back"), f"replan-back-{vid}")
        if event.current is not HealthState.LOST:
            self._seen_alive.add(vid)

    async def vehicle_changed(self, vehicle_id: str, trigger: str) -> None:
        """Re-plan (and dispatch) every mission with a route that uses ``vehicle_id``."""
        if self.missions is None:
            return
        try:
            missions = [
                m
                for m in self.missions.missions()
                if vehicle_id in m.vehicles and m.latest_seq is not None
            ]
        except Exception:
            logger.exception("listing missions for a re-plan failed")
            return
        for mission in missions:
            lock = self._replan_locks.setdefault(mission.id, asyncio.Lock())
            async with lock:
                await self._replan(mission, vehicle_id, trigger)

    async def _replan(self, mission: MissionPublic, vehicle_id: str, trigger: str) -> None:
        assert self.missions is not None
        data: dict[str, Any] = {"trigger": trigger, "cause": f"{trigger}:{vehicle_id}"}
        try:
            plan = await self.missions.replan(mission.id, trigger=trigger)
            error = None if plan is not None else "the planner failed (see the service log)"
        except Exception as exc:  # replan logs and returns None; this is a backstop
            plan, error = None, f"{type(exc).__name__}: {exc}"
        if plan is None:
            held = await self.dispatcher.hold_vehicles(
                mission.vehicles,
                mission_id=mission.id,
                reason=f"re-plan after {data['cause']} failed",
            )
            data.update(
                ok=False,
                error=error,
                held=[r.model_dump(mode="json") for r in held],
            )
            self.bus.publish(EventKind.PLANNER_ERROR, data, mission=mission.id, vehicle=vehicle_id)
            self.bus.publish(EventKind.REPLAN, data, mission=mission.id, vehicle=vehicle_id)
            return
        props = plan.properties
        data.update(
            ok=True,
            seq=props.seq,
            revision=props.revision,
            robots=props.robots,
            vehicles=sorted(props.paths)
            or [f.properties.vehicle for f in plan.features if f.properties.kind == "guard"],
            min_coverage=props.min_coverage,
            dispatched=False,
        )
        key = (props.mission, props.seq, props.revision)
        if mission.auto_dispatch:
            if key in self._dispatched:
                data["dispatched"] = True  # the plan listener sent it already
            else:
                answer = await self.dispatch(mission, plan)
                data.update(dispatched=True, accepted=answer.accepted, total=answer.total)
        self.bus.publish(EventKind.REPLAN, data, mission=mission.id, vehicle=vehicle_id)


def link_of(app: FastAPI) -> FleetLink:
    link = getattr(app.state, LINK_ATTR, None)
    if not isinstance(link, FleetLink):
        from service.errors import ServiceError

        raise ServiceError("app.state.fleet_link is not set: was the fleet extension run?")
    return link


def fleet_extension(
    options: FleetOptions | None = None,
) -> Callable[[FastAPI], contextlib.AbstractAsyncContextManager[None]]:
    """The lifespan extension starting the fleet (module docstring)."""
    opts = options if options is not None else FleetOptions()

    @asynccontextmanager
    async def run(app: FastAPI) -> AsyncIterator[None]:
        settings: Settings = app.state.settings
        specs = [] if settings.fleet_file is None else load_fleet_file(settings.fleet_file)
        hub = MavsdkHub(max_vehicles=max(1, len(specs)))
        bus = EventBus()
        fleet = Fleet(
            specs,
            partial(MavsdkVehicle, hub, command_timeout_s=opts.command_timeout_s),
            health=opts.health,
        )
        dispatcher = Dispatcher(
            fleet, app.state.store, bus, opts.dispatch, metrics=app.state.metrics
        )
        link = FleetLink(fleet, dispatcher, bus, opts)
        dispatcher.takeovers.on_takeover = link.on_takeover
        remove = fleet.on_health_event(link.on_health)
        app.state.events = bus
        setattr(app.state, LINK_ATTR, link)
        try:
            outcomes = await fleet.connect(opts.connect_timeout_s)
            for vid, outcome in outcomes.items():
                if not outcome.ok:
                    logger.warning(
                        "%s not connected: %s", vid, outcome.error, extra={"vehicle_id": vid}
                    )
            link.spawn(link.telemetry_loop(), "telemetry-events")
            dispatcher.start_watch()
            yield
        finally:
            remove()
            await link.close()
            # the missions end with the service: their fences and speeds come off the vehicles
            await dispatcher.limits.clear()
            await dispatcher.close()
            await fleet.close()
            hub.close()
            setattr(app.state, LINK_ATTR, None)
            app.state.events = None

    return run


def relief_monitor(
    app: FastAPI, link: FleetLink, service: MissionService
) -> tuple[ReliefMonitor, ReliefFlights]:
    """The relief schedule's monitor (:mod:`service.relief_monitor`) over the mission service
    and the fleet, and what flies it (:mod:`service.relief_flights`)."""
    settings: Settings = app.state.settings

    def flight(mission: int, vehicle: str, data: dict[str, Any]) -> None:
        link.bus.publish(EventKind.RELIEF_FLIGHT, data, mission=mission, vehicle=vehicle)

    flights = ReliefFlights(
        service,
        link.dispatcher,
        flight,
        overlap_s=settings.relief_overlap_s,
        margin_s=settings.relief_margin_s,
        period_s=settings.relief_period_s,
        enabled=settings.relief_fly,
    )
    link.directory.busy = link.dispatcher.busy = flights.busy
    source = ReliefSource(service, link.fleet, link.dispatcher, settings, flights)

    def publish(mission: int, data: dict[str, Any]) -> None:
        link.bus.publish(EventKind.RELIEF, data, mission=mission)

    monitor = ReliefMonitor(
        source.missions,
        source.vehicles,
        app.state.metrics,
        publish,
        horizon_s=settings.relief_horizon_min * 60.0,
        swap_s=settings.relief_swap_min * 60.0,
        overlap_s=settings.relief_overlap_s,
        margin_s=settings.relief_margin_s,
        stagger_s=settings.relief_stagger_s,
        period_s=settings.relief_period_s,
        on_schedule=flights.step,
    )
    return monitor, flights


@asynccontextmanager
async def coupling_extension(app: FastAPI) -> AsyncIterator[None]:
    """Joins the mission service (entered before) and the fleet link (module docstring)."""
    link = link_of(app)
    service = getattr(app.state, STATE_ATTR, None)
    if not isinstance(service, MissionService):
        raise RuntimeError("coupling_extension needs the mission extension before it")
    link.missions = service
    service.add_plan_listener(link.on_plan)

    def watch_yaw(mission: int, here: GeoPosition) -> float | None:
        return service.watch_yaw(mission, here.lon, here.lat, here.alt_amsl_m)

    link.dispatcher.watch_yaw = watch_yaw

    def publish(mission: int, data: dict[str, Any]) -> None:
        link.bus.publish(EventKind.COVERAGE, data, mission=mission)

    monitor = CoverageMonitor(
        service.coverage_views, link.fleet.telemetry, app.state.store, app.state.metrics, publish
    )
    setattr(app.state, MONITOR_ATTR, monitor)
    reliefs, flights = relief_monitor(app, link, service)
    setattr(app.state, RELIEF_ATTR, reliefs)
    setattr(app.state, FLIGHTS_ATTR, flights)
    try:
        async with (
            background(monitor.run(), "realized-coverage"),
            background(reliefs.run(), "relief-view"),
        ):
            yield
    finally:
        monitor.flush()
        await flights.close()
        link.directory.busy = link.dispatcher.busy = set
        link.dispatcher.watch_yaw = None
        setattr(app.state, MONITOR_ATTR, None)
        setattr(app.state, RELIEF_ATTR, None)
        setattr(app.state, FLIGHTS_ATTR, None)
        with contextlib.suppress(ValueError):
            service.remove_plan_listener(link.on_plan)
        link.missions = None
