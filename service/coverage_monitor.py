"""Realized coverage: what the route gets from where the vehicles really are, continuously.

A plan's ``min_coverage`` is a promise for guards on station. Every ``period_s`` (0.5 s) the
:class:`CoverageMonitor` takes each mission's latest plan (:class:`CoverageView`: its route
points, scene, camera and promised minimum) and the telemetry of the mission's vehicles that
are in the air (position, height above the mission's ground, heading), and computes each
route point's coverage from there with the planner's own camera model and occlusion
(:func:`planner.realized.realized_coverage`). It keeps, per mission:

- the current sample: realized least coverage, the plan's, their ratio, the route points no
  vehicle sees;
- running totals since the mission's first plan: seconds observed, seconds **below the plan**
  (realized minimum under :data:`BELOW_PLAN_FRACTION` of the promised one: a vehicle on
  station realizes its guard's coverage up to the yaw it actually holds, so a hair under the
  plan is not "below"), seconds with **a route point unseen** (coverage 0);
- one row per UTC minute in the store (``coverage_minutes``): time-weighted mean realized and
  planned minimum, the lowest realized minimum, the mean ratio, seconds below plan and unseen
  -- after the event an operator reads how well the parade was covered, minute by minute.

They reach ``/metrics`` (gauges ``paradeguard_realized_min_coverage{mission}``,
``paradeguard_planned_min_coverage{mission}``, counters
``paradeguard_coverage_below_plan_seconds_total{mission}``,
``paradeguard_coverage_unseen_seconds_total{mission}``), the event stream (a ``coverage``
event per mission per second) and ``GET /v1/missions/{id}/coverage``. The route is where
the parade is now: with timed route updates the mission's track predicts it at each sample
(:meth:`service.anticipation.Anticipation.now_route`; the parade walks on between updates,
30 s and 40 m apart), and the plan's promise is then what its guards on station see of it;
without timestamps, the latest plan's route and its ``min_coverage``. (Against the latest
route heard, real ArduCopter SITL's parade read 4.0 % of the time with a point unseen where
9.4 % was true, reactive, and 3.3 % where 0.12 % was, ahead.)
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np
import numpy.typing as npt

from fleet.types import Telemetry
from planner.camera import Camera
from planner.realized import realized_coverage
from planner.scene import Scene
from service.background import every
from service.errors import UnavailableError
from service.frames import LocalFrame
from service.metrics import Metrics
from service.store import CoverageMinute, Store

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

#: The ``app.state`` attribute holding the app's monitor (set by the fleet coupling).
MONITOR_ATTR = "coverage"
#: Realized minimum under this fraction of the plan's counts as "below the plan".
BELOW_PLAN_FRACTION = 0.98
#: Seconds between samples.
PERIOD_S = 0.5
#: Seconds between a mission's ``coverage`` events.
EVENT_PERIOD_S = 1.0
#: A gap between samples longer than this (a stalled loop) counts as this much time.
MAX_STEP_S = 2.0


@dataclass(frozen=True)
class CoverageView:
    """A mission's latest plan as the monitor needs it: the scene and camera it was planned
    with, the route points it covers and the coverage it promised their least one."""

    mission: int
    seq: int
    revision: int
    scene: Scene
    camera: Camera
    frame: LocalFrame
    points: FloatArray  # (m, 2) ENU
    planned_min: float
    vehicles: tuple[str, ...]
    ground_amsl_m: float
    #: the plan's guards, ENU ``(k, 2)``, and their camera headings ``(k,)`` (ENU radians):
    #: given, the plan's promise for ``points`` is what its guards on station see of them
    #: (``points`` the parade now, not the stretch the plan was for); else ``planned_min``
    guards: FloatArray | None = None
    guard_headings_rad: FloatArray | None = None


@dataclass(frozen=True)
class CoverageSample:
    """One moment of one mission."""

    mission: int
    seq: int
    at: datetime
    realized_min: float
    planned_min: float
    unseen_points: int
    points: int
    vehicles_in_air: int

    @property
    def ratio(self) -> float | None:
        """Realized over planned minimum (None when the plan promised nothing)."""
        return None if self.planned_min <= 0 else self.realized_min / self.planned_min

    def public(self) -> dict[str, Any]:
        ratio = self.ratio
        return {
            "seq": self.seq,
            "at": self.at.isoformat(),
            "realized_min": round(self.realized_min, 6),
            "planned_min": round(self.planned_min, 6),
            "ratio": None if ratio is None else round(ratio, 6),
            "unseen_points": self.unseen_points,
            "points": self.points,
            "vehicles_in_air": self.vehicles_in_air,
        }


def sample_of(
    view: CoverageView, telemetry: Mapping[str, Telemetry], at: datetime
) -> CoverageSample:
    """The realized coverage of ``view``'s route points by its vehicles in the air now."""
    # (lon, lat, alt AMSL, compass heading) of each of the mission's vehicles in the air
    poses = [
        (t.position.lon, t.position.lat, t.position.alt_amsl_m, t.heading_deg)
        for v in view.vehicles
        if (t := telemetry.get(v)) is not None
        and t.in_air
        and t.position is not None
        and t.heading_deg is not None
    ]
    if poses:
        pose = np.array(poses, dtype=np.float64)
        positions = view.frame.to_enu(pose[:, :2], field="telemetry")
        heights = pose[:, 2] - view.ground_amsl_m
        headings = math.pi / 2 - np.radians(pose[:, 3])
        cover = realized_coverage(
            view.scene, view.points, positions, heights, headings, view.camera
        )
    else:
        cover = np.zeros(len(view.points))
    planned = view.planned_min
    if view.guards is not None and view.guard_headings_rad is not None and len(view.points):
        on_station = realized_coverage(
            view.scene, view.points, view.guards, np.full(len(view.guards), view.camera.altitude_m),
            view.guard_headings_rad, view.camera,
        )  # fmt: skip
        planned = float(on_station.min()) if len(view.guards) else 0.0
    return CoverageSample(
        mission=view.mission,
        seq=view.seq,
        at=at,
        realized_min=float(cover.min()) if len(cover) else 0.0,
        planned_min=planned,
        unseen_points=int(np.count_nonzero(cover <= 0.0)),
        points=len(cover),
        vehicles_in_air=len(poses),
    )


@dataclass
class _Minute:
    start: datetime
    observed_s: float = 0.0
    realized_s: float = 0.0  # integral of the realized minimum
    planned_s: float = 0.0
    ratio_s: float = 0.0
    ratio_observed_s: float = 0.0
    lowest: float = math.inf
    below_plan_s: float = 0.0
    unseen_s: float = 0.0

    def add(self, sample: CoverageSample, dt: float) -> None:
        self.observed_s += dt
        self.realized_s += sample.realized_min * dt
        self.planned_s += sample.planned_min * dt
        ratio = sample.ratio
        if ratio is not None:
            self.ratio_s += ratio * dt
            self.ratio_observed_s += dt
        self.lowest = min(self.lowest, sample.realized_min)
        if _below_plan(sample):
            self.below_plan_s += dt
        if sample.unseen_points:
            self.unseen_s += dt

    def row(self, mission: int) -> CoverageMinute:
        observed = max(self.observed_s, 1e-9)
        return CoverageMinute(
            mission_id=mission,
            minute=self.start,
            observed_s=self.observed_s,
            realized_min_mean=self.realized_s / observed,
            realized_min_low=0.0 if math.isinf(self.lowest) else self.lowest,
            planned_min_mean=self.planned_s / observed,
            ratio_mean=(
                None if self.ratio_observed_s <= 0 else self.ratio_s / self.ratio_observed_s
            ),
            below_plan_s=self.below_plan_s,
            unseen_s=self.unseen_s,
        )


def _below_plan(sample: CoverageSample) -> bool:
    return sample.realized_min < BELOW_PLAN_FRACTION * sample.planned_min


@dataclass
class MissionCoverage:
    """Running state of one mission's realized coverage."""

    mission: int
    latest: CoverageSample | None = None
    observed_s: float = 0.0
    below_plan_s: float = 0.0
    unseen_s: float = 0.0
    minute: _Minute | None = None
    last_tick_s: float | None = None
    last_event_s: float = -math.inf

    def public(self) -> dict[str, Any]:
        return {
            "current": None if self.latest is None else self.latest.public(),
            "observed_s": round(self.observed_s, 3),
            "below_plan_s": round(self.below_plan_s, 3),
            "unseen_s": round(self.unseen_s, 3),
            "below_plan_fraction": BELOW_PLAN_FRACTION,
        }


class CoverageMonitor:
    """Samples every mission's realized coverage (see the module docstring).

    Parameters
    ----------
    views
        The latest plan of each mission (:meth:`service.missions.MissionService.coverage_views`).
    telemetry
        Every vehicle's latest telemetry, by id.
    store
        Where the minute rows go.
    metrics
        Where the gauges and counters go.
    publish
        Called with ``(mission, data)`` for each mission's ``coverage`` event (optional).
    """

    def __init__(
        self,
        views: Callable[[], list[CoverageView]],
        telemetry: Callable[[], Mapping[str, Telemetry]],
        store: Store,
        metrics: Metrics,
        publish: Callable[[int, dict[str, Any]], None] | None = None,
        *,
        period_s: float = PERIOD_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.views = views
        self.telemetry = telemetry
        self.store = store
        self.metrics = metrics
        self.publish = publish
        self.period_s = period_s
        self.clock = clock
        self.missions: dict[int, MissionCoverage] = {}

    async def run(self) -> None:
        """Sample forever, every ``period_s`` (the computing runs in a worker thread)."""
        await every(self.period_s, self.sample, "realized coverage sample", logger)

    async def sample(self) -> None:
        """One round: every view sampled from the telemetry now, and recorded."""
        views = self.views()
        telemetry = self.telemetry()
        samples = await asyncio.to_thread(self._samples, views, telemetry)
        for sample in samples:
            self.record(sample)

    def _samples(
        self, views: list[CoverageView], telemetry: Mapping[str, Telemetry]
    ) -> list[CoverageSample]:
        at = datetime.now(UTC)
        return [sample_of(view, telemetry, at) for view in views if len(view.points)]

    def record(self, sample: CoverageSample) -> None:
        """Account ``sample``: totals, the minute row, metrics and (once a second) the event."""
        now = self.clock()
        state = self.missions.setdefault(sample.mission, MissionCoverage(sample.mission))
        dt = 0.0 if state.last_tick_s is None else min(now - state.last_tick_s, MAX_STEP_S)
        state.last_tick_s = now
        state.latest = sample
        state.observed_s += dt
        below = _below_plan(sample)
        if below:
            state.below_plan_s += dt
        if sample.unseen_points:
            state.unseen_s += dt
        start = sample.at.replace(second=0, microsecond=0)
        if state.minute is not None and state.minute.start != start:
            self._flush(state)
        if state.minute is None:
            state.minute = _Minute(start)
        state.minute.add(sample, dt)
        mission = str(sample.mission)
        self.metrics.set("paradeguard_realized_min_coverage", sample.realized_min, mission=mission)
        self.metrics.set("paradeguard_planned_min_coverage", sample.planned_min, mission=mission)
        if below:
            self.metrics.inc("paradeguard_coverage_below_plan_seconds_total", dt, mission=mission)
        if sample.unseen_points:
            self.metrics.inc("paradeguard_coverage_unseen_seconds_total", dt, mission=mission)
        if self.publish is not None and now - state.last_event_s >= EVENT_PERIOD_S:
            state.last_event_s = now
            self.publish(sample.mission, state.public())

    def _flush(self, state: MissionCoverage) -> None:
        minute = state.minute
        state.minute = None
        if minute is None or minute.observed_s <= 0:
            return
        try:
            self.store.add_coverage_minute(minute.row(state.mission))
        except UnavailableError as exc:  # the history has a hole; the service goes on
            logger.error("coverage minute of mission %d not stored: %s", state.mission, exc)

    def flush(self) -> None:
        """Store every mission's current (partial) minute: at shutdown."""
        for state in self.missions.values():
            self._flush(state)

    def current(self, mission: int) -> dict[str, Any] | None:
        """The mission's current state and totals, with the minute under way (None: no
        sample yet)."""
        state = self.missions.get(mission)
        if state is None:
            return None
        out = state.public()
        out["minute"] = (
            None
            if state.minute is None
            else _minute_public(state.minute.row(mission), partial=True)
        )
        return out


def _minute_public(row: CoverageMinute, *, partial: bool = False) -> dict[str, Any]:
    return {
        "minute": row.minute.isoformat(),
        "observed_s": round(row.observed_s, 3),
        "realized_min_mean": round(row.realized_min_mean, 6),
        "realized_min_low": round(row.realized_min_low, 6),
        "planned_min_mean": round(row.planned_min_mean, 6),
        "ratio_mean": None if row.ratio_mean is None else round(row.ratio_mean, 6),
        "below_plan_s": round(row.below_plan_s, 3),
        "unseen_s": round(row.unseen_s, 3),
        "partial": partial,
    }


def minutes_public(rows: list[CoverageMinute]) -> list[dict[str, Any]]:
    """Stored minute rows as the API answers them."""
    return [_minute_public(r) for r in rows]


__all__ = [
    "BELOW_PLAN_FRACTION",
    "MONITOR_ATTR",
    "CoverageMinute",
    "CoverageMonitor",
    "CoverageSample",
    "CoverageView",
    "minutes_public",
    "sample_of",
]
