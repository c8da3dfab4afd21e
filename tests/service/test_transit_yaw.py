"""A vehicle on its way turns its camera to the parade, and its guard's way on station.

The yaw where a camera sees the parade from where a vehicle is (a hand case), and the pilots
turning the camera of a vehicle in flight (MAVSDK over UDP loopback to simulated PX4 and
ArduCopter: PX4 by the goto again with the new yaw, ArduCopter by CONDITION_YAW), logged as
``turn`` commands."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from fleet.sim.runner import FAST_OVERRIDES
from fleet.types import GeoPosition
from planner.camera import Camera
from planner.scene import Building, Scene
from service.coverage_monitor import CoverageView
from service.fleet_link import FleetOptions
from service.transit_yaw import watch_yaw_deg
from tests.service.fleet_support import FAST, scenario_home, start_sims, wait_until
from tests.service.test_dispatch import FRAME, ORIGIN
from tests.service.test_give_way import mission_of_two, path_enu

#: cruise 10 m/s: a 200 m leg takes 20 s, ten looks at the default 2 s
TRANSIT = {**FAST_OVERRIDES, "max_speed_m_s": 10.0, "yaw_rate_deg_s": 90.0}
#: what the test's watch looks at, ENU: north of the middle of the leg
PARADE = (100.0, 100.0)


def angle(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def view_of(points: list[tuple[float, float]], scene: Scene) -> CoverageView:
    return CoverageView(
        mission=1,
        seq=1,
        revision=0,
        scene=scene,
        camera=Camera(fov_deg=90.0, range_m=60.0, altitude_m=30.0),
        frame=FRAME,
        points=np.array(points, dtype=np.float64),
        planned_min=0.5,
        vehicles=("d1",),
        ground_amsl_m=ORIGIN[2],
    )


def test_the_yaw_a_vehicle_watches_the_parade_with() -> None:
    """From (0, 0) at 30 m: points to the north-east are watched at a compass yaw near 45;
    points behind a tall block, or out of reach at 58 m up (a 15 m reach), give none."""
    block = Building(np.array([[20.0, -5.0], [30.0, -5.0], [30.0, 5.0], [20.0, 5.0]]), 60.0)
    scene = Scene((block,), (-100.0, -100.0, 100.0, 100.0))
    lon, lat = FRAME.to_lonlat([[0.0, 0.0]])[0]
    north_east = view_of([(15.0, 15.0), (20.0, 18.0), (16.0, 22.0)], scene)
    yaw = watch_yaw_deg(north_east, float(lon), float(lat), ORIGIN[2] + 30.0)
    assert yaw is not None and angle(yaw, 45.0) < 15.0
    assert watch_yaw_deg(view_of([(40.0, 0.0)], scene), lon, lat, ORIGIN[2] + 30.0) is None
    assert watch_yaw_deg(north_east, float(lon), float(lat), ORIGIN[2] + 58.0) is None


def bearing_deg(here: GeoPosition, to: tuple[float, float]) -> float:
    east, north = FRAME.to_enu([[here.lon, here.lat]])[0]
    return math.degrees(math.atan2(to[0] - east, to[1] - north)) % 360.0


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_a_vehicle_on_its_way_watches_the_parade_then_its_guards_way(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, autopilot: str
) -> None:
    """d1 flies 200 m east with its guard's yaw south (180). With a watch (the camera toward
    a point north of the leg), its heading follows the bearing to that point on the way --
    nowhere near south -- by ``turn`` commands at most every 2 s, and on station it faces
    south again (one last turn). Without a watch, its heading stays south and no turn goes."""
    options: FleetOptions = dataclasses.replace(FAST)
    sims = start_sims(2, scenario_home(ORIGIN, 0.0, 0.0), autopilot=autopilot, overrides=TRANSIT)
    async with mission_of_two(tmp_path, sims, options) as (fl, mission):
        d = fl.dispatcher
        assert d.watch_yaw is not None  # the fleet link's, the missions' own: no plan yet
        assert d.watch_yaw(mission.id, path_enu([(0.0, 0.0)])[0]) is None
        d.watch_yaw = lambda _mission, here: bearing_deg(here, PARADE)
        sim = sims.handle("d1").vehicle
        errors: list[float] = []
        first = await d.fly(
            mission, "d1", path_enu([(0.0, 0.0), (200.0, 0.0)]), 180.0, seq=1, revision=0
        )
        assert (await first).ok

        def on_the_way() -> bool:
            p = sim.position()
            east = float(FRAME.to_enu([[p.lon, p.lat]])[0][0])
            if 40.0 <= east <= 160.0 and math.hypot(*sim.vel_enu[:2]) > 5.0:
                errors.append(angle(sim.heading_deg, bearing_deg(p, PARADE)))
            return d.state("d1") == "arrived"

        assert await wait_until(on_the_way, 90.0, poll_s=0.1)
        assert len(errors) > 50, errors
        assert float(np.median(errors)) < 15.0, errors
        assert max(errors) < 60.0, errors  # never back to the guard's south on the way
        assert await wait_until(lambda: angle(sim.heading_deg, 180.0) < 3.0, 10.0)
        turns = [c for c in fl.dispatcher.store.commands(vehicle="d1") if c.command == "turn"]
        assert len(turns) >= 3, turns
        assert all(c.result == "ok" for c in turns), turns
        payloads = [json.loads(c.payload) for c in turns]
        assert payloads[-1]["why"] == "on_station"
        assert {p["why"] for p in payloads[:-1]} == {"transit"}
        assert payloads[-1]["yaw_deg"] == pytest.approx(180.0)

        def broken(_mission: int, _here: GeoPosition) -> float | None:
            raise RuntimeError("no view")

        d.watch_yaw = broken  # a watch that raises is a watch that says nothing
        before = len(fl.dispatcher.store.commands(vehicle="d1"))
        back = await d.fly(
            mission, "d1", path_enu([(200.0, 0.0), (20.0, 0.0)]), 180.0, seq=2, revision=0
        )
        assert (await back).ok
        headings: list[float] = []

        def home_again() -> bool:
            if math.hypot(*sim.vel_enu[:2]) > 5.0:
                headings.append(sim.heading_deg)
            return d.state("d1") == "arrived"

        assert await wait_until(home_again, 90.0, poll_s=0.1)
        assert headings and max(angle(h, 180.0) for h in headings) < 3.0
        later = fl.dispatcher.store.commands(vehicle="d1")[before:]
        assert "turn" not in {c.command for c in later}
        assert "where to look on the way" in caplog.text
