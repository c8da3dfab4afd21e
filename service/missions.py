"""The mission service: missions, route updates and plans, over the store and the planner.

:class:`MissionService` is what the API routes and the fleet coupling call:

* :meth:`~MissionService.create` validates that a mission is plannable (its planning state is
  built right away, so a scene without free space is a 422 and nothing is stored) and that
  its vehicles are in the fleet, then stores it;
* :meth:`~MissionService.update_route` classifies the update's ``seq`` (replay: the stored
  plan back; stale or reused with another body: 409), plans it in a worker thread, stores the
  update *as received* and its plan in one transaction, then calls the plan listeners;
* :meth:`~MissionService.replan` re-plans the latest route with the vehicles available now and
  stores the plan as the next revision of that ``seq``; it never raises for a planner failure
  (it logs and returns ``None``).

Updates of one mission are serialized by an ``asyncio.Lock`` (so ``seq`` order holds and the
planning state is used by one thread at a time); missions plan in parallel.

Vehicles
--------
A plan uses only the vehicles available now: ``robots = min(mission.robots, available)``,
where available = the mission's vehicles the :class:`VehicleDirectory` reports healthy (in
the mission's order). With no vehicle available the plan has no guards (coverage 0
everywhere) and is stored like any other, so a later re-plan can follow it. Without a
directory (tests, no fleet) every mission vehicle is available. A vehicle starts from the
position the directory reports, else from its guard in the last plan that gave it one, else
from the mission origin.

Nothing is half-applied: planning works on copies, the in-memory per-mission state (last
positions and selection) changes only after the store has committed, and the sight cache is
a pure memo (a rejected update leaves at most cached rays behind, which change no result).
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections import OrderedDict
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager
from typing import Any

import numpy as np
import numpy.typing as npt
from fastapi import FastAPI

from service.actor import actor_name
from service.anticipation import Anticipation
from service.background import background
from service.coverage_monitor import CoverageView
from service.errors import ConflictError, FieldError, ServiceError, UnavailableError
from service.metrics import Metrics
from service.mission_runtime import DEFAULT_METHOD, MissionRuntime, VehicleDirectory
from service.plan_geojson import handed_over, plan_public
from service.planning import PlanningState
from service.schemas import PLAN_TRIGGERS, MissionCreate, MissionPublic, PlanPublic, RouteUpdateIn
from service.settings import Settings
from service.store import (
    MissionRecord,
    SeqConflictError,
    SeqStatus,
    Store,
    UnknownMissionError,
    body_hash,
)
from service.transit_yaw import watch_yaw_deg

# the planning constants and the vehicle directory are part of this module's interface
__all__ = [
    "DEFAULT_METHOD",
    "STATE_ATTR",
    "MissionService",
    "VehicleDirectory",
    "mission_extension",
    "mission_public",
    "mission_service_of",
]

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
PlanListener = Callable[[PlanPublic], Awaitable[None]]
#: An app extension (same shape as :data:`service.app.Extension`).
Extension = Callable[[FastAPI], AbstractAsyncContextManager[None]]

#: Where the service sits on ``app.state``.
STATE_ATTR = "mission_service"
#: Missions whose planning state (candidates, sight cache, graphs: up to ~100 MB each at
#: large ``n``) is kept in memory; the least recently used beyond this is rebuilt on demand.
MAX_RESIDENT_MISSIONS = 16


def mission_public(record: MissionRecord) -> MissionPublic:
    """The API view of a stored mission (its spec, id, creation time and latest seq)."""
    return MissionPublic.model_validate(
        {
            **record.spec,
            "id": record.id,
            "created_at": record.created_at,
            "latest_seq": record.latest_seq,
        }
    )


#: Longest and shortest wall seconds between checks for a due predicted re-plan.
PREDICT_POLL_S = 1.0
MIN_PREDICT_POLL_S = 0.05


def _mission_key(mission_id: int | str) -> int:
    try:
        key = int(mission_id)
    except (TypeError, ValueError):
        raise UnknownMissionError(0) from None
    if key < 1:
        raise UnknownMissionError(key)
    return key


class MissionService:
    """Missions, route updates and plans (see the module docstring).

    Parameters
    ----------
    store
        The open database.
    settings
        Service settings (candidate default, mission limit, planner time limit).
    vehicles
        The fleet, or None: every mission vehicle is then available.
    metrics
        Where to count route updates and plans (a private registry if None).
    """

    def __init__(
        self,
        store: Store,
        settings: Settings,
        *,
        vehicles: VehicleDirectory | None = None,
        metrics: Metrics | None = None,
    ) -> None:
        self.store = store
        self.settings = settings
        self.vehicles = vehicles
        self.metrics = metrics if metrics is not None else Metrics()
        self._runtimes: OrderedDict[int, MissionRuntime] = OrderedDict()
        self._public: OrderedDict[int, MissionPublic] = OrderedDict()
        self._locks: dict[int, asyncio.Lock] = {}
        self._listeners: list[PlanListener] = []

    # -- listeners ------------------------------------------------------------------------

    def add_plan_listener(self, listener: PlanListener) -> None:
        """Call ``listener(plan)`` after every stored plan (route update or re-plan).

        Listeners run in order on the event loop, awaited before the route update answers:
        keep them quick (schedule long work as a task). An exception is logged and ignored.
        """
        self._listeners.append(listener)

    def remove_plan_listener(self, listener: PlanListener) -> None:
        self._listeners.remove(listener)

    async def _notify(self, plan: PlanPublic) -> None:
        for listener in list(self._listeners):
            try:
                await listener(plan)
            except Exception:
                logger.exception("plan listener failed", extra={"mission": plan.properties.mission})

    # -- missions -------------------------------------------------------------------------

    async def create(self, body: MissionCreate) -> MissionPublic:
        """Validate and store a mission; ``candidates`` defaults to the service's setting.

        Raises
        ------
        ConflictError
            The service already holds ``settings.max_missions`` missions.
        FieldError
            Unknown vehicle (``body.vehicles.<i>``), fewer candidates than robots, or a spec
            the planner cannot use (named field).
        """
        settings = self.settings
        if self.store.count_missions() >= settings.max_missions:
            raise ConflictError(
                "body", f"the service holds {settings.max_missions} missions already"
            )
        candidates = body.candidates if body.candidates is not None else settings.default_candidates
        if candidates < body.robots:
            raise FieldError(
                "body.candidates",
                f"the default of {candidates} candidates is below {body.robots} robots; give more",
            )
        if self.vehicles is not None:
            known = self.vehicles.known()
            for i, vehicle in enumerate(body.vehicles):
                if vehicle not in known:
                    raise FieldError(
                        f"body.vehicles.{i}", f"vehicle {vehicle!r} is not in the fleet"
                    )
        state = await asyncio.to_thread(PlanningState, body, candidates)
        spec = body.model_dump(mode="json")
        spec["candidates"] = candidates
        record = self.store.create_mission(body.name, spec, actor=actor_name())
        public = mission_public(record)
        self._public[record.id] = public
        self._keep(record.id, MissionRuntime(spec=public, state=state))
        logger.info(
            "mission planning state built in %.0f ms (%d candidates)",
            state.setup_s * 1000.0,
            state.n,
            extra={"mission": record.id},
        )
        return public

    def missions(self) -> list[MissionPublic]:
        """Every stored mission, by id."""
        out: list[MissionPublic] = []
        page = 1000
        while True:
            records = self.store.list_missions(limit=page, offset=len(out))
            out.extend(mission_public(r) for r in records)
            if len(records) < page:
                return out

    def get(self, mission_id: int | str) -> MissionPublic:
        """One mission (404 if unknown).

        A mission's spec never changes once stored, and a real city's takes a quarter of a
        second to read and validate: it is validated once and kept (a few missions), only
        ``latest_seq`` read anew.
        """
        key = _mission_key(mission_id)
        cached = self._public.get(key)
        if cached is None:
            cached = mission_public(self.store.require_mission(key))
            self._public[key] = cached
            while len(self._public) > MAX_RESIDENT_MISSIONS:
                self._public.popitem(last=False)
            return cached
        self._public.move_to_end(key)
        return cached.model_copy(update={"latest_seq": self.store.latest_seq(key)})

    def _lock(self, mission_id: int) -> asyncio.Lock:
        lock = self._locks.get(mission_id)
        if lock is None:
            lock = self._locks[mission_id] = asyncio.Lock()
        return lock

    async def _runtime(self, mission_id: int) -> MissionRuntime:
        """The mission's in-memory state, built from the store on first use (call locked)."""
        runtime = self._runtimes.get(mission_id)
        if runtime is not None:
            self._runtimes.move_to_end(mission_id)
            return runtime
        record = self.store.require_mission(mission_id)
        spec = mission_public(record)
        stored = self.store.route_updates(mission_id)
        latest = self.store.latest_plan(mission_id)
        plan = None if latest is None else plan_public(latest.geojson)
        runtime = await asyncio.to_thread(MissionRuntime.rebuilt, spec, stored, plan)
        self._keep(mission_id, runtime)
        logger.info("mission planning state rebuilt", extra={"mission": mission_id})
        return runtime

    def _keep(self, mission_id: int, runtime: MissionRuntime) -> None:
        """Hold a mission's state in memory, dropping the least recently used beyond
        :data:`MAX_RESIDENT_MISSIONS` (rebuilt identically from the store when needed)."""
        self._runtimes[mission_id] = runtime
        self._runtimes.move_to_end(mission_id)
        while len(self._runtimes) > MAX_RESIDENT_MISSIONS:
            dropped, _ = self._runtimes.popitem(last=False)
            logger.info("mission planning state dropped from memory", extra={"mission": dropped})

    def resident(self) -> list[int]:
        """Ids of the missions whose planning state is in memory, least recently used first."""
        return list(self._runtimes)

    async def planning_state(self, mission_id: int | str) -> PlanningState:
        """The mission's planning state (built from the stored spec if not in memory)."""
        key = _mission_key(mission_id)
        async with self._lock(key):
            return (await self._runtime(key)).state

    def predictions_due(self, wall_s: float) -> list[int]:
        """Missions in memory whose anticipation wants a predicted re-plan at ``wall_s``."""
        return [
            key
            for key, r in self._runtimes.items()
            if r.anticipation is not None and r.anticipation.replan_due(wall_s)
        ]

    async def anticipate(self, poll_s: float = PREDICT_POLL_S) -> None:
        """Forever: re-plan (trigger ``predicted``) each mission whose parade has walked on
        ``replan_s`` since its last plan (:mod:`service.anticipation`). The poll follows the
        parade's clock: a quarter of the shortest ``replan_s`` in wall seconds, at most
        ``poll_s`` (a simulation 8x faster than life is polled 8x as often)."""
        while True:
            await asyncio.sleep(self._poll_s(poll_s))
            for key in self.predictions_due(time.time()):
                await self.replan(key, trigger="predicted")

    def _poll_s(self, longest: float) -> float:
        poll = longest
        for runtime in self._runtimes.values():
            ahead = runtime.anticipation
            if ahead is not None and ahead.predictive and ahead.options.replan_s > 0:
                poll = min(poll, ahead.options.replan_s / ahead.rate / 4.0)
        return max(poll, MIN_PREDICT_POLL_S)

    def coverage_views(self) -> list[CoverageView]:
        """The latest plan of every mission in memory (one that has a plan): what the
        coverage monitor compares the vehicles' real positions with."""
        wall = time.time()
        return [v for r in self._runtimes.values() if (v := r.coverage_view(wall)) is not None]

    def watch_yaw(self, mission_id: int, lon: float, lat: float, alt_amsl_m: float) -> float | None:
        """Where a mission vehicle there on its way should look: the compass yaw that
        watches the parade from there (:func:`service.transit_yaw.watch_yaw_deg`), None when
        it sees none of it or the mission has no plan in memory."""
        runtime = self._runtimes.get(mission_id)
        view = None if runtime is None else runtime.coverage_view(time.time())
        return None if view is None else watch_yaw_deg(view, lon, lat, alt_amsl_m)

    # -- planning -------------------------------------------------------------------------

    async def _plan(
        self,
        runtime: MissionRuntime,
        body: RouteUpdateIn,
        mission_id: int,
        trigger: str,
        ahead: Anticipation,
    ) -> tuple[dict[str, Any], PlanPublic, PlanningState, Anticipation]:
        """Plan for the vehicles available now (mission locked) what ``ahead`` says the
        parade needs (the union ahead of it, or ``body``'s route as posted): the plan as
        JSON-ready data (to store), as the validated model (revision 0), the planning state it
        was made with (the runtime's, or one with candidates appended for new ground) and the
        anticipation after it (its next lead); the caller keeps both once the plan is stored.

        The directory is asked on the event loop (it reads the fleet's live state); the
        planning runs in a worker thread.
        """
        return await asyncio.to_thread(
            runtime.plan,
            body,
            mission_id,
            trigger,
            runtime.fleet_now(self.vehicles),
            ahead,
            self.settings.planner_timeout_s,
        )

    async def update_route(
        self, mission_id: int | str, body: RouteUpdateIn, *, raw: bytes | str | None = None
    ) -> PlanPublic:
        """Plan a route update and store it with its plan in one transaction.

        Parameters
        ----------
        mission_id
            The mission.
        body
            The validated update.
        raw
            The body as received (stored verbatim); ``body`` re-serialized if None.

        Raises
        ------
        UnknownMissionError
            404.
        SeqConflictError
            409: ``seq`` not above the latest, or reused with another body.
        FieldError
            422 naming the field (a route through a building, too long, too few candidates
            outside its standoff, ...).
        planner.errors.PlannerError
            Any other planner failure (nothing is stored).
        """
        key = _mission_key(mission_id)
        digest = body_hash(body.model_dump(mode="json"))
        async with self._lock(key):
            check = self.store.check_route_seq(key, body.seq, digest)
            if check.status is SeqStatus.REPLAY and check.plan is not None:
                self.metrics.inc("paradeguard_route_updates_total", result="replayed")
                return plan_public(check.plan.geojson)
            if check.status is SeqStatus.CONFLICT:
                self.metrics.inc("paradeguard_route_updates_total", result="conflict")
                raise SeqConflictError(key, body.seq, check.latest_seq)
            runtime = await self._runtime(key)
            try:
                observed = runtime.ahead().observe(
                    body.properties.timestamp, body.to_enu(runtime.state.frame), time.time()
                )
                data, plan, state, ahead = await self._plan(runtime, body, key, "route", observed)
            except (FieldError, ValueError):
                self.metrics.inc("paradeguard_route_updates_total", result="rejected")
                raise
            except Exception:
                self.metrics.inc("paradeguard_route_updates_total", result="failed")
                logger.exception("planning a route update failed", extra={"mission": key})
                raise
            text = raw if raw is not None else body.model_dump_json()
            try:
                accepted = self.store.add_route_update(
                    key, body.seq, text, digest, plan=data, actor=actor_name()
                )
            except ConflictError:
                self.metrics.inc("paradeguard_route_updates_total", result="conflict")
                raise
            except UnavailableError:  # nothing stored: the planning state stays as it was
                self.metrics.inc("paradeguard_route_updates_total", result="unavailable")
                raise
            if not accepted.created and accepted.plan is not None:
                # another writer stored this very update (and its plan) first
                self.metrics.inc("paradeguard_route_updates_total", result="replayed")
                return plan_public(accepted.plan.geojson)
            stored = accepted.plan
            if stored is None:  # a replayed update stored without a plan: plan it now
                stored = self.store.add_plan(key, body.seq, data)
            plan.properties.revision = stored.revision
            runtime.state = state
            runtime.anticipation = ahead
            runtime.remember(plan)
        self.metrics.inc("paradeguard_route_updates_total", result="accepted")
        self.metrics.inc("paradeguard_plans_total", trigger="route")
        logger.info(
            "route update planned: min coverage %.3f, %d robots, %.0f ms",
            plan.properties.min_coverage,
            plan.properties.robots,
            plan.properties.compute_ms,
            extra={"mission": key, "seq": body.seq},
        )
        await self._notify(plan)
        return plan

    async def replan(self, mission_id: int | str, *, trigger: str) -> PlanPublic | None:
        """Re-plan the latest route with the vehicles available now, as a new revision.

        Returns None when the mission has no route yet or planning failed for any reason
        (logged with its traceback; the caller holds the vehicles and reports it).

        Raises
        ------
        UnknownMissionError
            No such mission.
        ValueError
            ``trigger`` is not one of :data:`service.schemas.PLAN_TRIGGERS` (``route`` is
            for route updates).
        """
        if trigger not in PLAN_TRIGGERS or trigger == "route":
            raise FieldError("trigger", f"must be one of {PLAN_TRIGGERS[1:]}, got {trigger!r}")
        key = _mission_key(mission_id)
        async with self._lock(key):
            self.store.require_mission(key)
            update = self.store.latest_route_update(key)
            if update is None:
                return None
            try:
                runtime = await self._runtime(key)
                body = RouteUpdateIn.model_validate_json(update.body)
                data, plan, state, ahead = await self._plan(
                    runtime, body, key, trigger, runtime.ahead()
                )
                record = self.store.add_plan(key, update.seq, data)
                runtime.state = state
                runtime.anticipation = ahead
            except UnavailableError:
                if trigger == "manual":
                    raise  # an operator's request: 503 with the store's reason
                logger.error(
                    "re-plan not stored (trigger %s): the database cannot be written",
                    trigger,
                    extra={"mission": key, "seq": update.seq},
                )
                return None
            except Exception:  # a planner or store failure must not reach the caller's loop
                logger.exception(
                    "re-plan failed (trigger %s)",
                    trigger,
                    extra={"mission": key, "seq": update.seq},
                )
                return None
            plan.properties.revision = record.revision
            runtime.remember(plan)
        self.metrics.inc("paradeguard_plans_total", trigger=trigger)
        logger.info(
            "re-planned (%s): revision %d, %d robots",
            trigger,
            record.revision,
            plan.properties.robots,
            extra={"mission": key, "seq": update.seq},
        )
        await self._notify(plan)
        return plan

    async def hand_over(
        self, mission_id: int | str, tired: str, relief: str, start_lonlat: tuple[float, float]
    ) -> PlanPublic | None:
        """Store the latest plan again with ``tired``'s guard held by ``relief`` (waiting at
        ``start_lonlat``), as a new revision with trigger ``relief``, and call the listeners
        (:func:`service.plan_geojson.handed_over`); None when the latest plan no longer gives
        ``tired`` a guard (a re-plan came first) or the store cannot be written (logged)."""
        key = _mission_key(mission_id)
        async with self._lock(key):
            record = self.store.latest_plan(key)
            if record is None:
                return None
            data = handed_over(json.loads(record.geojson), tired, relief, start_lonlat)
            if data is None:
                return None
            try:
                stored = self.store.add_plan(key, record.seq, data)
            except UnavailableError as exc:
                logger.error("handover %s -> %s not stored: %s", tired, relief, exc,
                             extra={"mission": key})  # fmt: skip
                return None
            plan = plan_public(data)
            plan.properties.revision = stored.revision
            runtime = await self._runtime(key)
            runtime.remember(plan)
        self.metrics.inc("paradeguard_plans_total", trigger="relief")
        logger.info("%s relieved by %s: revision %d", tired, relief, stored.revision,
                    extra={"mission": key, "seq": record.seq})  # fmt: skip
        await self._notify(plan)
        return plan

    # -- reading plans --------------------------------------------------------------------

    def latest_plan_json(self, mission_id: int | str) -> str | None:
        """The newest plan's stored GeoJSON text (highest seq, then revision), or None."""
        record = self.store.latest_plan(_mission_key(mission_id))
        return None if record is None else record.geojson

    def latest_plan(self, mission_id: int | str) -> PlanPublic | None:
        """The newest plan, or None."""
        text = self.latest_plan_json(mission_id)
        return None if text is None else plan_public(text)

    def plans_json(
        self, mission_id: int | str, after_seq: int = -1, *, limit: int = 100
    ) -> list[str]:
        """Stored plans with ``seq > after_seq`` (every revision, oldest first), as text."""
        records = self.store.plans_after(_mission_key(mission_id), after_seq, limit=limit)
        return [r.geojson for r in records]


# -- app wiring -----------------------------------------------------------------------------


def mission_extension(
    directory: Callable[[FastAPI], VehicleDirectory | None] | None = None,
) -> Extension:
    """A lifespan extension putting a :class:`MissionService` on ``app.state.mission_service``.

    Parameters
    ----------
    directory
        Called at startup with the app (after the earlier extensions ran, so it may read
        what they put on ``app.state``) for the vehicle directory; None = no fleet.
    """

    @asynccontextmanager
    async def run(app: FastAPI) -> AsyncIterator[None]:
        service = MissionService(
            app.state.store,
            app.state.settings,
            vehicles=None if directory is None else directory(app),
            metrics=app.state.metrics,
        )
        setattr(app.state, STATE_ATTR, service)
        try:
            async with background(service.anticipate(), "anticipate"):
                yield
        finally:
            setattr(app.state, STATE_ATTR, None)

    return run


def mission_service_of(app: FastAPI) -> MissionService:
    """The app's mission service; without :func:`mission_extension` one without a fleet is
    made on first use (and remade when the app's store changes, e.g. a restarted lifespan)."""
    service = getattr(app.state, STATE_ATTR, None)
    store = getattr(app.state, "store", None)
    if store is None:
        raise ServiceError("app.state.store is not set: was the app started (lifespan)?")
    if not isinstance(service, MissionService) or service.store is not store:
        service = MissionService(store, app.state.settings, metrics=app.state.metrics)
        setattr(app.state, STATE_ATTR, service)
    return service
