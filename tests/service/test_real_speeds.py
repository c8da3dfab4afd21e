"""The dispatcher at the real autopilots' speeds and accelerations (short distances)."""

from __future__ import annotations

import asyncio
import itertools
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import shapely
from pydantic import SecretStr
from shapely.geometry import Polygon

from fleet import autopilots as ap
from fleet.types import Performance
from planner.kinematics import motion_time_s, travel_time_s
from service.dispatch import DispatchConfig, mission_layers
from service.fleet_link import link_of
from service.missions import mission_public
from service.settings import Settings
from tests.service.fleet_support import (
    FAST,
    REAL_SIM,
    Sampler,
    fleet_app,
    running_app,
    scenario_home,
    start_sims,
    wait_fleet_ready,
    wait_until,
    with_fleet,
)
from tests.service.test_dispatch import (
    BLOCK,
    FRAME,
    HEADERS,
    MIN_SEP,
    OPERATOR,
    ORIGIN,
    hand_plan,
    mission_body,
)

ALT = 10.0  # camera altitude: short climbs keep the test quick at 1.5 m/s


def planned_s(
    perf: Performance, path: list[tuple[float, float]], climb_m: float, descent_m: float
) -> float:
    """The path flown stop-and-go at the vehicle's speeds: takeoff, legs, descent."""
    t = float(travel_time_s(climb_m, perf.takeoff_m_s, perf.accel_z_m_s2))
    for (x0, y0), (x1, y1) in itertools.pairwise(path):
        t += float(
            travel_time_s(
                ((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5, perf.cruise_m_s, perf.accel_m_s2
            )
        )
    kw = {"climb_m_s": perf.climb_m_s, "descent_m_s": perf.descent_m_s}
    return t + motion_time_s(
        0.0,
        -descent_m,
        cruise_m_s=perf.cruise_m_s,
        accel_m_s2=perf.accel_m_s2,
        accel_z_m_s2=perf.accel_z_m_s2,
        **kw,
    )


async def test_px4_and_ardupilot_at_their_default_speeds_cross_and_arrive(
    tmp_path: Path,
) -> None:
    """PX4 (5 m/s, 3 m/s^2, takeoff 1.5 m/s) and ArduCopter (10 m/s, 2.5 m/s^2) swap sides
    over paths with a corner each: the speeds come from their parameters, both arrive within
    1.3x of their path flown at those speeds, nothing is held for being slow, and they keep
    the separation on telemetry (overshoot and cut corners included)."""
    settings = Settings(db_path=tmp_path / "pg.db", tokens=SecretStr(f"{OPERATOR}:operator"))
    home = scenario_home(ORIGIN, 0.0, 0.0)
    sims = start_sims(2, home, spacing_m=15.0, overrides=REAL_SIM)
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            for vid, flavour in (("d1", ap.PX4), ("d2", ap.ARDUPILOT)):
                read = replace(flavour.default_performance, source="parameters")
                assert fl.fleet.performance(vid) == read
            body = mission_body(["d1", "d2"])
            body["camera"]["altitude_m"] = ALT
            body["buildings"]["features"] = []
            r = await client.post("/v1/missions", json=body, headers=HEADERS)
            assert r.status_code == 201, r.text
            mission = mission_public(fl.missions.store.require_mission(r.json()["id"]))  # type: ignore[union-attr]
            # each path has a corner (flown with the lookahead) and the two cross
            orders = {
                "d1": ([(0.0, 0.0), (0.0, 25.0), (40.0, 50.0)], 0.0),
                "d2": ([(15.0, 0.0), (15.0, 25.0), (-25.0, 50.0)], 180.0),
            }
            sampler = Sampler(sims).start()
            start = time.monotonic()
            answer = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 1, orders))
            assert answer.accepted == 2, answer
            arrived: dict[str, float] = {}

            def done() -> bool:
                for v in orders:
                    if v not in arrived and fl.dispatcher.state(v) == "arrived":
                        arrived[v] = time.monotonic() - start
                return len(arrived) == len(orders)

            assert await wait_until(done, 120.0), {v: fl.dispatcher.state(v) for v in orders}
            await sampler.stop()
            layers = mission_layers(mission, DispatchConfig())
            for vid, (path, _) in orders.items():
                gotos = [
                    c for c in fl.dispatcher.store.commands(vehicle=vid) if c.command == "goto"
                ]
                layer = max(layers.altitude(k) for k in (1, 2))
                climb = max(json.loads(c.payload)["alt_amsl_m"] for c in gotos) - ORIGIN[2]
                assert climb <= layer - ORIGIN[2] + 1e-6
                plan_s = planned_s(fl.fleet.performance(vid), path, climb, climb - ALT)
                print(
                    f"{vid}: arrived after {arrived[vid]:.1f} s, path at its speeds {plan_s:.1f} s"
                )
                assert arrived[vid] <= 1.3 * plan_s, (vid, arrived[vid], plan_s)
                assert not any(
                    c.command == "hold" for c in fl.dispatcher.store.commands(vehicle=vid)
                )
            dist, a, b, k = sampler.closest_pair(min_height_m=2.0, ground_amsl_m=ORIGIN[2])
            assert dist >= MIN_SEP - 0.5, (dist, a, b, k)
    finally:
        sims.stop()


async def _round_the_block(tmp_path: Path, lookahead_m: float) -> tuple[float, np.ndarray]:
    """One ArduCopter at its default speeds takes off, then flies round the block's west and
    north sides; the seconds that took and its ``(k, 2)`` ENU track (20 Hz)."""
    settings = Settings(
        db_path=tmp_path / f"pg-{lookahead_m}.db", tokens=SecretStr(f"{OPERATOR}:operator")
    )
    sims = start_sims(1, scenario_home(ORIGIN, 0.0, 0.0), autopilot="ardupilot", overrides=REAL_SIM)
    options = replace(FAST, dispatch=replace(FAST.dispatch, corner_lookahead_max_m=lookahead_m))
    try:
        fleet_settings = with_fleet(settings, tmp_path / f"f-{lookahead_m}.toml", sims)
        async with running_app(fleet_settings, options) as (app, client):
            fl = link_of(app)
            await wait_fleet_ready(fl, sims)
            body = mission_body(["d1"])
            body["camera"]["altitude_m"] = ALT
            r = await client.post("/v1/missions", json=body, headers=HEADERS)
            mission = mission_public(fl.missions.store.require_mission(r.json()["id"]))  # type: ignore[union-attr]

            def arrived() -> bool:
                return fl.dispatcher.state("d1") == "arrived"

            up = {"d1": ([(0.0, 0.0), (0.0, 10.0)], 0.0)}
            await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 1, up))
            assert await wait_until(arrived, 60.0)
            path = [(0.0, 10.0), (-45.0, 20.0), (-45.0, 105.0), (90.0, 105.0)]
            sampler = Sampler(sims).start()
            start = time.monotonic()
            await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 2, {"d1": (path, 0.0)}))
            assert await wait_until(arrived, 90.0)
            took = time.monotonic() - start
            await sampler.stop()
    finally:
        sims.stop()
    lonlat = np.array([[p.lon, p.lat] for p, _ in (s["d1"] for s in sampler.samples)])
    return took, FRAME.to_enu(lonlat)


async def test_corners_flown_without_stopping_are_faster_and_clear_of_the_block(
    tmp_path: Path,
) -> None:
    """An ArduCopter (10 m/s, 2.5 m/s^2) flies a path round a block's corner twice:
    stop-and-go, then with the corner lookahead. Turning early is faster, the track keeps
    half the clearance from the block (the lookahead's budget), and the vehicle does not
    stop at the corners."""
    block = Polygon(BLOCK)
    # two vehicles, two services, side by side: the same flights in half the suite's time
    (slow, stop_and_go), (fast, smooth) = await asyncio.gather(
        _round_the_block(tmp_path, 0.0), _round_the_block(tmp_path, 20.0)
    )
    print(f"round the block: stop-and-go {slow:.1f} s, corner lookahead {fast:.1f} s")
    for track in (stop_and_go, smooth):
        closest = float(np.min(shapely.distance(block, shapely.points(track))))
        assert closest >= 5.0 / 2.0, closest

    def corner_speed(track: np.ndarray) -> float:
        """The least speed (m/s, over 0.25 s) between leaving the start and nearing the end."""
        speed = np.hypot(*(track[5:] - track[:-5]).T) * 20.0 / 5.0
        moving = np.flatnonzero(speed > 6.0)
        return float(speed[moving[0] : moving[-1]].min())

    slowest, smoothest = corner_speed(stop_and_go), corner_speed(smooth)
    print(f"least speed between the corners: {slowest:.1f} m/s, {smoothest:.1f} m/s")
    assert smoothest > slowest + 1.0, (smoothest, slowest)
    assert fast < slow - 1.0, (fast, slow)
