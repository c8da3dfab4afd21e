"""The relief schedule of every mission, kept live from telemetry (issue #14), and flown.

Every ``period_s`` (2 s) the :class:`ReliefMonitor` takes each mission with a plan
(:class:`service.relief_view.ReliefMission`) and its vehicles now
(:class:`service.relief_view.VehicleNow`, read on the event loop), computes the schedule in a
worker thread (:func:`service.relief_view.relief_schedule`: a few milliseconds for a dozen
vehicles, but the loop carries the pilots) and keeps the latest per mission. It reaches

* ``GET /v1/missions/{id}/reliefs`` (:meth:`ReliefMonitor.current`);
* a ``relief`` event per mission when the schedule changes **materially**
  (:func:`material_change`): another plan, vehicle state, order (who relieves whom, at which
  guard), number of guards kept, warning or error, or the next launch or the shortfall moving
  by :data:`MOVE_S` or more -- not each time a battery estimate ticks;
* ``on_schedule`` (:meth:`service.relief_flights.ReliefFlights.step`), awaited on the loop
  after each mission's schedule: the reliefs it says are due are flown;
* gauges ``paradeguard_guards_kept{mission}``, ``paradeguard_relief_short{mission}`` (1: the
  fleet cannot keep the plan's guards to the horizon) and
  ``paradeguard_vehicle_remaining_seconds{vehicle}`` (usable seconds to the landing reserve).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass
from typing import Any

from planner.relief import ReliefPlan
from service.background import every
from service.metrics import Metrics
from service.relief_schemas import ReliefPublic
from service.relief_view import ReliefMission, VehicleNow, relief_schedule

logger = logging.getLogger(__name__)

__all__ = [
    "MONITOR_ATTR",
    "MOVE_S",
    "PERIOD_S",
    "ReliefMonitor",
    "material_change",
]

#: The ``app.state`` attribute holding the app's monitor (set by the fleet coupling).
MONITOR_ATTR = "relief"
#: Seconds between schedules.
PERIOD_S = 2.0
#: A next launch or shortfall moving less than this is not news (battery estimates wander).
MOVE_S = 60.0
#: Orders kept per schedule (the API shows at most this many).
MAX_ORDERS = 200


def _order_key(p: ReliefPublic) -> tuple[tuple[int, str, str | None], ...]:
    # the reliefs due in the next rotation: beyond that the list is a forecast that changes
    # with every estimate
    ahead = max(2 * p.guards, 2)
    return tuple((o.guard, o.vehicle, o.relieves) for o in p.orders[:ahead])


def _moved(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is not b
    return abs(a - b) >= MOVE_S


def material_change(old: ReliefPublic | None, new: ReliefPublic) -> bool:
    """Whether ``new`` says something ``old`` did not (module docstring)."""
    if old is None:
        return True
    same = (
        (old.seq, old.revision, old.guards, old.guards_kept, old.short, old.error)
        == (new.seq, new.revision, new.guards, new.guards_kept, new.short, new.error)
        and [(v.vehicle, v.state, v.guard) for v in old.vehicles]
        == [(v.vehicle, v.state, v.guard) for v in new.vehicles]
        and _order_key(old) == _order_key(new)
    )
    if not same:
        return True

    def first_launch(p: ReliefPublic) -> float | None:
        return p.orders[0].launch_at.timestamp() if p.orders else None

    def short_from(p: ReliefPublic) -> float | None:
        return None if p.short_from is None else p.short_from.timestamp()

    return _moved(first_launch(old), first_launch(new)) or _moved(short_from(old), short_from(new))


@dataclass
class _Mission:
    latest: ReliefPublic
    published: ReliefPublic | None = None


class ReliefMonitor:
    """Keeps every mission's relief schedule (module docstring).

    Parameters
    ----------
    missions
        The missions with a plan, now.
    vehicles
        A mission's vehicles now, by id (called on the loop).
    metrics
        Where the gauges go.
    publish
        Called with ``(mission, data)`` for a ``relief`` event (optional).
    horizon_s, swap_s, overlap_s, margin_s
        How far ahead the schedule looks; landed to ready again; the handover's overlap and
        the margin a relief is planned on station before it is needed.
    stagger_s
        The least spacing of the next reliefs (None: :func:`service.relief_view.auto_stagger_s`).
    on_schedule
        Awaited with ``(mission, plan, vehicles, now)`` after each mission's schedule (the
        planner's plan, None when it could not be made): flies what is due.
    period_s
        Seconds between schedules.
    clock
        Epoch seconds (the schedule's times are shown as UTC).
    """

    def __init__(
        self,
        missions: Callable[[], list[ReliefMission]],
        vehicles: Callable[[ReliefMission], Mapping[str, VehicleNow]],
        metrics: Metrics,
        publish: Callable[[int, dict[str, Any]], None] | None = None,
        *,
        horizon_s: float,
        swap_s: float,
        overlap_s: float = 30.0,
        margin_s: float = 30.0,
        stagger_s: float | None = None,
        period_s: float = PERIOD_S,
        clock: Callable[[], float] = time.time,
        on_schedule: Callable[
            [ReliefMission, ReliefPlan | None, Mapping[str, VehicleNow], float], Awaitable[None]
        ]
        | None = None,
    ) -> None:
        for name, value in (("horizon_s", horizon_s), ("period_s", period_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if not (math.isfinite(swap_s) and swap_s >= 0):
            raise ValueError(f"swap_s must be finite and >= 0, got {swap_s}")
        self.missions = missions
        self.vehicles = vehicles
        self.metrics = metrics
        self.publish = publish
        self.horizon_s = horizon_s
        self.swap_s = swap_s
        self.overlap_s = overlap_s
        self.margin_s = margin_s
        self.stagger_s = stagger_s
        self.on_schedule = on_schedule
        self.period_s = period_s
        self.clock = clock
        self.state: dict[int, _Mission] = {}

    async def run(self) -> None:
        """Schedule forever, every ``period_s`` (the computing runs in a worker thread)."""
        await every(self.period_s, self.update, "relief schedule", logger)

    async def update(self) -> list[ReliefPublic]:
        """One round: read every mission's vehicles, compute, record; the schedules."""
        inputs = [(m, dict(self.vehicles(m))) for m in self.missions()]
        if not inputs:
            return []
        now = self.clock()
        results = await asyncio.to_thread(self._compute, inputs, now)
        for (mission, vehicles), (public, plan) in zip(inputs, results, strict=True):
            self.record(public)
            if self.on_schedule is not None:
                try:
                    await self.on_schedule(mission, plan, vehicles, now)
                except Exception:  # one mission's flights must not stop the others'
                    logger.exception("relief flights failed", extra={"mission": mission.mission})
        return [public for public, _ in results]

    def _compute(
        self, inputs: list[tuple[ReliefMission, dict[str, VehicleNow]]], now: float
    ) -> list[tuple[ReliefPublic, ReliefPlan | None]]:
        return [
            relief_schedule(
                mission,
                vehicles,
                now_s=now,
                horizon_s=self.horizon_s,
                swap_s=self.swap_s,
                max_orders=MAX_ORDERS,
                overlap_s=self.overlap_s,
                margin_s=self.margin_s,
                stagger_s=self.stagger_s,
            )
            for mission, vehicles in inputs
        ]

    def record(self, public: ReliefPublic) -> None:
        """Keep ``public``; the gauges; the event when it is news."""
        state = self.state.get(public.mission)
        if state is None:
            state = self.state[public.mission] = _Mission(public)
        state.latest = public
        mission = str(public.mission)
        self.metrics.set("paradeguard_guards_kept", public.guards_kept, mission=mission)
        self.metrics.set("paradeguard_relief_short", float(public.short), mission=mission)
        for v in public.vehicles:
            if v.remaining_s is not None:
                self.metrics.set(
                    "paradeguard_vehicle_remaining_seconds", v.remaining_s, vehicle=v.vehicle
                )
        if material_change(state.published, public):
            if public.short and (state.published is None or not state.published.short):
                logger.warning(
                    "%s", public.message or "relief schedule short", extra={"mission": mission}
                )
            state.published = public
            if self.publish is not None:
                self.publish(public.mission, public.model_dump(mode="json"))

    def current(self, mission: int) -> ReliefPublic | None:
        """The mission's latest schedule (None: none yet)."""
        state = self.state.get(mission)
        return None if state is None else state.latest
