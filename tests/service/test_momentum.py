"""A vehicle re-planned while it flies fast turns in an arc, not along the straight segment to
its new target (MAVSDK over UDP loopback to simulated ArduCopters at their real speed and
acceleration): ArduCopter SITL, re-planned at 10 m/s, cut 0.84 m inside a segment clear by
0.10 m and came 9.16 m from a guard."""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
from pathlib import Path

import pytest

from fleet.sim.runner import FAST_OVERRIDES
from service.fleet_link import FleetOptions
from tests.service.fleet_support import (
    FAST,
    Sampler,
    scenario_home,
    start_sims,
    wait_until,
)
from tests.service.test_dispatch import FRAME, MIN_SEP, ORIGIN
from tests.service.test_give_way import mission_of_two, path_enu

#: ArduCopter's defaults: WPNAV_SPEED 10 m/s, WPNAV_ACCEL 2.5 m/s^2 (a 20 m stopping distance).
REAL_SPEED = {**FAST_OVERRIDES, "max_speed_m_s": 10.0, "accel_m_s2": 2.5}
#: d2's guard, and d1's new target: the straight segment from where d1 is re-planned (x = 140,
#: y = 40, flying south) passes 10.9 m from the guard; the arc its momentum sweeps, 20 m on
#: south before it turns, much closer.
GUARD = (120.0, 0.0)
TARGET = (60.0, -53.0)


@pytest.mark.parametrize("brake", [True, False], ids=["brakes", "without-braking"])
async def test_a_vehicle_re_planned_at_speed_keeps_the_separation_by_braking_first(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, brake: bool
) -> None:
    """d2 holds its guard; d1 flies south past it at 10 m/s, 20 m east, and is re-planned
    to a target beyond it whose straight segment keeps the separation. With braking (the
    default) d1 brakes on along its course first and never comes closer than the separation
    (the simulator's truth at 20 Hz); without it (``brake_speed_m_s`` out of reach) its arc
    takes it inside. Both arrive."""
    caplog.set_level(logging.INFO, logger="service.dispatch.pilot")
    dispatch = FAST.dispatch if brake else dataclasses.replace(FAST.dispatch, brake_speed_m_s=1e6)
    options: FleetOptions = dataclasses.replace(FAST, dispatch=dispatch)
    sims = start_sims(
        2, scenario_home(ORIGIN, 100.0, 0.0), autopilot="ardupilot", overrides=REAL_SPEED
    )
    async with mission_of_two(tmp_path, sims, options) as (fl, mission):
        d = fl.dispatcher
        guard = await d.fly(mission, "d2", path_enu([(115.0, 0.0), GUARD]), 0.0, seq=1, revision=0)
        start = await d.fly(
            mission, "d1", path_enu([(100.0, 0.0), (140.0, 150.0)]), 180.0, seq=1, revision=0
        )
        assert (await guard).ok and (await start).ok

        def both_arrived() -> bool:
            return all(d.state(v) == "arrived" for v in ("d1", "d2"))

        assert await wait_until(both_arrived, 90.0)
        south = await d.fly(
            mission, "d1", path_enu([(140.0, 150.0), (140.0, -55.0)]), 180.0, seq=2, revision=0
        )
        assert (await south).ok
        sim = sims.handle("d1").vehicle

        def at_y_40() -> bool:
            p = sim.position()
            return float(FRAME.to_enu([[p.lon, p.lat]])[0][1]) <= 40.0

        assert await wait_until(at_y_40, 60.0, poll_s=0.02)
        speed = math.hypot(*sim.vel_enu[:2])
        assert speed > 8.0, speed  # at cruise when re-planned
        sampler = Sampler(sims).start()
        here = FRAME.to_enu([[sim.position().lon, sim.position().lat]])[0]
        new = await d.fly(
            mission, "d1", path_enu([(float(here[0]), float(here[1])), TARGET]), 225.0,
            seq=3, revision=0,
        )  # fmt: skip
        assert (await new).ok
        assert await wait_until(lambda: d.state("d1") == "arrived", 90.0), (
            d.state("d1"),
            d.pilot("d1").failure,
        )
        await asyncio.sleep(0.5)
        await sampler.stop()
    closest, a, b, k = sampler.closest_pair(min_height_m=2.0, ground_amsl_m=ORIGIN[2])
    braked = [r.getMessage() for r in caplog.records if "brakes" in r.getMessage()]
    if brake:
        assert braked and braked[0].startswith("d1 brakes"), braked
        assert closest >= MIN_SEP - 0.05, f"{a} and {b} came {closest:.2f} m apart (sample {k})"
    else:
        assert not braked
        assert closest < MIN_SEP - 0.5, closest  # the arc the segment check misses
