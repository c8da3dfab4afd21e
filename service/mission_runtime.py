"""One mission in memory: its planning state, where its guards are, its parade's progress,
and how it plans a route update (the CPU-bound part of :mod:`service.missions`)."""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from planner.relocation import RelocationOptions
from service.anticipation import Anticipation, Target, flight_times_s
from service.coverage_monitor import CoverageView
from service.errors import FieldError
from service.frames import LocalFrame
from service.plan_geojson import (
    guard_positions_enu,
    guards_enu,
    guards_of,
    plan_geojson,
    plan_public,
    route_points_enu,
)
from service.planning import PlanningState, PlanResult
from service.planning_ahead import HELD_CLEAR_MARGIN_S, plan_ahead
from service.schemas import MissionPublic, PlanPublic, RouteUpdateIn
from service.store import RouteUpdateRecord

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

#: The solver method of every plan.
DEFAULT_METHOD = "l1+swap"
#: Re-plans for the guard count (a vehicle lost, back, taken over; a relief's guard given up
#: or a spare back): the guards still there keep their places (PlanningState.plan's keep).
KEEPING_TRIGGERS = frozenset({"vehicle_lost", "vehicle_back", "taken_over", "relief"})


class VehicleDirectory(Protocol):
    """What the mission service needs to know about the fleet (S2b implements it)."""

    def available(self) -> set[str]:
        """Vehicle ids healthy enough to fly now."""
        ...

    def position_lonlat_amsl(self, vehicle_id: str) -> tuple[float, float, float] | None:
        """Where the vehicle is (lon, lat, alt AMSL), or None when unknown."""
        ...

    def known(self) -> set[str]:
        """Every vehicle id of the fleet file."""
        ...

    def speeds(self, vehicle_id: str) -> tuple[float, float] | None:
        """The vehicle's cruise speed (m/s) and acceleration (m/s²), or None when unknown."""
        ...

    def takeoff_s(self, vehicle_id: str, altitude_m: float) -> float:
        """Seconds before the vehicle can fly a leg at ``altitude_m`` above the ground: its
        take-off when it is on the ground, 0 in the air (or unknown)."""
        ...


@dataclass(frozen=True)
class FleetNow:
    """A mission's available vehicles now: their ids (mission order), ``starts`` ``(V, 2)``
    ENU, ``speeds`` ``(V, 2)`` cruise m/s and acceleration m/s² (None when the directory knows
    none) and ``takeoff_s`` ``(V,)`` seconds before each can fly a leg (None with the
    speeds)."""

    vehicles: list[str]
    starts: FloatArray
    speeds: FloatArray | None
    takeoff_s: FloatArray | None


@dataclass
class MissionRuntime:
    """In-memory state of one mission; rebuilt lazily from the store after a restart."""

    spec: MissionPublic
    state: PlanningState
    positions: dict[str, FloatArray] = field(default_factory=dict)
    selection: npt.NDArray[np.int64] | None = None
    #: what the latest plan promises: its route points and their least coverage
    plan_view: CoverageView | None = None
    #: the latest plan's guards, ENU ``(k, 2)``, and their camera headings ``(k,)``, ENU rad
    guards_enu: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    guard_headings_rad: FloatArray = field(default_factory=lambda: np.zeros(0))
    #: the parade's progress as the route updates tell it (None until first needed)
    anticipation: Anticipation | None = None
    #: the candidate each vehicle's latest guard is (what it holds or flies to)
    targets: dict[str, int] = field(default_factory=dict)

    def ahead(self) -> Anticipation:
        """The mission's anticipation, started from its spec on first use."""
        if self.anticipation is None:
            spec = self.spec
            self.anticipation = Anticipation.start(
                spec.anticipation, spec.planned_route_enu(self.state.frame)
            )
        return self.anticipation

    @classmethod
    def rebuilt(
        cls,
        spec: MissionPublic,
        updates: Sequence[RouteUpdateRecord],
        latest: PlanPublic | None,
    ) -> MissionRuntime:
        """A mission's state as it was after its stored route updates (``updates`` in seq
        order) and its latest plan: the same candidates (and ids), the parade's progress as it
        was told (a CPU-bound build: call it in a worker thread)."""
        state = rebuilt_state(spec, [u.body for u in updates])
        runtime = cls(spec=spec, state=state)
        ahead = runtime.ahead()
        for update in updates:
            body = RouteUpdateIn.model_validate_json(update.body)
            with contextlib.suppress(FieldError):
                ahead = ahead.observe(
                    body.properties.timestamp,
                    body.to_enu(state.frame),
                    update.received_at.timestamp(),
                )
        runtime.anticipation = ahead
        if latest is not None:
            runtime.remember(latest)
        return runtime

    def remember(self, plan: PlanPublic) -> None:
        """Take in a stored plan: where its guards are, its selection, what it promises."""
        frame = self.state.frame
        self.positions.update(guard_positions_enu(plan, frame))
        self.guards_enu = guards_enu(plan, frame)
        guards = guards_of(plan)
        indices = [g.properties.candidate for g in guards]
        if indices and all(i is not None for i in indices):
            self.selection = np.array(indices, dtype=np.int64)
        self.targets = {
            g.properties.vehicle: int(g.properties.candidate)
            for g in guards
            if g.properties.candidate is not None and g.properties.vehicle is not None
        }
        props = plan.properties
        self.guard_headings_rad = np.pi / 2 - np.radians(
            np.array([g.properties.heading_deg for g in guards], dtype=np.float64)
        )
        self.plan_view = CoverageView(
            mission=props.mission,
            seq=props.seq,
            revision=props.revision,
            scene=self.state.scene,
            camera=self.state.camera,
            frame=frame,
            points=route_points_enu(plan, frame),
            planned_min=float(props.min_coverage),
            vehicles=tuple(self.spec.vehicles),
            ground_amsl_m=self.spec.origin.ground_alt_amsl_m,
        )

    def coverage_view(self, wall_s: float) -> CoverageView | None:
        """What the coverage monitor compares the vehicles with at ``wall_s``: the latest
        plan's view, its points where the parade is then when the route updates are timed
        (:meth:`service.anticipation.Anticipation.now_route`) and the plan's guards to say what
        it promised of them; the plan's own route where they are not, or where that route
        cannot be sampled (a prediction into a building)."""
        view = self.plan_view
        if view is None or self.anticipation is None:
            return view
        route = self.anticipation.now_route(wall_s)
        if route is None or len(route) < 2:
            return view
        try:
            _, points = self.state.route_points(route)
        except FieldError:
            return view
        return replace(
            view, points=points, guards=self.guards_enu, guard_headings_rad=self.guard_headings_rad
        )

    def fleet_now(self, directory: VehicleDirectory | None) -> FleetNow:
        """The available mission vehicles now (:class:`FleetNow`); without a directory every
        mission vehicle, where its last guard was."""
        spec = self.spec
        frame: LocalFrame = self.state.frame
        if directory is None:
            vehicles = list(spec.vehicles)
        else:
            available = directory.available()
            vehicles = [v for v in spec.vehicles if v in available]
        starts = np.zeros((len(vehicles), 2))
        for i, vehicle in enumerate(vehicles):
            where = None
            if directory is not None:
                position = directory.position_lonlat_amsl(vehicle)
                if position is not None:
                    try:
                        where = frame.to_enu(np.array(position[:2]), field="position")
                    except FieldError as exc:
                        logger.warning(
                            "vehicle position ignored: %s", exc.reason, extra={"vehicle": vehicle}
                        )
            if where is None:
                where = self.positions.get(vehicle)
            if where is not None:
                starts[i] = where
        known = [None if directory is None else directory.speeds(v) for v in vehicles]
        speeds = takeoff = None
        if directory is not None and vehicles and all(k is not None for k in known):
            speeds = np.array(known, dtype=np.float64)
            altitude = spec.camera.altitude_m
            takeoff = np.array([directory.takeoff_s(v, altitude) for v in vehicles])
        return FleetNow(vehicles, starts, speeds, takeoff)

    def plan(
        self,
        body: RouteUpdateIn,
        mission_id: int,
        trigger: str,
        fleet: FleetNow,
        ahead: Anticipation,
        time_limit_s: float,
        wall_s: float | None = None,
    ) -> tuple[dict[str, Any], PlanPublic, PlanningState, Anticipation]:
        """Plan for ``fleet``'s vehicles what ``ahead`` says the parade needs: the union ahead
        of it, or ``body``'s route as posted (a re-plan for the guard count,
        :data:`KEEPING_TRIGGERS`, keeping the guards still there). Returns the plan as
        JSON-ready data (to store), as the validated model (revision 0), the planning state it
        was made with (this one's, or one with candidates appended for new ground) and the
        anticipation after it (its next lead); the caller keeps both once the plan is stored.
        ``wall_s``: the service's clock now (default ``time.time()``; a simulation's own).
        """
        wall = time.time() if wall_s is None else wall_s
        posted = body.to_enu(self.state.frame)
        target = ahead.target(posted, wall)
        try:
            if target.mode == "ahead":
                result, state = self._planned_ahead(target, fleet, time_limit_s, ahead.rate)
            else:
                keep = self.targets if trigger in KEEPING_TRIGGERS else None
                result, state = self._planned(target.route, fleet, time_limit_s, keep)
        except FieldError as exc:
            if target.mode == "reactive":
                raise
            # a predicted stretch the planner refuses (through a building, say): as posted
            logger.info(
                "predicted stretch not planned (%s): the posted route is",
                exc.reason,
                extra={"mission": mission_id},
            )
            target = Target.reactive(posted, target.from_t)
            result, state = self._planned(posted, fleet, time_limit_s)
        data = plan_geojson(
            result,
            state.frame,
            mission=mission_id,
            seq=body.seq,
            altitude_m=self.spec.camera.altitude_m,
            trigger=trigger,
            planned_for=target.public(),
            on_station_at=target.on_station_at(result.arrival_s),
        )
        speeds = fleet.speeds
        known = (
            {}
            if speeds is None
            else {
                v: (float(row[0]), float(row[1]))
                for v, row in zip(fleet.vehicles, speeds, strict=True)
            }
        )
        flights = flight_times_s(result.vehicles, result.flight_m, known)
        return data, plan_public(data), state, ahead.planned(wall, flights)

    def _planned(
        self,
        route_enu: FloatArray,
        fleet: FleetNow,
        time_limit_s: float,
        keep: Mapping[str, int] | None = None,
    ) -> tuple[PlanResult, PlanningState]:
        route, points = self.state.route_points(route_enu)
        state = self.state.extended(route, points) or self.state
        robots = min(self.spec.robots, len(fleet.vehicles))
        result = state.plan(
            route,
            fleet.vehicles,
            fleet.starts,
            robots,
            warm_start=self.selection,
            method=DEFAULT_METHOD,
            time_limit_s=time_limit_s,
            speeds=fleet.speeds,
            takeoff_s=fleet.takeoff_s,
            keep=keep,
        )
        return result, state

    def _planned_ahead(
        self,
        target: Target,
        fleet: FleetNow,
        time_limit_s: float,
        rate: float,
    ) -> tuple[PlanResult, PlanningState]:
        route, points = self.state.route_points(target.route)
        state = self.state.extended(route, points) or self.state
        robots = min(self.spec.robots, len(fleet.vehicles))
        result = plan_ahead(
            state,
            route,
            target.offsets_s,
            target.spans_m,
            fleet.vehicles,
            fleet.starts,
            robots,
            current=self.targets,
            speeds=fleet.speeds,
            takeoff_s=fleet.takeoff_s,
            rate=rate,
            warm_start=self.selection,
            method=DEFAULT_METHOD,
            time_limit_s=time_limit_s,
            options=RelocationOptions(move_cost=self.spec.anticipation.move_cost),
            held_clear_s=held_clear_s(self.spec.anticipation.replan_s),
        )
        return result, state


def held_clear_s(replan_s: float) -> float | None:
    """How long a guard's spot must stay clear of the parade for its drone to keep it: until
    the next predicted re-plan and :data:`HELD_CLEAR_MARGIN_S` more; without predicted
    re-plans (``replan_s`` 0) the next plan may be a route update's, whenever that comes, so
    the whole horizon (None)."""
    return replan_s + HELD_CLEAR_MARGIN_S if replan_s > 0 else None


def rebuilt_state(spec: MissionPublic, updates: Sequence[str]) -> PlanningState:
    """A mission's planning state as it was after its stored route updates: built from the
    spec, then extended by each update in seq order exactly as when it was planned, so the
    candidates (and their ids) are the same."""
    state = PlanningState(spec, spec.candidates)
    for text in updates:
        body = RouteUpdateIn.model_validate_json(text)
        try:
            route, points = state.route_points(body.to_enu(state.frame))
            state = state.extended(route, points) or state
        except FieldError:  # stored by an older version with other limits: nothing to place
            continue
    return state
