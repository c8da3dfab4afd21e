"""Endurance: a 3-hour event flown on simulated batteries (issue #14's benchmark target).

The target, verbatim: "The report's parade stretched to a 3-hour event (simulated faster than
life, every rate scaled alike), 6 guards, 25-minute batteries, 10-minute swap: with the number
of spares the service says it needs, S guards are on station > 99 % of the time (print the
time with fewer, and the longest gap), no vehicle lands below its reserve, and no autopilot
battery failsafe ever triggers. With one spare fewer than it asked for, the run shows where
coverage is lost (so the number is honest)."

The spares
    The count comes from the service's own computation, the one ``paradeguard spares`` makes
    (:mod:`service.spares`: the live relief schedule's flight times -- legs 1.25 x the straight
    distance with the acceleration, the take-off climb to the transit layer and the landing's
    descent at the slowest autopilot's default rates -- and its 30 s overlap and margin) for
    this fleet's autopilots (PX4 and ArduPilot) with the :data:`RESERVE_PERCENT` reserve:
    :data:`GUARDS` guards, the event's hours, 25-minute batteries, a 10-minute swap, and a leg
    of the longest straight distance from a vehicle's home to a point of the route at the
    slowest vehicle's default cruise speed (PX4's 5 m/s).

The event
    The report's city (:func:`planner.scenarios.report_city`); its 37 route steps spread
    evenly over the event (step ``k`` posted at ``k x event / 37``: an update every ~4.9
    parade minutes). One mission, ``auto_dispatch``, ``robots`` 6, every vehicle listed,
    reactive (updates minutes apart: prediction is not what is measured here). The vehicles:
    the simulator at the autopilots' default speeds (half PX4, half ArduCopter, 25-minute
    batteries, :func:`benchmarks.sim_service.real_speed_configs`), each on its own home on
    the free ground nearest the route's start (:func:`service.demo.home_points_enu`, 15 m
    apart), all ``X`` times faster than life (speeds x X, accelerations x X^2, the battery
    and the autopilots' battery timers X times faster). Before the event, the first step's
    guards take off and form up (the warm-up, not measured: the spares computation counts the
    first guards on station, full, at the event's start); the event's clock starts when the
    last is there. Run twice in one process: with ``6 + spares`` vehicles, and with one fewer.

Scaled alike
    The service's relief settings are divided by X (``relief_swap_min`` 10/X,
    ``relief_overlap_s`` and ``relief_margin_s`` 30/X, ``relief_period_s`` 2/X but at least
    :data:`MIN_PERIOD_S`, ``relief_endurance_min`` 25/X -- the fleet file gives none -- and
    ``relief_horizon_min`` the event's length / X, ``relief_stagger_s`` the count's / X). So
    are two constants of the service that are seconds of life but no setting
    (:data:`SCALED_CONSTANTS`: the arming and touch-down allowances of
    :mod:`service.relief_view`, and how far a launch must move to be news). They are patched
    for the run and restored after; the printout says so. The dispatcher's flight durations
    (:data:`benchmarks.sim_service.FLIGHT_DURATIONS`: the longest wait for airspace, the pause
    before a refused arming is tried again) are its life defaults / X
    (:func:`benchmarks.sim_service.scaled_fleet_options`): before they were, a flight home
    held up by a crossing relief waited 15 wall seconds -- 225 parade seconds, 15 % of a
    battery -- before it fell back to RTL, and landed under its reserve. The motion deadline's
    margin and the stall time stay the bench's: they allow for telemetry and the loop, which
    run at wall-clock rates.

The ground crew
    A vehicle that landed and disarmed gets a fresh battery
    (``SimHandle.swap_battery(power_cycle_s=0.0)``) :data:`SWAP_MIN` parade minutes later.

Measured, every :data:`SAMPLE_S` parade seconds (the simulator's true positions, states and
batteries, under its lock; the mission's latest plan; the dispatcher's pilots; the service's
``relief_flight`` events), each sample weighted by the time to the next:

held
    A guard of the latest plan is **held** when an airborne vehicle (a) is its vehicle, within
    :data:`ON_STATION_M` of it horizontally and vertically, or (b) is its vehicle and its
    pilot is flying an order whose last point is that guard (moving to it: a re-plan's move,
    the last metres after a hand-over), or (c) is the relief waiting for it (between the
    ``waiting`` and ``handed_over`` events of a relief of its vehicle) within
    :data:`WAITING_M` of it, or (d) is its vehicle and the plan is younger than
    :data:`DISPATCH_GRACE_S` wall seconds (its dispatch is starting: in life a fraction of a
    second, X times that in parade time here). **Strictly on station**: (a) only. Guards the
    plan lacks (a plan with fewer than 6) are not held.
gaps
    The intervals with fewer than 6 held: the time with fewer, the longest, and for each its
    start, length, least held and the vehicles whose guards were not held.

Also: every touch-down's battery (the simulator's, at the sample it lands; the service's
``landed`` event's), the least against the reserve; every battery failsafe the simulated
autopilots triggered (``SimHandle.battery_failsafes``); the ``relief_flight`` actions counted;
the plans by trigger and the time the latest plan had fewer than 6 guards; the relief
schedule's ``short`` warnings; and whether the loop kept up (the event loop's worst stall, the
sampler's and the route updates' worst lateness, parade seconds).

Targets, printed PASS/MISS, never asserted: all 6 held > 99 % of the time with the service's
spares; no landing below the reserve; no failsafe.

``python -m benchmarks.endurance [--speedup X] [--hours H] [--quick]``; ``python -m benchmarks
--only endurance`` runs the full event (``--quick``: :data:`QUICK_HOURS`).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import logging
import math
import sys
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import numpy.typing as npt

import service.relief_flights
import service.relief_monitor
import service.relief_view
import service.spares
from benchmarks.common import table
from benchmarks.sim_service import (
    FLIGHT_DURATIONS,
    real_speed_configs,
    scaled_fleet_options,
    service_on_sims,
    wait,
)
from fleet.sim import SimConfig, SimHandle
from fleet.types import Autopilot, GeoPosition
from planner.endurance import SparesResult, spares_required
from planner.scenarios import ParadeScenario, report_city
from service.demo import home_points_enu
from service.dispatch import DispatchConfig
from service.dispatch.dispatcher import Dispatcher
from service.endurance_view import ARDUPILOT_RESERVE_PERCENT
from service.errors import ServiceError
from service.events import EventKind
from service.frames import LocalFrame
from service.plan_geojson import guards_of
from service.scenario_geojson import route_feature, scenario_frame, scenario_mission_body
from service.schemas import PlanPublic
from service.store import CommandRecord

NAME = "endurance"
DESCRIPTION = "a 3-hour event on 25-minute batteries: the service's spares, and one fewer (#14)"

FloatArray = npt.NDArray[np.float64]

GUARDS = 6
EVENT_H = 3.0
QUICK_HOURS = 0.75
ENDURANCE_MIN = 25.0
SWAP_MIN = 10.0
#: Times faster than life (see README "Endurance (3-hour event)": the loop keeps up at 15x
#: with 13 simulated vehicles on two shared cores, its worst stall a few parade seconds).
SPEEDUP = 15.0
#: The relief monitor's least period, wall seconds (a schedule is a few ms of CPU per round,
#: but 13 vehicles' pilots share the loop).
MIN_PERIOD_S = 0.2
#: Parade seconds between samples.
SAMPLE_S = 0.5
#: A vehicle this close to its guard (horizontally, and vertically), metres, is on station.
ON_STATION_M = 3.0
#: A waiting relief this close to the guard (horizontally), metres, holds it (it waits the
#: mission's separation, 10 m, away).
WAITING_M = 20.0
#: An order whose last point is this close to a guard (horizontally), metres, flies to it.
ORDER_TO_GUARD_M = 1.0
#: Wall seconds a new plan's dispatch is given to start its vehicles (module docstring, (d)).
DISPATCH_GRACE_S = 0.3
#: Candidates of the mission (the report's city benchmarks' own).
CANDIDATES = 1024
#: The warm-up's longest wait for the first formation, parade seconds.
WARMUP_S = 600.0
#: The target share of time with every guard held.
TARGET_HELD = 0.99
#: The landing reserve of the count and of every vehicle: half the fleet is ArduCopter, whose
#: low-voltage failsafe trips at about 24.5 % (service.endurance_view.ARDUPILOT_RESERVE_PERCENT;
#: with the 20 % default every ArduCopter landed in its failsafe).
RESERVE_PERCENT: float = ARDUPILOT_RESERVE_PERCENT
#: Service constants that are seconds of life but no setting: (module, name).
SCALED_CONSTANTS: tuple[tuple[Any, str], ...] = (
    (service.relief_view, "ARM_S"),
    (service.relief_view, "TOUCHDOWN_S"),
    (service.relief_monitor, "MOVE_S"),
)
#: Plans asked for per page.
PAGE = 100


# -- the spares --------------------------------------------------------------------------------


def longest_leg_m(scenario: ParadeScenario, homes: FloatArray) -> float:
    """The longest straight distance from a home to a point of the route (every 5 m)."""
    route = np.asarray(scenario.route, dtype=np.float64)
    points = [route[0]]
    for a, b in itertools.pairwise(route):
        n = max(1, math.ceil(float(np.linalg.norm(b - a)) / 5.0))
        points += [a + (b - a) * (i / n) for i in range(1, n + 1)]
    pts = np.asarray(points)
    return float(np.linalg.norm(homes[:, None, :] - pts[None, :, :], axis=2).max())


def slowest_cruise_m_s() -> float:
    """The slowest default cruise speed of the fleet's autopilots (life m/s)."""
    home = GeoPosition(0.0, 0.0, 0.0)
    speeds = [
        SimConfig(sysid=1, autopilot=a, home=home).max_speed_m_s
        for a in (Autopilot.PX4, Autopilot.ARDUPILOT)
    ]
    return float(min(s for s in speeds if s is not None))


def spares_for(hours: float, leg_m: float, speed_m_s: float) -> SparesResult:
    """What ``paradeguard spares`` answers for the event: its own option parser (so its
    defaults) and its own conversion to the planner's problem."""
    parser = argparse.ArgumentParser()
    service.spares.add_arguments(parser)
    args = parser.parse_args(
        [
            f"--guards={GUARDS}",
            f"--event-min={60.0 * hours}",
            f"--endurance-min={ENDURANCE_MIN}",
            f"--swap-min={SWAP_MIN}",
            f"--reserve-pct={RESERVE_PERCENT}",
            f"--distance-m={leg_m}",
            f"--speed={speed_m_s}",
            "--autopilot=px4",
            "--autopilot=ardupilot",
        ]
    )
    # the private conversion is used on purpose: the CLI's count, not a re-implementation
    return spares_required(service.spares._problem(args))


# -- the service's clock -----------------------------------------------------------------------


def relief_settings(speedup: float, event_s: float, stagger_s: float) -> dict[str, Any]:
    """The relief settings of life, divided by the speed-up (module docstring); the service
    runs with the stagger the count was made with."""
    x = speedup
    return {
        "relief_stagger_s": stagger_s / x,
        "relief_swap_min": SWAP_MIN / x,
        "relief_overlap_s": 30.0 / x,
        "relief_margin_s": 30.0 / x,
        "relief_period_s": max(2.0 / x, MIN_PERIOD_S),
        "relief_endurance_min": ENDURANCE_MIN / x,
        "relief_reserve_percent": RESERVE_PERCENT,
        "relief_horizon_min": event_s / 60.0 / x,
    }


@contextlib.contextmanager
def scaled_constants(speedup: float) -> Iterator[dict[str, tuple[float, float]]]:
    """:data:`SCALED_CONSTANTS` divided by ``speedup`` while the block runs; yields
    ``name -> (life, scaled)``."""
    saved = [(m, n, getattr(m, n)) for m, n in SCALED_CONSTANTS]
    try:
        for m, n, v in saved:
            setattr(m, n, v / speedup)
        yield {f"{m.__name__}.{n}": (v, v / speedup) for m, n, v in saved}
    finally:
        for m, n, v in saved:
            setattr(m, n, v)


# -- one run -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Guard:
    vehicle: str
    en: tuple[float, float]
    alt_amsl_m: float


@dataclass
class Gap:
    """An interval with fewer than 6 guards held (parade seconds from the event's start)."""

    start_s: float
    end_s: float
    least_held: int
    least_plan_guards: int
    unheld: set[str] = field(default_factory=set)
    where: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: each unheld vehicle's state as the gap began and as it ended (held_guards' notes)
    states: dict[str, list[str]] = field(default_factory=dict)

    def as_json(self) -> dict[str, Any]:
        return {
            "start_min": round(self.start_s / 60.0, 2),
            "duration_s": round(self.end_s - self.start_s, 1),
            "least_held": self.least_held,
            "least_plan_guards": self.least_plan_guards,
            "unheld": sorted(self.unheld),
            "where_en": {v: [round(c, 1) for c in p] for v, p in sorted(self.where.items())},
            "states": dict(sorted(self.states.items())),
        }


@dataclass
class Run:
    """What one fleet's event recorded."""

    vehicles: int
    spares: int
    event_s: float
    samples: int = 0
    total_s: float = 0.0
    all_held_s: float = 0.0
    all_strict_s: float = 0.0
    guard_s_lost: float = 0.0
    plan_short_s: float = 0.0
    gaps: list[Gap] = field(default_factory=list)
    strict_gaps: list[tuple[float, float]] = field(default_factory=list)
    landings: list[dict[str, Any]] = field(default_factory=list)
    swaps: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    shorts: list[dict[str, Any]] = field(default_factory=list)
    plans: list[dict[str, Any]] = field(default_factory=list)
    failsafes: dict[str, list[str]] = field(default_factory=dict)
    held_by_10min: list[float] = field(default_factory=list)
    warmup_s: float = 0.0
    warmup_complete: bool = False
    wall_s: float = 0.0
    loop_lag_max_s: float = 0.0
    sample_late_max_s: float = 0.0
    update_late_max_s: float = 0.0
    updates_failed: int = 0
    dropped_events: int = 0
    airspace_waits: list[dict[str, Any]] = field(default_factory=list)
    flights_home: list[dict[str, Any]] = field(default_factory=list)
    #: the commands to each long gap's vehicles (the unheld and their reliefs) around it
    gap_commands: list[dict[str, Any]] = field(default_factory=list)


class _AirspaceWaits(logging.Handler):
    """The pilots' waits for airspace (their INFO log lines: who waited, for what, why),
    parade-timed: two vehicles each waiting for the other show as a pair naming each other."""

    def __init__(self, rows: list[dict[str, Any]], clock: Any) -> None:
        super().__init__(logging.INFO)
        self.rows, self.clock = rows, clock

    def emit(self, record: logging.LogRecord) -> None:
        if record.levelno >= logging.WARNING:  # printed as before (Python's last resort)
            print(record.getMessage(), file=sys.stderr)
            return
        args = record.args
        if "waits for airspace" not in str(record.msg) or not isinstance(args, tuple):
            return
        vehicle, command, _, why = (str(a) for a in args)
        self.rows.append(
            {"t_min": round(self.clock() / 60.0, 3), "vehicle": vehicle, "command": command,
             "why": why}
        )  # fmt: skip


@contextlib.contextmanager
def _capture_waits(rows: list[dict[str, Any]], clock: Any) -> Iterator[None]:
    pilots = logging.getLogger("service.dispatch.pilot")
    handler, level, propagate = _AirspaceWaits(rows, clock), pilots.level, pilots.propagate
    pilots.addHandler(handler)
    # INFO for this handler only (it prints the warnings itself)
    pilots.setLevel(logging.INFO)
    pilots.propagate = False
    try:
        yield
    finally:
        pilots.removeHandler(handler)
        pilots.setLevel(level)
        pilots.propagate = propagate


def _guards(plan: PlanPublic | None, frame: LocalFrame, alt_amsl_m: float) -> list[Guard]:
    """The plan's guards, in the frame, at the mission's guard altitude (as its pilots fly)."""
    if plan is None:
        return []
    out = []
    for g in guards_of(plan):
        c = g.geometry.coordinates
        e, n = frame.to_enu(np.array([c[0], c[1]]), field="plan").reshape(2)
        out.append(Guard(g.properties.vehicle, (float(e), float(n)), alt_amsl_m))
    return out


@dataclass
class _Truth:
    en: tuple[float, float]
    alt: float
    in_air: bool
    armed: bool
    percent: float


def _read(handles: Sequence[SimHandle], ids: Sequence[str], frame: LocalFrame) -> dict[str, _Truth]:
    raw = []
    for h in handles:
        with h.link.lock:
            v = h.vehicle
            p = v.position()
            raw.append((p.lon, p.lat, p.alt_amsl_m, v.in_air, v.armed, v.battery.percent))
    en = frame.to_enu(np.array([(r[0], r[1]) for r in raw]), field="telemetry").reshape(-1, 2)
    return {
        vid: _Truth((float(en[i, 0]), float(en[i, 1])), r[2], r[3], r[4], r[5])
        for i, (vid, r) in enumerate(zip(ids, raw, strict=True))
    }


class _Reliefs:
    """Relief phases from the service's ``relief_flight`` events: who waits for whom."""

    def __init__(self) -> None:
        self.waiting_for: dict[str, str] = {}  # tired vehicle -> its waiting relief

    def on(self, vehicle: str, data: dict[str, Any]) -> None:
        action = data.get("action")
        if action == "waiting" and data.get("relieves"):
            self.waiting_for[str(data["relieves"])] = vehicle
        elif action in ("handed_over", "cancelled", "failed", "launched"):
            for tired, relief in list(self.waiting_for.items()):
                if relief == vehicle:
                    del self.waiting_for[tired]


def held_guards(
    guards: Sequence[Guard],
    truth: dict[str, _Truth],
    dispatcher: Dispatcher,
    reliefs: _Reliefs,
    frame: LocalFrame,
    starting: bool = False,
) -> tuple[list[bool], list[bool], list[str]]:
    """Per guard: held, strictly on station (module docstring), and its vehicle's state --
    ``air``/``ground``, its pilot's state, how far from the guard -- to tell a gap's cause."""
    held, strict, notes = [], [], []
    for g in guards:
        t = truth.get(g.vehicle)
        airborne = t is not None and t.in_air
        on = (
            t is not None
            and airborne
            and math.dist(t.en, g.en) <= ON_STATION_M
            and abs(t.alt - g.alt_amsl_m) <= ON_STATION_M
        )
        moving = False
        # state() starts no pilot; pilot() is asked only of one that is flying
        if not on and airborne and dispatcher.state(g.vehicle) == "flying":
            order = dispatcher.pilot(g.vehicle).order
            if order is not None and order.path:
                last = order.path[-1]
                end = frame.to_enu(np.array([last.lon, last.lat]), field="order").reshape(2)
                moving = math.dist((float(end[0]), float(end[1])), g.en) <= ORDER_TO_GUARD_M
        waiting = False
        relief = reliefs.waiting_for.get(g.vehicle)
        if relief is not None:
            r = truth.get(relief)
            waiting = r is not None and r.in_air and math.dist(r.en, g.en) <= WAITING_M
        strict.append(on)
        held.append(on or moving or waiting or (starting and airborne))
        far = "?" if t is None else f"{math.dist(t.en, g.en):.0f} m"
        where = "air" if airborne else "ground"
        notes.append(f"{where}, {dispatcher.state(g.vehicle)}, {far}")
    return held, strict, notes


@dataclass
class _Sample:
    t_s: float
    plan_guards: int
    held: int
    strict: int
    unheld: tuple[str, ...]
    where: tuple[tuple[float, float], ...]
    notes: tuple[str, ...] = ()


async def _loop_lag(out: list[float], poll_s: float = 0.02) -> None:
    """The event loop's worst stall (a planning step or a slow handler holding it)."""
    while True:
        t = time.monotonic()
        await asyncio.sleep(poll_s)
        out[0] = max(out[0], time.monotonic() - t - poll_s)


async def _plans(
    client: httpx.AsyncClient, url: str, headers: dict[str, str]
) -> list[dict[str, Any]]:
    """Every plan of the mission, every revision: seq, revision, trigger, robots."""
    plans: dict[tuple[int, int], dict[str, Any]] = {}
    after = -1
    while True:
        r = await client.get(
            f"{url}/plans", params={"after_seq": after, "limit": PAGE}, headers=headers
        )
        r.raise_for_status()
        page = r.json()["data"]
        for plan in page:
            p = plan["properties"]
            plans[(p["seq"], p["revision"])] = {
                "seq": p["seq"],
                "revision": p["revision"],
                "trigger": p.get("trigger", "route"),
                "robots": p["robots"],
                "guards": sum(f["properties"].get("kind") == "guard" for f in plan["features"]),
                "min_coverage": p["min_coverage"],
            }
        if len(page) < PAGE:
            break
        last = max(p["properties"]["seq"] for p in page)
        after = last - 1 if last - 1 > after else last
    return [plans[k] for k in sorted(plans)]


async def fly_event(
    scenario: ParadeScenario,
    homes_enu: FloatArray,
    spares: int,
    event_s: float,
    speedup: float,
    stagger_s: float,
    progress: bool = True,
) -> Run:
    """One fleet of ``GUARDS + spares`` vehicles through the event (module docstring)."""
    x = speedup
    n = GUARDS + spares
    frame = scenario_frame(scenario)
    ground = scenario.geodetic_origin[2]
    lonlat = frame.to_lonlat(homes_enu[:n])
    homes = [GeoPosition(float(lat), float(lon), ground) for lon, lat in lonlat]
    ids = [f"d{i}" for i in range(1, n + 1)]
    run = Run(vehicles=n, spares=spares, event_s=event_s)
    started = time.perf_counter()
    configs = real_speed_configs(homes, x)
    options = scaled_fleet_options(x)
    async with service_on_sims(configs, relief_settings(x, event_s, stagger_s), options) as (
        client,
        link,
        sims,
        headers,
    ):
        body = scenario_mission_body(
            scenario,
            vehicles=ids,
            robots=GUARDS,
            candidates=CANDIDATES,
            auto_dispatch=True,
            anticipation={"mode": "reactive"},
        )
        r = await client.post("/v1/missions", json=body, headers=headers)
        r.raise_for_status()
        mission = int(r.json()["id"])
        url = f"/v1/missions/{mission}"
        missions, dispatcher = link.missions, link.dispatcher
        assert missions is not None
        spec = missions.get(mission)
        guard_alt = spec.origin.ground_alt_amsl_m + spec.camera.altitude_m
        handles = {f"d{h.sysid}": h for h in sims.handles}
        ordered = [handles[v] for v in ids]
        reliefs = _Reliefs()
        t0: list[float] = []  # the event's start (monotonic), once formed

        def parade_s() -> float:
            return (time.monotonic() - t0[0]) * x if t0 else 0.0

        with (
            link.bus.subscription(
                maxsize=1_000_000, kinds={EventKind.RELIEF_FLIGHT, EventKind.RELIEF}
            ) as sub,
            _capture_waits(run.airspace_waits, parade_s),
        ):

            async def drain() -> None:
                short = False
                while True:
                    try:
                        ev = await sub.get()
                    except ServiceError:  # closed, or dropped as too slow (counted)
                        run.dropped_events = sub.undelivered
                        return
                    t = parade_s() if t0 else -1.0
                    if ev.type is EventKind.RELIEF_FLIGHT and ev.vehicle is not None:
                        reliefs.on(ev.vehicle, ev.data)
                        keep = (
                            "relieves",
                            "battery_percent",
                            "note",
                            "revision",
                            "airborne",
                            "path_m",
                            "straight_m",
                        )
                        run.events.append(
                            {
                                "t_min": round(t / 60.0, 3),
                                "vehicle": ev.vehicle,
                                "action": ev.data.get("action"),
                                **{k: ev.data[k] for k in keep if k in ev.data},
                            }
                        )
                    elif ev.type is EventKind.RELIEF and bool(ev.data.get("short")) != short:
                        short = not short
                        run.shorts.append(
                            {
                                "t_min": round(t / 60.0, 3),
                                "short": short,
                                "guards": ev.data.get("guards"),
                                "guards_kept": ev.data.get("guards_kept"),
                                "message": ev.data.get("message"),
                            }
                        )

            drainer = asyncio.create_task(drain())
            # the warm-up: the first step's guards take off and form up
            w0 = time.monotonic()
            first = route_feature(scenario.instances[0], frame, 1, step=0)
            r = await client.post(f"{url}/route", json=first, headers=headers)
            r.raise_for_status()
            flying = [
                f["properties"]["vehicle"]
                for f in r.json()["features"]
                if f["properties"].get("kind") == "guard"
            ]
            run.warmup_complete = await wait(
                lambda: all(dispatcher.state(v) == "arrived" for v in flying),
                WARMUP_S / x,
                poll_s=0.05,
            )
            run.warmup_s = (time.monotonic() - w0) * x
            t0.append(time.monotonic())
            end = t0[0] + event_s / x
            lag = [0.0]
            lag_task = asyncio.create_task(_loop_lag(lag))
            samples: list[_Sample] = []

            async def sample() -> None:
                cache: tuple[tuple[int, int], list[Guard]] | None = None
                plan_seen = time.monotonic()
                was_air = {v: True for v in flying}
                flown = {v: v in flying for v in ids}
                grounded: dict[str, float] = {}
                k = 0
                while (due := t0[0] + k * SAMPLE_S / x) <= end:
                    if (delay := due - time.monotonic()) > 0:
                        await asyncio.sleep(delay)
                    run.sample_late_max_s = max(run.sample_late_max_s, (time.monotonic() - due) * x)
                    t = parade_s()
                    plan = missions.latest_plan(mission)
                    key = (
                        (-1, -1)
                        if plan is None
                        else (plan.properties.seq, plan.properties.revision)
                    )
                    if cache is None or cache[0] != key:
                        cache = (key, _guards(plan, frame, guard_alt))
                        plan_seen = time.monotonic()
                    guards = cache[1]
                    truth = _read(ordered, ids, frame)
                    starting = time.monotonic() - plan_seen < DISPATCH_GRACE_S
                    held, strict, notes = held_guards(
                        guards, truth, dispatcher, reliefs, frame, starting
                    )
                    samples.append(
                        _Sample(
                            t,
                            len(guards),
                            sum(held),
                            sum(strict),
                            tuple(g.vehicle for g, h in zip(guards, held, strict=True) if not h),
                            tuple(g.en for g, h in zip(guards, held, strict=True) if not h),
                            tuple(n for n, h in zip(notes, held, strict=True) if not h),
                        )
                    )
                    for v, tr in truth.items():
                        if was_air.get(v, False) and not tr.in_air:
                            run.landings.append(
                                {
                                    "t_min": round(t / 60.0, 3),
                                    "vehicle": v,
                                    "percent": round(tr.percent, 2),
                                    "autopilot": handles[v].autopilot.value,
                                }
                            )
                        was_air[v] = tr.in_air
                        # the ground crew: a fresh battery SWAP_MIN after the disarm
                        if tr.in_air or tr.armed:
                            flown[v] = flown[v] or tr.in_air
                            grounded.pop(v, None)
                        elif flown[v]:
                            since = grounded.setdefault(v, t)
                            if t - since >= SWAP_MIN * 60.0:
                                ok = handles[v].swap_battery(power_cycle_s=0.0)
                                run.swaps.append(
                                    {
                                        "t_min": round(t / 60.0, 3),
                                        "vehicle": v,
                                        "ok": ok,
                                        "percent_before": round(tr.percent, 2),
                                    }
                                )
                                flown[v] = not ok
                                grounded.pop(v, None)
                    k += 1

            sampler = asyncio.create_task(sample())
            steps = scenario.steps
            for k in range(1, steps):
                due = t0[0] + k * event_s / steps / x
                if (delay := due - time.monotonic()) > 0:
                    await asyncio.sleep(delay)
                run.update_late_max_s = max(run.update_late_max_s, (time.monotonic() - due) * x)
                body = route_feature(scenario.instances[k], frame, k + 1, step=k)
                r = await client.post(f"{url}/route", json=body, headers=headers)
                run.updates_failed += r.status_code != 200
                if progress:
                    print(
                        f"    {parade_s() / 60:6.1f} min: step {k} posted ({r.status_code}),"
                        f" {len(run.landings)} landings, {len(run.swaps)} swaps",
                        flush=True,
                    )
            await sampler
            lag_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await lag_task
            run.loop_lag_max_s = lag[0] * x
            run.plans = await _plans(client, url, headers)
            run.failsafes = {
                v: h.battery_failsafes for v, h in handles.items() if h.battery_failsafes
            }
            t0_wall = datetime.now(UTC) - timedelta(seconds=time.monotonic() - t0[0])
            commands = _all_commands(dispatcher, mission)
            run.flights_home = flights_home(run.events, commands, t0_wall, x, guard_alt)
            drainer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await drainer
    run.wall_s = time.perf_counter() - started
    _summarize(run, samples, event_s)
    run.gap_commands = gap_commands(run.gaps, run.events, commands, t0_wall, x)
    return run


def _summarize(run: Run, samples: list[_Sample], event_s: float) -> None:
    """Time-weighted figures and the gaps from the samples (each holds until the next)."""
    if not samples:
        return
    ts = np.array([s.t_s for s in samples] + [event_s])
    w = np.clip(np.diff(ts), 0.0, None)
    held = np.array([s.held for s in samples])
    strict = np.array([s.strict for s in samples])
    plan = np.array([s.plan_guards for s in samples])
    run.samples = len(samples)
    run.total_s = float(w.sum())
    run.all_held_s = float(w[held >= GUARDS].sum())
    run.all_strict_s = float(w[strict >= GUARDS].sum())
    run.guard_s_lost = float((w * np.clip(GUARDS - held, 0, None)).sum())
    run.plan_short_s = float(w[plan < GUARDS].sum())
    gap: Gap | None = None
    for i, s in enumerate(samples):
        if s.held < GUARDS:
            if gap is None:
                gap = Gap(s.t_s, ts[i + 1], s.held, s.plan_guards)
                gap.where = dict(zip(s.unheld, s.where, strict=True))
            gap.end_s = float(ts[i + 1])
            gap.least_held = min(gap.least_held, s.held)
            gap.least_plan_guards = min(gap.least_plan_guards, s.plan_guards)
            gap.unheld |= set(s.unheld)
            for v, p in zip(s.unheld, s.where, strict=True):
                gap.where.setdefault(v, p)
            for v, n in zip(s.unheld, s.notes, strict=True):
                seen = gap.states.setdefault(v, [n])
                seen[1:] = [n] if n != seen[0] else []
        elif gap is not None:
            run.gaps.append(gap)
            gap = None
    if gap is not None:
        run.gaps.append(gap)
    start: float | None = None
    for s in samples:
        if s.strict < GUARDS and start is None:
            start = s.t_s
        elif s.strict >= GUARDS and start is not None:
            run.strict_gaps.append((start, s.t_s))
            start = None
    if start is not None:
        run.strict_gaps.append((start, event_s))
    bins = max(1, math.ceil(event_s / 600.0))
    for b in range(bins):
        inside = (ts[:-1] >= 600.0 * b) & (ts[:-1] < 600.0 * (b + 1))
        total = float(w[inside].sum())
        run.held_by_10min.append(
            round(float(w[inside & (held >= GUARDS)].sum()) / total, 4) if total > 0 else 1.0
        )


def _all_commands(dispatcher: Dispatcher, mission: int) -> list[CommandRecord]:
    """The mission's whole command log (the store pages it)."""
    out: list[CommandRecord] = []
    while page := dispatcher.store.commands(
        mission_id=mission, after_id=out[-1].id if out else None
    ):
        out.extend(page)
    return out


def flights_home(
    events: list[dict[str, Any]],
    commands: list[CommandRecord],
    t0_wall: datetime,
    speedup: float,
    guard_amsl_m: float,
) -> list[dict[str, Any]]:
    """Each flight home (a ``home`` event to the vehicle's next ``landing``, ``returning`` or
    ``landed``): parade seconds, battery used, the path and straight distances, and the
    highest goto above the guard altitude (its transit layer) -- what the schedule's landing
    time has to count."""
    out: list[dict[str, Any]] = []
    open_: dict[str, dict[str, Any]] = {}
    for e in events:
        vid = e["vehicle"]
        if e["action"] == "home" and vid not in open_:
            open_[vid] = e
        elif e["action"] in ("landing", "returning", "landed") and vid in open_:
            start = open_.pop(vid)
            a = t0_wall + timedelta(seconds=60.0 * start["t_min"] / speedup)
            b = t0_wall + timedelta(seconds=60.0 * e["t_min"] / speedup)
            alts = [
                json.loads(c.payload).get("alt_amsl_m")
                for c in commands
                if c.vehicle == vid and c.command == "goto" and a <= c.sent_at <= b
            ]
            alts = [float(z) for z in alts if z is not None]
            out.append(
                {
                    "t_min": start["t_min"],
                    "vehicle": vid,
                    "end": e["action"],
                    "flight_s": round(60.0 * (e["t_min"] - start["t_min"]), 1),
                    "battery_percent": start.get("battery_percent"),
                    "path_m": start.get("path_m"),
                    "straight_m": start.get("straight_m"),
                    "top_above_guard_m": round(max(alts) - guard_amsl_m, 1) if alts else None,
                    "gotos": len(alts),
                }
            )
    return out


#: Gaps at least this long (parade s) get their vehicles' commands in the JSON, from this long
#: before them to their end.
GAP_LOG_MIN_S, GAP_LOG_BEFORE_S = 10.0, 120.0


def gap_commands(
    gaps: list[Gap],
    events: list[dict[str, Any]],
    commands: list[CommandRecord],
    t0_wall: datetime,
    speedup: float,
) -> list[dict[str, Any]]:
    """For each gap of :data:`GAP_LOG_MIN_S` or more, the commands sent to its unheld vehicles
    and to the reliefs of those vehicles from :data:`GAP_LOG_BEFORE_S` before it to its end
    (parade minutes, command, result, error, payload): what a run's long gap needs to be
    explained (run T's 185 s gap was a spare on the ground with its pilot "flying")."""
    out: list[dict[str, Any]] = []
    for g in gaps:
        if g.end_s - g.start_s < GAP_LOG_MIN_S:
            continue
        lo, hi = g.start_s - GAP_LOG_BEFORE_S, g.end_s
        who = set(g.unheld) | {
            e["vehicle"]
            for e in events
            if e.get("relieves") in g.unheld and lo <= 60.0 * e["t_min"] <= hi
        }
        rows = []
        for c in commands:
            t = (c.sent_at - t0_wall).total_seconds() * speedup
            if c.vehicle in who and lo <= t <= hi:
                rows.append(
                    {
                        "t_min": round(t / 60.0, 3),
                        "vehicle": c.vehicle,
                        "command": c.command,
                        "result": c.result,
                        "error": c.error,
                        "payload": c.payload[:200],
                    }
                )
        out.append(
            {"start_min": round(g.start_s / 60.0, 2), "vehicles": sorted(who), "commands": rows}
        )
    return out


def _transits(events: list[dict[str, Any]]) -> list[float]:
    """Parade seconds from each relief's ``launched`` to its ``waiting``."""
    launched: dict[str, float] = {}
    out = []
    for e in events:
        if e["action"] == "launched":
            launched[e["vehicle"]] = e["t_min"]
        elif e["action"] == "waiting" and e["vehicle"] in launched:
            out.append(60.0 * (e["t_min"] - launched.pop(e["vehicle"])))
    return out


def run_json(run: Run) -> dict[str, Any]:
    """One fleet's figures (module docstring)."""
    total = run.total_s or 1.0
    actions = Counter(str(e["action"]) for e in run.events if e["t_min"] >= 0)
    landed = [e["battery_percent"] for e in run.events if e["action"] == "landed"]
    landed = [p for p in landed if p is not None]
    least_truth = min((g["percent"] for g in run.landings), default=None)
    gaps = sorted(run.gaps, key=lambda g: g.end_s - g.start_s, reverse=True)
    strict_longest = max((b - a for a, b in run.strict_gaps), default=0.0)
    triggers = Counter(p["trigger"] for p in run.plans)
    fewer = [p for p in run.plans if p["guards"] < GUARDS]
    transits = _transits(run.events)
    return {
        "vehicles": run.vehicles,
        "spares": run.spares,
        "event_min": run.event_s / 60.0,
        "samples": run.samples,
        "all_held_pct": 100.0 * run.all_held_s / total,
        "fewer_held_s": run.total_s - run.all_held_s,
        "longest_gap_s": (gaps[0].end_s - gaps[0].start_s) if gaps else 0.0,
        "gaps": len(gaps),
        "guard_min_lost": run.guard_s_lost / 60.0,
        "all_strict_pct": 100.0 * run.all_strict_s / total,
        "fewer_strict_s": run.total_s - run.all_strict_s,
        "longest_strict_gap_s": strict_longest,
        "plan_short_min": run.plan_short_s / 60.0,
        "plans_fewer_guards": len(fewer),
        "plans_by_trigger": dict(triggers),
        "landings": len(run.landings),
        "least_landing_pct": least_truth,
        "least_landed_event_pct": min(landed, default=None),
        "below_reserve": [g for g in run.landings if g["percent"] < RESERVE_PERCENT],
        "failsafes": run.failsafes,
        "relief_actions": dict(sorted(actions.items())),
        "swaps": len(run.swaps),
        "swaps_refused": sum(not s["ok"] for s in run.swaps),
        "transit_s_median": float(np.median(transits)) if transits else None,
        "transit_s_max": max(transits, default=None),
        "shortfall_warnings": run.shorts,
        "held_by_10min": run.held_by_10min,
        "worst_gaps": [g.as_json() for g in gaps[:25]],
        "warmup_s": run.warmup_s,
        "warmup_complete": run.warmup_complete,
        "wall_s": run.wall_s,
        "loop_lag_max_s": run.loop_lag_max_s,
        "sample_late_max_s": run.sample_late_max_s,
        "update_late_max_s": run.update_late_max_s,
        "updates_failed": run.updates_failed,
        "dropped_events": run.dropped_events,
        "landing_log": run.landings,
        "swap_log": run.swaps,
        "events": run.events,
        "plans": run.plans,
        "airspace_waits": run.airspace_waits,
        "flights_home": run.flights_home,
        "gap_commands": run.gap_commands,
    }


def measure(
    hours: float = EVENT_H,
    speedup: float = SPEEDUP,
    *,
    quick: bool = False,
    progress: bool = True,
    fewer: bool = True,
) -> dict[str, Any]:
    """The spares, then both fleets through the event, one after the other (``fewer`` False:
    only the fleet with the service's spares, to try a change in half the time)."""
    scenario = report_city()
    event_s = 3600.0 * hours
    # homes for the larger fleet; the smaller one uses its first
    probe = spares_for(hours, 0.0, 1.0)  # a first count only to size the homes
    homes = home_points_enu(scenario, GUARDS + probe.spares + 4)
    leg = longest_leg_m(scenario, homes)
    speed = slowest_cruise_m_s()
    result = spares_for(hours, leg, speed)
    spares = result.spares
    homes = home_points_enu(scenario, GUARDS + spares)
    leg = longest_leg_m(scenario, homes)
    result = spares_for(hours, leg, speed)
    if result.spares != spares:  # the homes of the count moved the count: take the larger
        spares = max(spares, result.spares)
        homes = home_points_enu(scenario, GUARDS + spares)
    predicted_fewer = None
    if result.fewer is not None:
        predicted_fewer = {
            "all_held_pct": 100.0 * result.fewer.all_held_fraction,
            "guard_min_lost": result.fewer.lost_s / 60.0,
            "late_reliefs": len(result.fewer.late),
        }
    if progress:
        print(
            f"  paradeguard spares: {spares} spares ({GUARDS + spares} vehicles) for {GUARDS}"
            f" guards over {60 * hours:g} min, 25-min batteries, {RESERVE_PERCENT:g} % reserve,"
            f" 10-min swap, leg {leg:.0f} m at {speed:g} m/s"
            f" ({'optimal' if result.optimal else 'the schedule least'});"
            + (
                f" with one fewer it predicts all held {predicted_fewer['all_held_pct']:.1f} %"
                if predicted_fewer
                else ""
            ),
            flush=True,
        )
    runs = []
    options = scaled_fleet_options(speedup)
    with scaled_constants(speedup) as constants:
        for s in (spares, spares - 1) if fewer else (spares,):
            if s < 0:
                continue
            if progress:
                print(f"  flying {GUARDS + s} vehicles ({s} spares) at {speedup:g}x", flush=True)
            r = asyncio.run(
                fly_event(scenario, homes, s, event_s, speedup, result.stagger_s, progress)
            )
            row = run_json(r)
            runs.append(row)
            if progress:
                print(
                    f"  {GUARDS + s} vehicles: all held {row['all_held_pct']:.2f} %, fewer"
                    f" {row['fewer_held_s']:.0f} s, longest {row['longest_gap_s']:.0f} s,"
                    f" wall {row['wall_s']:.0f} s",
                    flush=True,
                )
    asked = runs[0] if runs else None
    verdict = None
    if asked is not None:
        verdict = {
            "held": asked["all_held_pct"] > 100.0 * TARGET_HELD,
            "reserve": not asked["below_reserve"] and asked["least_landing_pct"] is not None,
            "failsafe": not asked["failsafes"],
        }
    return {
        "quick": quick,
        "hours": hours,
        "speedup": speedup,
        "guards": GUARDS,
        "endurance_min": ENDURANCE_MIN,
        "swap_min": SWAP_MIN,
        "reserve_percent": RESERVE_PERCENT,
        "leg_m": leg,
        "leg_speed_m_s": speed,
        "spares": spares,
        "spares_optimal": result.optimal,
        "spares_lower_bound": result.lower_bound,
        "predicted_fewer": predicted_fewer,
        "settings": relief_settings(speedup, event_s, result.stagger_s),
        "scaled_constants": {k: list(v) for k, v in constants.items()}
        | {
            f"DispatchConfig.{n}": [getattr(DispatchConfig(), n), getattr(options.dispatch, n)]
            for n in FLIGHT_DURATIONS
        },
        "definitions": {
            "sample_s": SAMPLE_S,
            "on_station_m": ON_STATION_M,
            "waiting_m": WAITING_M,
            "order_to_guard_m": ORDER_TO_GUARD_M,
        },
        "runs": runs,
        "verdict": verdict,
        "meets_targets": verdict is not None and all(verdict.values()),
    }


def _num(v: float | None, digits: int = 1) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _pf(ok: bool | None) -> str:
    return "-" if ok is None else ("PASS" if ok else "MISS")


def print_result(result: dict[str, Any]) -> None:
    x = result["speedup"]
    scaled = ", ".join(
        f"{k.split('.')[-1]} {a:g}->{b:.3g} s" for k, (a, b) in result["scaled_constants"].items()
    )
    print(
        f"  report city, {result['hours']:g} h, {result['guards']} guards, 25-min batteries,"
        f" {result['reserve_percent']:g} % reserve, 10-min swap; {x:g}x faster than life;"
        f" service constants scaled: {scaled}"
    )
    rows = []
    for r in result["runs"]:
        acts = r["relief_actions"]
        rows.append(
            [
                r["vehicles"],
                r["spares"],
                f"{r['all_held_pct']:.2f}",
                f"{r['fewer_held_s'] / 60:.1f}",
                f"{r['longest_gap_s']:.0f}",
                r["gaps"],
                f"{r['guard_min_lost']:.1f}",
                f"{r['all_strict_pct']:.1f}",
                f"{r['plan_short_min']:.1f}",
                r["landings"],
                _num(r["least_landing_pct"]),
                len(r["below_reserve"]),
                sum(len(v) for v in r["failsafes"].values()),
                f"{acts.get('launched', 0)}/{acts.get('handed_over', 0)}"
                f"/{acts.get('failed', 0)}/{acts.get('cancelled', 0)}",
                r["swaps"],
                f"{r['wall_s']:.0f}",
                _num(max(r["loop_lag_max_s"], r["sample_late_max_s"])),
            ]
        )
    headers = ["veh", "spares", "all6 %", "fewer min", "longest s", "gaps", "guard-min lost",
               "strict6 %", "plan<6 min", "landings", "least %", "<reserve", "failsafes",
               "launch/hand/fail/cancel", "swaps", "wall s", "lag s"]  # fmt: skip
    print("  " + table(headers, rows).replace("\n", "\n  "))
    v = result["verdict"] or {}
    print(
        f"  targets with {result['spares']} spares: all 6 held > {100 * TARGET_HELD:g} %"
        f" {_pf(v.get('held'))}; no landing below {result['reserve_percent']:g} %"
        f" {_pf(v.get('reserve'))}; no battery failsafe {_pf(v.get('failsafe'))}"
    )
    for r in result["runs"]:
        print(
            f"  {r['vehicles']} vehicles: all held per 10 min:"
            f" {' '.join(f'{100 * s:.0f}' for s in r['held_by_10min'])};"
            f" relief transit median {_num(r['transit_s_median'], 0)} s,"
            f" max {_num(r['transit_s_max'], 0)} s; plans {r['plans_by_trigger']}"
        )
        for g in r["worst_gaps"][:8]:
            print(
                f"    gap at {g['start_min']:.1f} min, {g['duration_s']:.0f} s: held"
                f" {g['least_held']} of a plan of {g['least_plan_guards']}, unheld"
                f" {', '.join(g['unheld'])}"
                + "".join(f"; {v}: {' -> '.join(n)}" for v, n in g.get("states", {}).items())
            )
        for s in r["shortfall_warnings"][:6]:
            print(f"    schedule short={s['short']} at {s['t_min']:.1f} min: {s['message']}")
    p = result["predicted_fewer"]
    if p:
        print(
            f"  the spares computation's own prediction with one fewer: all held"
            f" {p['all_held_pct']:.1f} %, {p['guard_min_lost']:.1f} guard-min lost"
        )
    print(
        "  all6 % = share of time all 6 guards held (on station, flying a plan move to the"
        " guard, or a relief waiting beside it); strict6 % = all 6 vehicles within"
        f" {ON_STATION_M:g} m of their guards; plan<6 = the latest plan had fewer than 6"
        " guards; least % = least battery at a touch-down (simulator); lag = worst loop stall"
        " or sampler lateness, parade s"
    )


def run(ctx: Any) -> dict[str, Any]:
    """The ``python -m benchmarks`` hook: the full event (``ctx.quick``: QUICK_HOURS)."""
    quick = bool(getattr(ctx, "quick", False))
    result = measure(QUICK_HOURS if quick else EVENT_H, SPEEDUP, quick=quick)
    print_result(result)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.endurance",
        description="A long event on simulated batteries with the spares the service asks "
        "for, and one fewer (issue #14); see the module docstring.",
    )
    parser.add_argument("--speedup", type=float, default=SPEEDUP, help=f"({SPEEDUP:g})")
    parser.add_argument("--hours", type=float, default=None, help=f"event hours ({EVENT_H:g})")
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_HOURS:g} h")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument(
        "--no-fewer", action="store_true", help="fly only the fleet with the service's spares"
    )
    args = parser.parse_args(argv)
    hours = args.hours if args.hours is not None else (QUICK_HOURS if args.quick else EVENT_H)
    if not (args.speedup > 0 and hours > 0):
        parser.error("--speedup and --hours must be > 0")
    print(f"== {NAME}: {DESCRIPTION}")
    result = measure(hours, args.speedup, quick=args.quick, fewer=not args.no_fewer)
    print_result(result)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
