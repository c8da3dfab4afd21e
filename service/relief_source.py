"""What the relief monitor reads, from the mission service, the fleet and the dispatcher (on the
event loop): each mission's latest plan's guards, and each of its vehicles now."""

from __future__ import annotations

import logging

import numpy as np

from fleet.manager import Fleet
from fleet.types import HealthState
from service.dispatch.dispatcher import Dispatcher
from service.dispatch.layers import transit_height_m
from service.endurance_view import battery_model
from service.errors import FieldError
from service.frames import LocalFrame
from service.missions import MissionService
from service.plan_geojson import guards_of
from service.relief_flights import ReliefFlights
from service.relief_view import ReliefMission, VehicleNow
from service.settings import Settings

logger = logging.getLogger(__name__)

__all__ = ["ReliefSource"]


class ReliefSource:
    """:class:`service.relief_monitor.ReliefMonitor`'s ``missions`` and ``vehicles``."""

    def __init__(
        self,
        missions: MissionService,
        fleet: Fleet,
        dispatcher: Dispatcher,
        settings: Settings,
        flights: ReliefFlights | None = None,
    ) -> None:
        self.service = missions
        self.fleet = fleet
        self.dispatcher = dispatcher
        self.settings = settings
        self.flights = flights
        # by mission: the latest plan read, as (seq, revision) -> its guards (a plan is parsed
        # once, not every round)
        self._cache: dict[int, ReliefMission] = {}

    def missions(self) -> list[ReliefMission]:
        """Every mission in memory with a plan (the coverage monitor's missions)."""
        out = []
        for view in self.service.coverage_views():
            cached = self._cache.get(view.mission)
            if cached is None or (cached.seq, cached.revision) != (view.seq, view.revision):
                try:
                    cached = self._load(view.mission, view.frame)
                except (FieldError, LookupError, ValueError) as exc:
                    logger.warning("relief view of a plan skipped: %s", exc,
                                   extra={"mission": view.mission})  # fmt: skip
                    continue
                if cached is None:
                    continue
                self._cache[view.mission] = cached
            out.append(cached)
        return out

    def _load(self, mission_id: int, frame: LocalFrame) -> ReliefMission | None:
        plan = self.service.latest_plan(mission_id)
        if plan is None:
            return None
        spec = self.service.get(mission_id)
        guards = guards_of(plan)
        enu = np.zeros((0, 2))
        if guards:
            lonlat = np.array([g.geometry.coordinates[:2] for g in guards], dtype=np.float64)
            enu = frame.to_enu(lonlat, field="plan").reshape(-1, 2)
        props = plan.properties
        return ReliefMission(
            mission=mission_id,
            seq=props.seq,
            revision=props.revision,
            frame=frame,
            vehicles=tuple(spec.vehicles),
            robots=spec.robots,
            altitude_m=spec.camera.altitude_m,
            transit_m=transit_height_m(spec, self.dispatcher.config),
            guards=tuple(
                (g.properties.vehicle, float(enu[i, 0]), float(enu[i, 1]))
                for i, g in enumerate(guards)
            ),
            flown=spec.auto_dispatch and self.flights is not None and self.flights.enabled,
        )

    def vehicles(self, mission: ReliefMission) -> dict[str, VehicleNow]:
        """The mission's vehicles of the fleet, now."""
        s = self.settings
        known = [v for v in mission.vehicles if v in self.fleet.specs]
        telemetry = self.fleet.telemetry()
        out = {}
        for vid in known:
            spec = self.fleet.specs[vid]
            t = telemetry[vid]
            perf = self.fleet.performance(vid)
            taken = self.dispatcher.taken_over.get(vid)
            held = None
            if self.fleet.health(vid) is HealthState.LOST:
                held = "lost"
            elif taken is not None:
                held = f"taken over: {taken.reason}"
            elif vid in self.dispatcher.manual:
                held = "under manual control"
            out[vid] = VehicleNow(
                vehicle=vid,
                telemetry=t,
                model=battery_model(
                    spec,
                    endurance_min=s.relief_endurance_min,
                    reserve_percent=s.relief_reserve_percent,
                ),
                cruise_m_s=perf.cruise_m_s,
                accel_m_s2=perf.accel_m_s2,
                takeoff_m_s=perf.takeoff_m_s,
                descent_m_s=perf.descent_m_s,
                home=t.home if t.home is not None else spec.home,
                dispatch=self.dispatcher.state_for(vid, mission.mission),
                held=held,
                sortie=self._sortie(vid, mission.mission),
            )
        return out

    def _sortie(self, vehicle: str, mission: int) -> tuple[str, str | None, float] | None:
        s = None if self.flights is None else self.flights.sortie(vehicle)
        if s is None or s.mission != mission:
            return None
        return (s.phase, s.relieves, s.since_s)
