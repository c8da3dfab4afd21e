"""Battery time remaining through MAVSDK over loopback UDP: PX4's own figure, and for
ArduCopter (which sends none) the estimate from the observed consumption."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import pytest

SCALE = 60.0  # a 25-minute battery in 25 s: hover drains 4 %/s
HOVER_PCT_S = 100.0 / 1500.0 * SCALE


async def test_time_remaining_from_px4_and_estimated_for_ardupilot(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any
) -> None:
    fleet = make_sim_fleet(2, "mixed", battery_time_scale=SCALE)
    px4, ardu = await connect_vehicles(fleet, consumption_window_s=6.0)
    # PX4 on the ground: its BATTERY_STATUS.time_remaining (average current = hover's)
    assert await wait_until(lambda: px4.telemetry().battery_time_remaining_s is not None, 10.0)
    tel = px4.telemetry()
    assert not tel.battery_time_remaining_estimated
    assert tel.battery_time_remaining_s == pytest.approx(100.0 / HOVER_PCT_S, abs=1.0)
    # ArduCopter disarmed: nothing reported, nothing consumed to estimate from
    assert await wait_until(lambda: ardu.telemetry().battery_percent == 100.0, 10.0)
    assert ardu.telemetry().battery_time_remaining_s is None
    assert await wait_until(lambda: fleet[1].vehicle.ekf_uses_gps(time.monotonic()), 10.0)
    assert await wait_until(lambda: ardu.telemetry().position is not None, 10.0)
    await ardu.arm()
    await ardu.takeoff(10.0)
    assert await wait_until(lambda: ardu.telemetry().in_air, 5.0)
    for _ in range(40):  # 4 s of polls feed the estimator (1 s of samples needed)
        ardu.telemetry()
        await asyncio.sleep(0.1)
    tel = ardu.telemetry()
    assert tel.battery_time_remaining_estimated
    assert tel.battery_percent is not None and tel.battery_time_remaining_s is not None
    truth = fleet[1].vehicle.battery_percent / HOVER_PCT_S
    assert tel.battery_time_remaining_s == pytest.approx(truth, rel=0.3)
    await ardu.land()
    assert await wait_until(lambda: not ardu.telemetry().armed, 10.0)
    assert ardu.telemetry().battery_time_remaining_s is None  # landed: the estimate is dropped
