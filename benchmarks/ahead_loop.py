"""The service's planning-ahead loop on a parade known exactly, with drones that fly their
plans' paths and nothing else: realized / best in seconds, deterministic (issue #13).

Why
    :mod:`benchmarks.realized` flies the production app on the simulated fleet: the truth,
    but ~2 minutes a run and noisy (the same code gave 0.72, 0.74, 0.75, 0.76 in the report's
    city with 6 vehicles), so a planner change worth 0.02 takes a dozen runs to see. This
    loop runs the same planning code in a second of CPU per parade minute, the same every
    time, and brackets what the fleet realizes.

The loop
    The realized benchmark's parade (:class:`benchmarks.realized.Parade`, its route, length
    and city; the walking pace ``--speeds``), its mission body and best(t). Every
    :data:`benchmarks.realized.UPDATE_S` of parade time a route update with its timestamp is
    planned by :meth:`service.mission_runtime.MissionRuntime.plan` exactly as the service
    plans it (trigger ``route``; the parade's progress from
    :meth:`service.anticipation.Anticipation.observe`), and between updates a ``predicted``
    re-plan whenever :meth:`~service.anticipation.Anticipation.replan_due` says so; the
    service's clock is the parade's (rate 1). Before the parade the first instance is
    planned without a timestamp and the drones start on those guards (the realized
    benchmark's warm-up).
    A drone whose guard changes leaves at once along its plan's path and is on station at its
    plan's ``on_station_at`` (what the planner counted: its autopilot's cruise speed and
    acceleration, here PX4 5 m/s and ArduCopter 10 m/s, times ``--fleet-speed``, plus the
    planner's overhead a move), moving along the path at an even pace meanwhile; its camera
    turns to the new guard's heading at once (the dispatcher before session 18: every goto
    carried the guard's yaw); with ``--transit-yaw watch`` it turns instead, every second, to
    where the planner's camera rule would look from where the drone is
    (:func:`planner.realized.watch_headings`), until it is on station -- what the dispatcher
    does since (every 2 s, :class:`service.dispatch.transit_camera.TransitCamera`). The
    default stays ``guard`` so that the loop's figures compare with those recorded before.

Two brackets
    Every second the true instance's least coverage
    (:func:`planner.realized.realized_coverage`, the mission's camera and buildings) with the
    drones in transit counted two ways: **seeing** (from where they are, at the camera
    altitude, with their new guard's heading: a level hop) and **blind** (not at all: a
    climb to a transit layer). The simulated fleet comes out between them (its vehicles hop
    level where they can and climb over roofs where they must; they also wait for airspace,
    which this loop does not model).

Not modelled: the dispatcher (transit layers, giving way, airspace waits, corner
lookahead), the autopilots' own flight, command round trips, the planner's CPU time on the
parade's clock, route updates arriving late.

``python -m benchmarks.ahead_loop [--cities report] [--vehicles 6] [--modes ahead]
[--speeds 1.25,1.3,1.35] [--minutes M] [--fleet-speed F] [--move-cost C] [--hold S]
[--lead S] [--replan S] [--transit-yaw guard|watch] [--json FILE]`` (the report's city, 6
vehicles, three paces: ~1 minute; Munich ~4 minutes a parade).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmarks import realized as rz
from benchmarks.common import table
from fleet.autopilots import ARDUPILOT, PX4
from fleet.types import Performance
from planner.kinematics import travel_time_s
from planner.realized import realized_coverage, watch_headings
from service.demo import home_points_enu
from service.frames import LocalFrame
from service.mission_runtime import FleetNow, MissionRuntime
from service.plan_geojson import guards_of
from service.planning_ahead import MOVE_OVERHEAD_S
from service.scenario_geojson import route_feature
from service.schemas import (
    GuardFeature,
    MissionCreate,
    MissionPublic,
    PlanPublic,
    RouteUpdateIn,
)
from service.settings import Settings

NAME = "ahead_loop"
DESCRIPTION = "the planning-ahead loop without a fleet: realized / best bracketed (#13)"

FloatArray = npt.NDArray[np.float64]

#: The walking paces of a default run, m/s: three parades, so one lucky one does not decide.
SPEEDS_M_S: tuple[float, ...] = (1.25, 1.3, 1.35)
#: The fleet: the first half PX4s, the rest ArduCopters, at their autopilots' default
#: speeds and accelerations (:func:`benchmarks.sim_service.real_speed_configs`).
FLEET_PERFORMANCE: tuple[Performance, Performance] = (
    PX4.default_performance,
    ARDUPILOT.default_performance,
)


#: Where a drone in transit may look (:attr:`LoopOptions.transit_yaw`).
TRANSIT_YAWS = ("guard", "watch")


@dataclass(frozen=True, eq=False)
class Motion:
    """A drone's latest move: it leaves at ``depart_s`` along ``path`` ``(w, 2)`` ENU and is
    there at ``arrive_s`` (parade seconds); a drone at rest has a one-point path."""

    depart_s: float
    arrive_s: float
    path: FloatArray

    @classmethod
    def resting(cls, at: FloatArray) -> Motion:
        return cls(0.0, 0.0, np.asarray(at, dtype=np.float64).reshape(1, 2))

    def at(self, t: float) -> tuple[FloatArray, bool]:
        """Where the drone is at ``t`` and whether it is in transit."""
        if t >= self.arrive_s or len(self.path) == 1:
            return self.path[-1], False
        if t <= self.depart_s:
            return self.path[0], True
        legs = np.linalg.norm(np.diff(self.path, axis=0), axis=1)
        along = np.concatenate([[0.0], np.cumsum(legs)])
        s = (t - self.depart_s) / (self.arrive_s - self.depart_s) * along[-1]
        k = min(int(np.searchsorted(along, s, side="right")) - 1, len(legs) - 1)
        share = 0.0 if legs[k] == 0 else (s - along[k]) / legs[k]
        return self.path[k] + share * (self.path[k + 1] - self.path[k]), True


@dataclass(frozen=True)
class LoopOptions:
    """One run's parade pace, fleet speed factor, the mission's anticipation overrides and
    the parade's minutes."""

    speed_m_s: float = rz.PARADE_SPEED_M_S
    fleet_speed: float = 1.0
    anticipation: tuple[tuple[str, float], ...] = ()
    #: parade minutes (None: the realized benchmark's, per city)
    minutes: float | None = None
    #: the mission's anticipation mode: "ahead", or "reactive" (the report's loop)
    mode: str = "ahead"
    #: where a drone in transit looks (the seeing bracket): "guard", its new guard's heading
    #: (what a dispatcher's goto commands), or "watch", every second the heading the
    #: planner's camera rule would take from where it is (a camera turned en route)
    transit_yaw: str = "guard"

    def __post_init__(self) -> None:
        if self.transit_yaw not in TRANSIT_YAWS:
            raise ValueError(f"transit_yaw must be one of {TRANSIT_YAWS}, got {self.transit_yaw!r}")


def run_loop(city: str, vehicles: int, opts: LoopOptions) -> dict[str, Any]:
    """One parade through the loop (module docstring); its figures."""
    scenario = rz.SCENARIOS[city]()
    minutes = rz.MINUTES.get(city) if opts.minutes is None else opts.minutes
    parade = rz.Parade.of(scenario, minutes, opts.speed_m_s)
    setup = rz.Setup(city, scenario, parade, vehicles, home_points_enu(scenario, vehicles))
    best = rz.best_on_grid(setup, rz.planning_state(setup))
    body = setup.body(opts.mode, rz.Options())
    body["anticipation"].update(dict(opts.anticipation))
    create = MissionCreate.model_validate(body)
    spec = MissionPublic.model_validate(
        {**create.model_dump(), "id": 1, "created_at": datetime.now(UTC)}
    )
    runtime = MissionRuntime(spec=spec, state=rz.planning_state(setup))
    frame, ids = setup.frame, setup.vehicle_ids
    half = (vehicles + 1) // 2
    f = opts.fleet_speed
    speeds = np.array(
        [
            (p.cruise_m_s * f, p.accel_m_s2 * f * f)
            for p in [FLEET_PERFORMANCE[0]] * half + [FLEET_PERFORMANCE[1]] * (vehicles - half)
        ]
    )
    epoch = rz.SYNTHETIC_EPOCH.timestamp()
    limit = Settings().planner_timeout_s
    motions = {v: Motion.resting(h) for v, h in zip(ids, setup.homes, strict=True)}
    headings: dict[str, float] = {}
    counts = {"plans_route": 0, "plans_predicted": 0, "moves": 0}
    flown_m = cpu_s = 0.0

    def fleet_now(t: float) -> FleetNow:
        starts = np.array([motions[v].at(t)[0] for v in ids])
        return FleetNow(list(ids), starts, speeds, np.zeros(vehicles))

    def plan(update: RouteUpdateIn, trigger: str, t: float, *, teleport: bool = False) -> None:
        nonlocal flown_m, cpu_s
        c0 = time.process_time()
        _, public, state, ahead = runtime.plan(
            update, 1, trigger, fleet_now(t), runtime.ahead(), limit, wall_s=epoch + t
        )
        cpu_s += time.process_time() - c0
        runtime.state, runtime.anticipation = state, ahead
        before = dict(runtime.targets)
        runtime.remember(public)
        counts[f"plans_{trigger}"] = counts.get(f"plans_{trigger}", 0) + 1
        for guard, path in _guard_paths(public, frame):
            p = guard.properties
            vehicle, heading = str(p.vehicle), float(np.pi / 2 - np.radians(p.heading_deg))
            if teleport:
                motions[vehicle] = Motion.resting(path[-1])
            elif before.get(vehicle) != p.candidate:
                length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
                i = ids.index(vehicle)
                arrive = (
                    (p.on_station_at.timestamp() - epoch)
                    if p.on_station_at
                    else t + float(travel_time_s(length, *speeds[i])) + MOVE_OVERHEAD_S
                )
                motions[vehicle] = Motion(t, max(arrive, t), path)
                counts["moves"] += 1
                flown_m += length
            # every goto of an order carries its guard's yaw: the camera turns at once
            headings[vehicle] = heading

    def update_at(t: float, seq: int, timed: bool) -> RouteUpdateIn:
        stamp = {"timestamp": (rz.SYNTHETIC_EPOCH + timedelta(seconds=t)).isoformat()}
        feature = route_feature(parade.instance(t), frame, seq, **(stamp if timed else {}))
        update = RouteUpdateIn.model_validate(feature)
        runtime.anticipation = runtime.ahead().observe(
            update.properties.timestamp, update.to_enu(frame), epoch + t
        )
        return update

    plan(update_at(0.0, 1, timed=False), "route", 0.0, teleport=True)
    times = np.arange(0.0, parade.duration_s + 1e-9, rz.SAMPLE_S)
    seeing, blind = np.zeros(len(times)), np.zeros(len(times))
    moving = np.zeros(len(times), dtype=np.int64)  # drones in transit at each sample
    latest: RouteUpdateIn | None = None
    for i, t in enumerate(times):
        if t % rz.UPDATE_S < 1e-9:
            latest = update_at(float(t), int(t // rz.UPDATE_S) + 2, timed=True)
            plan(latest, "route", float(t))
        elif latest is not None and runtime.ahead().replan_due(epoch + t):
            plan(latest, "predicted", float(t))
        where = [motions[v].at(float(t)) for v in ids]
        moving[i] = sum(m for _, m in where)
        _, points = runtime.state.route_points(parade.instance(float(t)))
        pos = np.array([p for p, _ in where])
        hd = np.array([headings[v] for v in ids])
        still = np.array([not m for _, m in where])
        if opts.transit_yaw == "watch" and not still.all():
            cam = runtime.state.camera
            flying = ~still
            watched = watch_headings(
                runtime.state.scene,
                points,
                pos[flying],
                np.full(int(flying.sum()), cam.altitude_m),
                cam,
            )
            # a drone that sees none of the route keeps its guard's heading (it sees nothing)
            hd[flying] = np.where(np.isnan(watched), hd[flying], watched)
        for out, keep in ((seeing, np.ones(vehicles, dtype=bool)), (blind, still)):
            if keep.any():
                alt = np.full(int(keep.sum()), runtime.state.camera.altitude_m)
                cov = realized_coverage(
                    runtime.state.scene, points, pos[keep], alt, hd[keep], runtime.state.camera
                )
                out[i] = float(cov.min()) if len(cov) else 0.0
    grid = np.clip(np.rint(times / rz.GRID_S).astype(int), 0, len(best) - 1)
    b = best[grid]
    ok = b > 0
    row: dict[str, Any] = {
        "city": city,
        "vehicles": vehicles,
        "mode": opts.mode,
        "speed_m_s": opts.speed_m_s,
        "transit_yaw": opts.transit_yaw,
    }
    for name, real in (("seeing", seeing), ("blind", blind)):
        ratio = np.minimum(real[ok] / b[ok], 1.0)
        row[f"ratio_{name}"] = float(ratio.mean()) if ok.any() else None
        row[f"unseen_pct_{name}"] = 100.0 * float(np.mean(real[ok] <= 0)) if ok.any() else None
    row.update(counts)
    row["series"] = {
        "t_s": times.tolist(),
        "seeing": np.round(seeing, 4).tolist(),
        "blind": np.round(blind, 4).tolist(),
        "best": np.round(b, 4).tolist(),
        "moving": moving.tolist(),
    }
    row["flown_km"] = flown_m / 1e3
    row["moving_pct"] = 100.0 * float(moving.sum()) / (len(times) * vehicles)
    row["plan_cpu_s"] = cpu_s
    return row


def _guard_paths(plan: PlanPublic, frame: LocalFrame) -> list[tuple[GuardFeature, FloatArray]]:
    """Each guard with its vehicle's path, ENU ``(w, 2)`` (its position alone when the plan
    gives none)."""
    paths = plan.properties.paths or {}
    out = []
    for guard in guards_of(plan):
        way = paths.get(str(guard.properties.vehicle))
        if way:
            lonlat = np.asarray(way, dtype=np.float64)[:, :2]
        else:
            lonlat = np.asarray(guard.geometry.coordinates, dtype=np.float64)[None, :2]
        out.append((guard, frame.to_enu(lonlat)))
    return out


def _num(v: float | None, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def print_rows(rows: Sequence[dict[str, Any]]) -> None:
    head = ["city", "veh", "mode", "pace", "seeing", "unseen%", "blind", "unseen%", "moves", "km"]
    body = [
        [
            r["city"],
            str(r["vehicles"]),
            r["mode"],
            f"{r['speed_m_s']:g}",
            _num(r["ratio_seeing"]),
            _num(r["unseen_pct_seeing"], 2),
            _num(r["ratio_blind"]),
            _num(r["unseen_pct_blind"], 2),
            str(r["moves"]),
            f"{r['flown_km']:.1f}",
        ]
        for r in rows
    ]
    print(table(head, body))
    groups = sorted({(r["city"], r["vehicles"], r["mode"]) for r in rows})
    for city, n, mode in groups:
        mine = [r for r in rows if (r["city"], r["vehicles"], r["mode"]) == (city, n, mode)]
        means = {
            key: np.mean([r[key] for r in mine if r[key] is not None])
            for key in ("ratio_seeing", "ratio_blind")
        }
        print(
            f"  {city}, {n} vehicles, {mode}: mean seeing {means['ratio_seeing']:.3f},"
            f" blind {means['ratio_blind']:.3f} over {len(mine)} parades"
        )


def run(ctx: Any) -> dict[str, Any]:
    """The ``python -m benchmarks`` hook: the report's city with 6 and 12 vehicles at three
    paces and Munich with 6 at one, both modes (~15 minutes); ``ctx.quick``: three minutes of
    the report's city, 6 vehicles, ahead."""
    plays: list[tuple[str, int, str, float, float | None]]
    if getattr(ctx, "quick", False):
        plays = [("report", 6, "ahead", rz.PARADE_SPEED_M_S, 3.0)]
    else:
        plays = [
            ("report", n, mode, pace, None)
            for n in (6, 12)
            for mode in ("ahead", "reactive")
            for pace in SPEEDS_M_S
        ]
        plays += [("munich", 6, mode, rz.PARADE_SPEED_M_S, None) for mode in ("ahead", "reactive")]
    rows = [
        run_loop(city, n, LoopOptions(speed_m_s=pace, minutes=minutes, mode=mode))
        for city, n, mode, pace, minutes in plays
    ]
    print_rows(rows)
    return {"runs": [{k: v for k, v in r.items() if k != "series"} for r in rows]}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.ahead_loop", description=__doc__)
    parser.add_argument("--cities", default="report")
    parser.add_argument("--vehicles", default="6")
    parser.add_argument("--speeds", default=",".join(f"{s:g}" for s in SPEEDS_M_S))
    parser.add_argument("--fleet-speed", type=float, default=1.0)
    parser.add_argument("--minutes", type=float, default=None)
    parser.add_argument("--modes", default="ahead", help="ahead,reactive")
    parser.add_argument("--transit-yaw", choices=TRANSIT_YAWS, default="guard")
    for name in ("move-cost", "hold", "replan", "lead"):
        parser.add_argument(f"--{name}", type=float, default=None)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    overrides = tuple(
        (key, value)
        for key, value in (
            ("move_cost", args.move_cost),
            ("hold_s", args.hold),
            ("replan_s", args.replan),
            ("lead_s", args.lead),
        )
        if value is not None
    )
    rows = [
        run_loop(
            city,
            int(n),
            LoopOptions(
                float(s), args.fleet_speed, overrides, args.minutes, mode, args.transit_yaw
            ),
        )
        for city in args.cities.split(",")
        for n in args.vehicles.split(",")
        for mode in args.modes.split(",")
        for s in args.speeds.split(",")
    ]
    print(f"== {NAME}: {DESCRIPTION}")
    print_rows(rows)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
