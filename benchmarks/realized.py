"""Realized coverage of a parade that keeps walking: the reactive planner against the
anticipatory one (issue #13's "realized coverage" table).

The parade
    Its head walks :data:`PARADE_SPEED_M_S` along the scenario's whole route, its length fixed
    (the scenario's parade length at its middle step: 350 m in the report's city, 400 m in
    Munich), its tail at the route's start at parade time 0. The true instance at time ``t``
    is the route stretch between tail and head (:func:`planner.scenarios.route_stretch`). It
    walks until its head reaches the route's end (the report's city: 862 s) or for
    ``--minutes``. Every :data:`UPDATE_S` of parade time the instance of that moment is POSTed
    as a route update with ``properties.timestamp``.

The fleet and the clock
    The production app on simulated vehicles (:func:`benchmarks.sim_service.service_on_sims`),
    half PX4 (5 m/s), half ArduCopter (10 m/s), each with its autopilot's accelerations, all
    X times faster than life (:data:`SPEEDUPS`: 8 in the report's city, 4 in Munich;
    :func:`benchmarks.sim_service.scale_to_speedup`: speeds x X, accelerations x X^2), so a
    parade second is 1/X wall second; the dispatcher's waits that are seconds of flight (for
    airspace, before a new arming) are 1/X of life's too
    (:func:`benchmarks.sim_service.scaled_fleet_options`; before, a 15 s wall wait for airspace
    was two parade minutes at 8x). The parade's clock is
    the timestamps' (default ``--stamps parade``): a synthetic epoch + parade seconds, the
    updates posted at wall = parade / X, the mission's ``anticipation`` durations in parade
    seconds (``hold_s`` 20, ``replan_s`` 10, ``lead_s`` from the flight times); the service
    maps its own clock onto it from the updates' arrival (``service.anticipation``: the rate
    of timestamps over arrivals, X here, 1 in life). ``--stamps scaled`` instead gives the
    service a world that is life sped up with no clock rate to find: each timestamp is the
    wall-clock moment its instance is true (UTC now at the parade's start + parade seconds /
    X) and the durations are divided by X. Both are consistent; comparing them checks the
    service's clock mapping (its constants in parade seconds, such as a default lead, do not
    scale under ``scaled``).
    Auto-dispatch is on. Before the parade starts, the vehicles take off and form up for the
    first instance (a route update without a timestamp, seq 1; the warm-up is not measured):
    the table is about keeping up with a walking parade, not about the take-off.

Realized coverage
    Every :data:`SAMPLE_S` of parade time a thread reads each simulated vehicle's true state
    (position, altitude, compass heading, under the simulator's lock). After the flight, each
    sample's true instance is discretized as the service discretizes a route update
    (:meth:`service.planning.PlanningState.route_points`: the mission's spacing, the anchored
    lattice) and its coverage from the vehicles where they were computed with
    :func:`planner.realized.realized_coverage` (the mission's scene, camera and occlusion;
    height above the mission's ground; ENU heading ``pi/2 - radians(compass)``, meridian
    convergence ignored as the service's own monitor does: < 0.01 deg here). ``realized(t)``
    is its least point.

best(t)
    On a grid of moments every :data:`GRID_S` of parade time, the instance of that moment
    planned by the default planner as the service would plan it: a
    :class:`service.planning.PlanningState` built from the very mission body the service got,
    then :meth:`~service.planning.PlanningState.plan` with the service's method and time
    limit, from scratch (no warm start; the assignment does not change the min coverage, so
    the starts are the vehicles' homes). The state is extended two ways, and best(t) is the
    better plan of the two: for that instance alone (the service's candidates for new ground
    and for points no candidate sees), and for every grid instance so far, in order (the
    candidates pile up as the service's own do: in Munich the service's plans beat the first
    way alone by 10 % on average at the update moments, and equal the second). A sample uses
    the nearest grid moment's value (nothing is interpolated).

Reported per (city, vehicles, mode), over the samples where ``best > 0``: the time-averaged
``realized / best`` (each sample's ratio capped at 1; uncapped and median in the JSON, with
every sample's realized and best), the % of time with a route point unseen (realized coverage
0), the % of time below 0.9 x best, the worst 60 s window's mean ratio; then the route updates,
the plans (every revision of every seq from ``GET /v1/missions/{id}/plans``, by trigger), the
gotos, camera turns and holds sent (the command log), the vehicles' share of time moving and
distance flown, the wall time, and how well the loop kept up (the event loop's worst stall,
the sampler's and the updates' worst lateness, in parade seconds). ``plan/best`` is each
update's planned min over best at its moment (reactive: ~1 by construction; ahead plans for
later instances).

Targets (issue #13), printed PASS/MISS beside the figures, never asserted: ahead's
``realized / best >= 0.90`` on average, a point unseen <= 0.5 % of the time where best > 0,
and clearly above reactive in the same run (by :data:`CLEAR_MARGIN` or more).

``python -m benchmarks --only realized`` plays every city, fleet size and mode (~40 min on two
cores); ``python -m benchmarks.realized --quick`` 3 minutes of the report's city, 6
vehicles, both modes (~75 s: too long for ``tests/test_bench_smoke.py``).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from benchmarks.common import table
from benchmarks.sim_service import (
    real_speed_configs,
    scale_speeds,
    scaled_fleet_options,
    service_on_sims,
    wait,
)
from fleet.sim import SimHandle
from fleet.types import GeoPosition
from planner.realized import realized_coverage
from planner.scenarios import ParadeScenario, polyline_length, report_city, route_stretch
from service.demo import home_points_enu
from service.frames import LocalFrame
from service.missions import DEFAULT_METHOD
from service.munich import munich_scenario
from service.planning import PlanningState
from service.scenario_geojson import route_feature, scenario_frame, scenario_mission_body
from service.schemas import MissionCreate
from service.settings import Settings

NAME = "realized"
DESCRIPTION = "realized / best min coverage of a walking parade, reactive vs ahead (#13)"

FloatArray = npt.NDArray[np.float64]

#: The parade's walking pace, m/s.
PARADE_SPEED_M_S = 1.3
#: Parade seconds between route updates, between samples, between grid moments of best(t).
UPDATE_S = 30.0
SAMPLE_S = 1.0
GRID_S = 5.0
#: Length of the worst window, parade seconds.
WINDOW_S = 60.0
#: Wall time runs this many times faster than the parade's (the report's city, 6 vehicles,
#: reactive: realized / best 0.590, 0.580, 0.593, 0.576 at 4x, 6x, 8x, 12x -- the service and
#: the simulator keep up; the event loop's worst stall stays under 0.2 parade s).
SPEEDUP = 8.0
#: Per city: Munich's plans took ~0.5-1.5 s of CPU for 12 vehicles over 4,096 candidates,
#: which at 8x are 4-12 parade seconds (a re-plan is due every 10): at 4x the planner's own
#: time distorts the parade's clock half as much (in life it is 8 times less again).
SPEEDUPS: dict[str, float] = {"report": SPEEDUP, "munich": 4.0}
CITIES: tuple[str, ...] = ("report", "munich")
VEHICLES: tuple[int, ...] = (6, 12)
MODES: tuple[str, ...] = ("reactive", "ahead")
#: Candidates per city: those of the benchmarks that fly them (real_speeds, real_city).
CANDIDATES: dict[str, int] = {"report": 1024, "munich": 4096}
#: Parade minutes per city (None: until the head reaches the route's end).
MINUTES: dict[str, float | None] = {"report": None, "munich": 15.0}
QUICK_MINUTES = 3.0
#: The mission's anticipation durations, parade seconds (the options' defaults).
HOLD_S = 20.0
REPLAN_S = 10.0
#: The warm-up's longest wait for the first formation, parade seconds (Munich's PX4s, taking
#: off to transit layers of 40-80 m at 1.5 m/s, take ~410 s).
WARMUP_S = 900.0
#: The parade clock of ``--stamps parade``: in the past, so no check against the service's
#: clock can take it for a future observation.
SYNTHETIC_EPOCH = datetime(2025, 6, 1, 10, 0, tzinfo=UTC)
TARGET_RATIO = 0.90
#: The simulated batteries' endurance, minutes: the whole parade on one battery. Batteries and
#: reliefs are issue #14's benchmark (benchmarks.endurance); here a guard sent home at its
#: reserve (the service flies reliefs now) would measure endurance, not positioning.
ENDURANCE_MIN = 240.0
TARGET_UNSEEN_PCT = 0.5
#: "Clearly above": ahead's mean ratio at least this much above reactive's.
CLEAR_MARGIN = 0.05
#: Plans asked for per page (the service's default page size).
PAGE = 100
#: A vehicle faster than this (life m/s) is moving, not on station.
MOVING_M_S = 1.0

SCENARIOS: dict[str, Callable[[], ParadeScenario]] = {
    "report": report_city,
    "munich": munich_scenario,
}


# -- the parade -----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Parade:
    """A parade of fixed length whose head walks at a constant pace from ``length_m`` in."""

    route: FloatArray
    length_m: float
    speed_m_s: float
    duration_s: float

    @classmethod
    def of(
        cls, scenario: ParadeScenario, minutes: float | None, speed_m_s: float = PARADE_SPEED_M_S
    ) -> Parade:
        middle = scenario.steps // 2
        length = float(scenario.head_m[middle] - scenario.tail_m[middle])
        total = polyline_length(scenario.route)
        duration = (total - length) / speed_m_s
        if minutes is not None:
            duration = min(duration, 60.0 * minutes)
        return cls(np.asarray(scenario.route), length, speed_m_s, duration)

    def instance(self, t: float) -> FloatArray:
        """The route stretch between tail and head at parade time ``t`` (s)."""
        total = polyline_length(self.route)
        head = min(self.length_m + self.speed_m_s * max(t, 0.0), total)
        return route_stretch(self.route, head - self.length_m, head)


@dataclass(frozen=True)
class Options:
    """How a run is played: the speed-up (``speedups`` per city, :meth:`for_city` sets
    ``speedup``), the timestamps' clock, parade minutes per city."""

    speedup: float = SPEEDUP
    stamps: str = "parade"
    #: a diagnostic: the vehicles' speeds this many times the autopilots' defaults (their
    #: accelerations its square), what realized coverage gains from faster flights alone
    fleet_speed: float = 1.0
    #: seconds of flight between a vehicle's camera looks on its way (the dispatcher's
    #: ``transit_watch_s``; 0: a goto's guard yaw all the way); None: the dispatcher's default
    transit_watch_s: float | None = None
    minutes: dict[str, float | None] = field(default_factory=lambda: dict(MINUTES))
    speedups: dict[str, float] = field(default_factory=lambda: dict(SPEEDUPS))

    def for_city(self, city: str) -> Options:
        return replace(self, speedup=self.speedups.get(city, self.speedup))


@dataclass
class Setup:
    """One city and fleet size: what both modes share."""

    city: str
    scenario: ParadeScenario
    parade: Parade
    vehicles: int
    homes: FloatArray  # (n, 2) ENU

    @property
    def frame(self) -> LocalFrame:
        return scenario_frame(self.scenario)

    @property
    def vehicle_ids(self) -> list[str]:
        return [f"d{i}" for i in range(1, self.vehicles + 1)]

    def body(self, mode: str, opts: Options) -> dict[str, Any]:
        """The mission body (the same one best(t)'s planning state is built from)."""
        # under "scaled" the service's clock is the wall's: parade durations shrink with it
        scale = opts.speedup if opts.stamps == "scaled" else 1.0
        return scenario_mission_body(
            self.scenario,
            vehicles=self.vehicle_ids,
            robots=self.vehicles,
            candidates=CANDIDATES[self.city],
            auto_dispatch=True,
            anticipation={
                "mode": mode,
                "lead_s": None,
                "hold_s": HOLD_S / scale,
                "replan_s": REPLAN_S / scale,
            },
        )


# -- the flight -----------------------------------------------------------------------------


@dataclass
class Flight:
    """What one (city, vehicles, mode) run recorded; positions raw, converted afterwards."""

    times_s: FloatArray  # (T,) parade seconds
    poses: FloatArray  # (T, k, 5): lon, lat, alt AMSL, compass heading, horizontal m/s
    updates: list[dict[str, Any]]
    plans: list[dict[str, Any]]
    commands: list[dict[str, Any]]
    warmup_s: float
    warmup_complete: bool
    wall_s: float
    loop_lag_max_s: float
    sample_late_max_s: float
    speedup: float


class _Sampler(threading.Thread):
    """Reads the simulator's truth every ``period_s`` wall seconds from ``t0`` to ``end``:
    a thread, so a busy event loop delays no sample (each keeps its own time anyway)."""

    def __init__(self, handles: Sequence[SimHandle], t0: float, period_s: float, end: float):
        super().__init__(name="realized-sampler", daemon=True)
        self.handles = list(handles)
        self.t0, self.period_s, self.end = t0, period_s, end
        self.times: list[float] = []
        self.poses: list[list[tuple[float, float, float, float, float]]] = []
        self.late_max_s = 0.0

    def run(self) -> None:
        k = 0
        while True:
            due = self.t0 + k * self.period_s
            if due > self.end + 1e-9:
                return
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            now = time.monotonic()
            self.late_max_s = max(self.late_max_s, now - due)
            row = []
            for h in self.handles:
                with h.link.lock:
                    v = h.vehicle
                    p = v.position()
                    row.append(
                        (p.lon, p.lat, p.alt_amsl_m, v.heading_deg, math.hypot(*v.vel_enu[:2]))
                    )
            self.times.append(now - self.t0)
            self.poses.append(row)
            k += 1


async def _loop_lag(out: list[float], poll_s: float = 0.02) -> None:
    """The event loop's worst stall (a planning step or a slow handler holding it)."""
    while True:
        t = time.monotonic()
        await asyncio.sleep(poll_s)
        out[0] = max(out[0], time.monotonic() - t - poll_s)


def _stamp(t_parade: float, wall_epoch: datetime, opts: Options) -> str:
    if opts.stamps == "scaled":
        return (wall_epoch + timedelta(seconds=t_parade / opts.speedup)).isoformat()
    return (SYNTHETIC_EPOCH + timedelta(seconds=t_parade)).isoformat()


async def _pages(
    client: httpx.AsyncClient, url: str, headers: dict[str, str]
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Every plan (all revisions) and every command row of a mission."""
    plans: dict[tuple[int, int], dict[str, Any]] = {}
    after = -1
    while True:
        params = {"after_seq": after, "limit": PAGE}
        r = await client.get(f"{url}/plans", params=params, headers=headers)
        r.raise_for_status()
        page = r.json()["data"]
        for plan in page:
            props = plan["properties"]
            plans[(props["seq"], props["revision"])] = plan
        if len(page) < PAGE:
            break
        last = max(p["properties"]["seq"] for p in page)
        # a full page may end inside a seq's revisions: read that seq again
        after = last - 1 if last - 1 > after else last
    commands: list[dict[str, Any]] = []
    cursor: int | None = None
    while True:
        query: dict[str, Any] = {"limit": 1000}
        if cursor is not None:
            query["after"] = cursor
        r = await client.get(f"{url}/commands", params=query, headers=headers)
        r.raise_for_status()
        doc = r.json()
        commands.extend(doc["data"])
        cursor = doc["next"]
        if cursor is None:
            break
    return [plans[k] for k in sorted(plans)], commands


async def fly(setup: Setup, mode: str, opts: Options) -> Flight:
    """One run: the mission, the warm-up formation, then the walking parade, sampled."""
    x = opts.speedup
    parade, frame = setup.parade, setup.frame
    ground = setup.scenario.geodetic_origin[2]
    lonlat = frame.to_lonlat(setup.homes)
    homes = [GeoPosition(float(lat), float(lon), ground) for lon, lat in lonlat]
    started = time.perf_counter()
    configs = real_speed_configs(homes, x)
    for config in configs:
        config.endurance_min = ENDURANCE_MIN
        scale_speeds(config, opts.fleet_speed)
    # the waits for airspace and a new arming are seconds of flight: 1/X of them at X
    options = scaled_fleet_options(x)
    if opts.transit_watch_s is not None:
        watch = replace(options.dispatch, transit_watch_s=opts.transit_watch_s / x)
        options = replace(options, dispatch=watch)
    async with service_on_sims(configs, options=options) as (client, link, sims, headers):
        r = await client.post("/v1/missions", json=setup.body(mode, opts), headers=headers)
        r.raise_for_status()
        url = f"/v1/missions/{r.json()['id']}"
        dispatcher = link.dispatcher

        # warm-up: no timestamp, so no planner predicts anything from it
        w0 = time.monotonic()
        first = route_feature(parade.instance(0.0), frame, 1, parade_s=0.0)
        r = await client.post(f"{url}/route", json=first, headers=headers)
        r.raise_for_status()
        flying = [
            f["properties"]["vehicle"]
            for f in r.json()["features"]
            if f["properties"].get("kind") == "guard"
        ]

        def formed() -> bool:
            for v in flying:
                order = dispatcher.pilot(v).order
                if order is None or order.seq != 1:
                    return False
                if dispatcher.state(v) not in ("arrived", "failed"):
                    return False
            return True

        complete = await wait(formed, WARMUP_S / x, poll_s=0.05)
        warmup_s = (time.monotonic() - w0) * x

        lag = [0.0]
        lag_task = asyncio.create_task(_loop_lag(lag))
        t0 = time.monotonic()
        wall_epoch = datetime.now(UTC)
        sampler = _Sampler(sims.handles, t0, SAMPLE_S / x, t0 + parade.duration_s / x)
        sampler.start()
        updates: list[dict[str, Any]] = []
        k = 0
        while k * UPDATE_S <= parade.duration_s + 1e-9:
            t_p = k * UPDATE_S
            due = t0 + t_p / x
            if (delay := due - time.monotonic()) > 0:
                await asyncio.sleep(delay)
            body = route_feature(
                parade.instance(t_p),
                frame,
                k + 2,
                timestamp=_stamp(t_p, wall_epoch, opts),
                parade_s=t_p,
            )
            sent = time.monotonic()
            r = await client.post(f"{url}/route", json=body, headers=headers)
            answer = r.json() if r.status_code == 200 else {}
            updates.append(
                {
                    "seq": k + 2,
                    "parade_s": t_p,
                    "late_s": (sent - due) * x,
                    "latency_ms": (time.monotonic() - sent) * 1e3,
                    "status": r.status_code,
                    "min_coverage": answer.get("properties", {}).get("min_coverage"),
                    "error": None if r.status_code == 200 else r.text[:300],
                }
            )
            k += 1
        if (delay := t0 + parade.duration_s / x - time.monotonic()) > 0:
            await asyncio.sleep(delay)
        await asyncio.to_thread(sampler.join)
        lag_task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await lag_task
        plans, commands = await _pages(client, url, headers)
    commands = [c for c in commands if datetime.fromisoformat(c["sent_at"]) >= wall_epoch]
    return Flight(
        times_s=np.asarray(sampler.times) * x,
        poses=np.asarray(sampler.poses, dtype=np.float64).reshape(-1, setup.vehicles, 5),
        updates=updates,
        plans=[p for p in plans if p["properties"]["seq"] >= 2],
        commands=commands,
        warmup_s=warmup_s,
        warmup_complete=complete,
        wall_s=time.perf_counter() - started,
        loop_lag_max_s=lag[0] * x,
        sample_late_max_s=sampler.late_max_s * x,
        speedup=x,
    )


# -- offline: best(t) and the realized coverage --------------------------------------------


def planning_state(setup: Setup) -> PlanningState:
    """The service's planning state for this city's mission body (anticipation aside, the
    same for both modes)."""
    spec = MissionCreate.model_validate(setup.body("reactive", Options()))
    return PlanningState(spec, CANDIDATES[setup.city])


def best_on_grid(setup: Setup, state: PlanningState) -> FloatArray:
    """best(t) at ``t = 0, GRID_S, 2 GRID_S, ...`` up to the parade's end (module docstring):
    the better of the instance planned with ``state`` extended for it alone and with
    ``state`` extended for every grid instance so far."""
    time_limit = Settings().planner_timeout_s
    moments = np.arange(0.0, setup.parade.duration_s + GRID_S, GRID_S)
    out = np.zeros(len(moments))
    chained = state
    for i, t in enumerate(moments):
        route, points = state.route_points(setup.parade.instance(float(t)))
        alone = state.extended(route, points) or state
        chained = chained.extended(route, points) or chained
        for planner in (alone,) if chained is alone else (alone, chained):
            result = planner.plan(
                route,
                setup.vehicle_ids,
                setup.homes,
                setup.vehicles,
                method=DEFAULT_METHOD,
                time_limit_s=time_limit,
            )
            out[i] = max(out[i], result.min_coverage)
    return out


@dataclass(frozen=True, eq=False)
class Truth:
    """A flight's samples in the scenario's ENU frame."""

    positions: FloatArray  # (T, k, 2)
    heights_m: FloatArray  # (T, k) above the mission's ground
    headings_rad: FloatArray  # (T, k) ENU, counter-clockwise from east
    speeds_m_s: FloatArray  # (T, k) horizontal, life m/s


def truth(setup: Setup, flight: Flight) -> Truth:
    poses = flight.poses
    t, k = poses.shape[:2]
    enu = setup.frame.to_enu(poses[:, :, :2].reshape(-1, 2), field="telemetry").reshape(t, k, 2)
    return Truth(
        positions=enu,
        heights_m=poses[:, :, 2] - setup.scenario.geodetic_origin[2],
        headings_rad=math.pi / 2 - np.radians(poses[:, :, 3]),
        speeds_m_s=poses[:, :, 4] / flight.speedup,
    )


def realized_mins(setup: Setup, state: PlanningState, flight: Flight, seen: Truth) -> FloatArray:
    """``realized(t)`` at every sample: the least coverage of the true instance's points."""
    out = np.zeros(len(flight.times_s))
    for i, t in enumerate(flight.times_s):
        _, points = state.route_points(setup.parade.instance(float(t)))
        cov = realized_coverage(
            state.scene,
            points,
            seen.positions[i],
            seen.heights_m[i],
            seen.headings_rad[i],
            state.camera,
        )
        out[i] = float(cov.min()) if len(cov) else 0.0
    return out


def _worst_window(times: FloatArray, ratio: FloatArray, end_s: float) -> float | None:
    """The least mean ratio over the windows ``[s, s + WINDOW_S)`` that fit in the parade."""
    worst: float | None = None
    for s in times[times + WINDOW_S <= end_s + 1e-9]:
        inside = (times >= s) & (times < s + WINDOW_S) & np.isfinite(ratio)
        if inside.any():
            mean = float(ratio[inside].mean())
            worst = mean if worst is None else min(worst, mean)
    return worst


def guard_moves(setup: Setup, plans: Sequence[dict[str, Any]]) -> tuple[float, float]:
    """Over consecutive plans: the distance the vehicles' guards moved (km), and how much of it
    a least-total matching of the old guards to the new would have saved (km): vehicles
    swapping places (the service matches by the longest flight time first, so some of it is
    by design: a fast vehicle takes the long leg)."""
    moved = excess = 0.0
    previous: dict[str, FloatArray] | None = None
    for plan in plans:
        guards = {
            f["properties"]["vehicle"]: f["geometry"]["coordinates"][:2]
            for f in plan["features"]
            if f["properties"].get("kind") == "guard"
        }
        if not guards:
            continue
        enu = setup.frame.to_enu(np.asarray(list(guards.values()), dtype=np.float64))
        now = dict(zip(guards, enu, strict=True))
        if previous is not None:
            common = [v for v in now if v in previous]
            if common:
                old = np.asarray([previous[v] for v in common])
                new = np.asarray([now[v] for v in common])
                dist = np.linalg.norm(old[:, None, :] - new[None, :, :], axis=2)
                rows, cols = linear_sum_assignment(dist)
                actual = float(np.trace(dist))
                moved += actual
                excess += actual - float(dist[rows, cols].sum())
        previous = now
    return moved / 1e3, excess / 1e3


def evaluate(
    setup: Setup, mode: str, flight: Flight, best: FloatArray, realized: FloatArray, seen: Truth
) -> dict[str, Any]:
    """One table row (see the module docstring)."""
    times = flight.times_s
    grid = np.clip(np.rint(times / GRID_S).astype(int), 0, len(best) - 1)
    b = best[grid]
    ok = b > 0
    raw = np.where(ok, realized / np.where(ok, b, 1.0), np.nan)
    # capped at 1: a realized min above the instance's best (a drone in transit, higher, sees
    # over a low roof; the service's candidates pile up) must not buy back the time below it,
    # and a ratio over a best near 0 would swamp the time-average
    ratio = np.minimum(raw, 1.0)
    n_ok = int(ok.sum())
    plans = flight.plans
    triggers: dict[str, int] = {}
    for p in plans:
        trig = p["properties"].get("trigger", "route")
        triggers[trig] = triggers.get(trig, 0) + 1
    seqs = {p["properties"]["seq"] for p in plans}
    plan_best = []
    for u in flight.updates:
        g = round(u["parade_s"] / GRID_S)
        if u["min_coverage"] is not None and g < len(best) and best[g] > 0:
            plan_best.append(u["min_coverage"] / best[g])
    minutes = []
    for m in range(math.ceil(setup.parade.duration_s / 60.0)):
        inside = (times >= 60.0 * m) & (times < 60.0 * (m + 1)) & ok
        minutes.append(round(float(ratio[inside].mean()), 4) if inside.any() else None)
    steps = np.linalg.norm(np.diff(seen.positions, axis=0), axis=2) if len(times) > 1 else None
    goto = [c for c in flight.commands if c["command"] == "goto"]
    moved_km, reshuffle_km = guard_moves(setup, plans)
    return {
        "city": setup.city,
        "vehicles": setup.vehicles,
        "mode": mode,
        "candidates": CANDIDATES[setup.city],
        "parade_s": setup.parade.duration_s,
        "samples": len(times),
        "samples_best_pos": n_ok,
        "ratio_mean": float(np.nanmean(ratio)) if n_ok else None,
        "ratio_mean_uncapped": float(np.nanmean(raw)) if n_ok else None,
        "ratio_median": float(np.nanmedian(ratio)) if n_ok else None,
        "above_best_pct": 100.0 * float(np.mean(raw[ok] > 1.0)) if n_ok else None,
        "unseen_pct": 100.0 * float(np.mean(realized[ok] <= 0)) if n_ok else None,
        "below90_pct": 100.0 * float(np.mean(ratio[ok] < 0.9)) if n_ok else None,
        "worst60_ratio": _worst_window(times, ratio, setup.parade.duration_s),
        "realized_mean": float(realized.mean()) if len(realized) else None,
        "best_mean": float(b.mean()) if len(b) else None,
        "best_zero_pct": 100.0 * float(np.mean(~ok)) if len(b) else None,
        "plan_best_mean": float(np.mean(plan_best)) if plan_best else None,
        "ratio_by_minute": minutes,
        "updates": len(flight.updates),
        "updates_failed": sum(u["status"] != 200 for u in flight.updates),
        "update_errors": [u["error"] for u in flight.updates if u["error"]][:5],
        "plans": len(plans),
        "plans_by_trigger": triggers,
        "plans_per_seq": len(plans) / len(seqs) if seqs else 0.0,
        "gotos": len(goto),
        "gotos_failed": sum(c["result"] not in (None, "ok") for c in goto),
        "holds": sum(c["command"] == "hold" for c in flight.commands),
        "turns": sum(c["command"] == "turn" for c in flight.commands),
        "moving_pct": 100.0 * float(np.mean(seen.speeds_m_s > MOVING_M_S)) if len(times) else 0,
        "flown_km": float(steps.sum()) / 1e3 if steps is not None else 0.0,
        "guard_moves_km": moved_km,
        "reshuffle_km": reshuffle_km,
        "warmup_s": flight.warmup_s,
        "warmup_complete": flight.warmup_complete,
        "wall_s": flight.wall_s,
        "loop_lag_max_s": flight.loop_lag_max_s,
        "sample_late_max_s": flight.sample_late_max_s,
        "update_late_max_s": max((u["late_s"] for u in flight.updates), default=0.0),
        "update_latency_max_ms": max((u["latency_ms"] for u in flight.updates), default=0.0),
        # every sample, so other statistics can be taken from the JSON
        "series": {
            "t_s": [round(float(v), 2) for v in times],
            "realized": [round(float(v), 4) for v in realized],
            "best": [round(float(v), 4) for v in b],
        },
    }


# -- the whole benchmark -------------------------------------------------------------------


def _verdict(ok: bool | None) -> str:
    return "-" if ok is None else ("PASS" if ok else "MISS")


def judge(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The targets, per (city, vehicles): ahead's figures and its margin over reactive."""
    out = []
    pairs: dict[tuple[str, int], dict[str, dict[str, Any]]] = {}
    for row in rows:
        pairs.setdefault((row["city"], row["vehicles"]), {})[row["mode"]] = row
    for (city, vehicles), modes in pairs.items():
        ahead, reactive = modes.get("ahead"), modes.get("reactive")
        verdict: dict[str, Any] = {"city": city, "vehicles": vehicles}
        if ahead is not None:
            r, u = ahead["ratio_mean"], ahead["unseen_pct"]
            verdict["ratio"] = None if r is None else r >= TARGET_RATIO
            verdict["unseen"] = None if u is None else u <= TARGET_UNSEEN_PCT
        if ahead is not None and reactive is not None:
            a, b = ahead["ratio_mean"], reactive["ratio_mean"]
            margin = None if a is None or b is None else a - b
            verdict["margin"] = margin
            verdict["above_reactive"] = None if margin is None else margin >= CLEAR_MARGIN
        out.append(verdict)
    return out


def measure(
    cities: Sequence[str],
    vehicle_counts: Sequence[int],
    modes: Sequence[str],
    opts: Options,
    *,
    quick: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Every (city, vehicles, mode) run, in one process, one after the other."""
    rows: list[dict[str, Any]] = []
    best_grids: dict[str, list[float]] = {}
    for city in cities:
        scenario = SCENARIOS[city]()
        parade = Parade.of(scenario, opts.minutes.get(city))
        city_opts = opts.for_city(city)
        for n in vehicle_counts:
            setup = Setup(city, scenario, parade, n, home_points_enu(scenario, n))
            t = time.perf_counter()
            state = planning_state(setup)
            best = best_on_grid(setup, state)
            best_s = time.perf_counter() - t
            best_grids[f"{city}/{n}"] = [round(float(v), 6) for v in best]
            if progress:
                print(
                    f"  {city}, {n} vehicles: best(t) on {len(best)} moments in {best_s:.0f} s"
                    f" (mean {best.mean():.3f}, zero at {100 * np.mean(best <= 0):.0f} %)",
                    flush=True,
                )
            for mode in modes:
                flight = asyncio.run(fly(setup, mode, city_opts))
                seen = truth(setup, flight)
                realized = realized_mins(setup, state, flight, seen)
                row = evaluate(setup, mode, flight, best, realized, seen)
                row["best_s"] = best_s
                row["speedup"] = city_opts.speedup
                rows.append(row)
                if progress:
                    print(
                        f"  {city}, {n} vehicles, {mode}: ratio {_num(row['ratio_mean'])},"
                        f" unseen {_num(row['unseen_pct'])} %, wall {row['wall_s']:.0f} s",
                        flush=True,
                    )
    verdicts = judge(rows)
    checks = [v.get(k) for v in verdicts for k in ("ratio", "unseen", "above_reactive")]
    return {
        "quick": quick,
        "speedups": {c: opts.for_city(c).speedup for c in cities},
        "stamps": opts.stamps,
        "parade_speed_m_s": PARADE_SPEED_M_S,
        "update_s": UPDATE_S,
        "sample_s": SAMPLE_S,
        "grid_s": GRID_S,
        "targets": {
            "ratio_min": TARGET_RATIO,
            "unseen_pct_max": TARGET_UNSEEN_PCT,
            "above_reactive_by": CLEAR_MARGIN,
        },
        "runs": rows,
        "verdicts": verdicts,
        "best": best_grids,
        "meets_targets": bool(checks) and all(c is True for c in checks),
    }


def _num(v: float | None, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def print_result(result: dict[str, Any]) -> None:
    print(
        f"  parade {PARADE_SPEED_M_S} m/s, an update every {UPDATE_S:g} s, sampled every"
        f" {SAMPLE_S:g} s; PX4 5 m/s + ArduCopter 10 m/s (defaults) faster than life by"
        f" {', '.join(f'{c} {x:g}x' for c, x in result['speedups'].items())},"
        f" timestamps {result['stamps']}; figures over the time best > 0"
    )
    verdicts = {(v["city"], v["vehicles"]): v for v in result["verdicts"]}
    rows = []
    for r in result["runs"]:
        v = verdicts.get((r["city"], r["vehicles"]), {})
        ahead = r["mode"] == "ahead"
        trig = r["plans_by_trigger"]
        other = r["plans"] - trig.get("route", 0) - trig.get("predicted", 0)
        rows.append(
            [
                r["city"],
                r["vehicles"],
                r["mode"],
                f"{_num(r['parade_s'] / 60, 1)}",
                _num(r["ratio_mean"]),
                _verdict(v.get("ratio")) if ahead else "",
                _num(r["unseen_pct"], 2),
                _verdict(v.get("unseen")) if ahead else "",
                _num(r["below90_pct"], 1),
                _num(r["worst60_ratio"]),
                _num(r["plan_best_mean"]),
                _num(r["best_zero_pct"], 0),
                r["updates"] - r["updates_failed"],
                f"{trig.get('route', 0)}/{trig.get('predicted', 0)}/{other}",
                r["gotos"],
                r.get("turns", 0),
                r["holds"],
                _num(r["moving_pct"], 0),
                _num(r["flown_km"], 1),
                _num(r["reshuffle_km"], 1),
                f"{r['wall_s']:.0f}",
                _num(max(r["loop_lag_max_s"], r["sample_late_max_s"]), 1),
            ]
        )
    headers = [
        "city",
        "veh",
        "mode",
        "min",
        "real/best",
        f">={TARGET_RATIO}",
        "unseen%",
        f"<={TARGET_UNSEEN_PCT}",
        "<0.9x%",
        "worst60",
        "plan/best",
        "best0%",
        "upd",
        "plans r/p/o",
        "gotos",
        "turns",
        "holds",
        "moving%",
        "km",
        "swap km",
        "wall s",
        "lag s",
    ]
    print("  " + table(headers, rows).replace("\n", "\n  "))
    for v in result["verdicts"]:
        if "margin" in v:
            print(
                f"  {v['city']}, {v['vehicles']} vehicles: ahead - reactive ="
                f" {_num(v['margin'])} (clearly above: >= {CLEAR_MARGIN})"
                f" {_verdict(v['above_reactive'])}"
            )
    print(
        "  min = parade minutes; real/best: each sample's ratio capped at 1; plans r/p/o ="
        " route / predicted / other triggers; km flown; swap km = guard moves a least-total"
        " matching of old to new guards saves; lag = the event loop's or the sampler's worst"
        " stall, parade s"
    )
    print(f"  targets met: {result['meets_targets']}")


def run(ctx: Any) -> dict[str, Any]:
    """The ``python -m benchmarks`` hook: ``ctx.quick`` plays a few minutes of the report's
    city with 6 vehicles, both modes."""
    quick = bool(getattr(ctx, "quick", False))
    result = _measure_mode(quick)
    print_result(result)
    return result


def _measure_mode(quick: bool, **kwargs: Any) -> dict[str, Any]:
    if quick:
        opts = Options(minutes={"report": QUICK_MINUTES, "munich": QUICK_MINUTES})
        return measure(("report",), (6,), MODES, opts, quick=True, **kwargs)
    return measure(CITIES, VEHICLES, MODES, Options(), **kwargs)


def _csv(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.realized",
        description="Realized coverage of a walking parade on the simulated fleet, reactive "
        "vs ahead (issue #13); see the module docstring.",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"{QUICK_MINUTES:g} minutes of the report's city, 6 vehicles, both modes",
    )
    parser.add_argument(
        "--cities", default=None, help="report,munich (default both; quick: report)"
    )
    parser.add_argument("--vehicles", default=None, help="6,12 (default both; quick: 6)")
    parser.add_argument("--modes", default=",".join(MODES), help="reactive,ahead")
    parser.add_argument(
        "--speedup",
        type=float,
        default=None,
        help="times faster than life, every city (default per city: "
        + ", ".join(f"{c} {x:g}" for c, x in SPEEDUPS.items())
        + ")",
    )
    parser.add_argument(
        "--minutes",
        type=float,
        default=None,
        help="parade minutes in every city (default: the report's whole route, Munich "
        f"{MINUTES['munich']:g}; quick {QUICK_MINUTES:g})",
    )
    parser.add_argument(
        "--stamps",
        choices=("parade", "scaled"),
        default="parade",
        help="route timestamps on the parade's clock (parade, default: the service finds "
        "the rate of its clock to it) or on the wall clock, the parade's durations divided by "
        "the speed-up (scaled)",
    )
    parser.add_argument(
        "--fleet-speed",
        type=float,
        default=1.0,
        help="a diagnostic: the vehicles fly this many times the autopilots' default speeds "
        "(accelerations its square); default 1",
    )
    parser.add_argument(
        "--transit-watch",
        type=float,
        default=None,
        help="seconds of flight between the camera's looks on the way (0: the guard's yaw "
        "all the way; default the dispatcher's, 2)",
    )
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)
    cities = _csv(args.cities) if args.cities else (["report"] if args.quick else list(CITIES))
    if args.vehicles:
        counts = [int(v) for v in _csv(args.vehicles)]
    else:
        counts = [6] if args.quick else list(VEHICLES)
    modes = _csv(args.modes)
    bad_speed = (args.speedup is not None and not args.speedup > 0) or not args.fleet_speed > 0
    bad_speed = bad_speed or (args.transit_watch is not None and not args.transit_watch >= 0)
    if set(cities) - set(SCENARIOS) or not set(modes) <= set(MODES) or bad_speed:
        parser.error(
            "cities: report, munich; modes: reactive, ahead; speedup, fleet-speed > 0; "
            "transit-watch >= 0"
        )
    minutes = dict(MINUTES)
    if args.quick:
        minutes = {c: QUICK_MINUTES for c in minutes}
    if args.minutes is not None:
        minutes = {c: args.minutes for c in minutes}
    speedups = dict(SPEEDUPS) if args.speedup is None else dict.fromkeys(SPEEDUPS, args.speedup)
    opts = Options(
        stamps=args.stamps,
        minutes=minutes,
        speedups=speedups,
        fleet_speed=args.fleet_speed,
        transit_watch_s=args.transit_watch,
    )
    print(f"== {NAME}: {DESCRIPTION}")
    result = measure(cities, counts, modes, opts, quick=args.quick)
    print_result(result)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
