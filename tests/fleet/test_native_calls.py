"""A vehicle's MAVSDK plugins outlive the blocking calls still running in them: closing a
vehicle during a fence upload its caller gave up on was a segmentation fault."""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from typing import Any

import pytest

from fleet.native_calls import NativeCalls


async def test_a_call_is_counted_until_its_thread_returns_past_the_callers_timeout() -> None:
    calls = NativeCalls()
    release = threading.Event()
    with pytest.raises(TimeoutError):
        await asyncio.wait_for(calls.run(release.wait, 5.0), 0.1)
    assert calls.running == 1  # the caller gave up; the thread did not
    assert not await calls.settle(0.2)
    release.set()
    assert await calls.settle(2.0) and calls.running == 0
    assert await calls.run(lambda a, b: a + b, 2, 3) == 5
    with pytest.raises(ZeroDivisionError):
        await calls.run(lambda: 1 / 0)
    assert calls.running == 0


def _ring(home: Any) -> list[tuple[float, float]]:
    return [
        (home.lat - 0.001, home.lon - 0.001),
        (home.lat - 0.001, home.lon + 0.002),
        (home.lat + 0.002, home.lon + 0.002),
    ]


async def test_close_waits_for_a_fence_upload_still_running(
    make_sim_fleet: Any, connect_vehicles: Any
) -> None:
    """The link is cut mid-upload: MAVSDK's upload blocks for its own retries. ``close``
    returns only once it has (the old close destroyed the plugin under it at once, and the
    process died a few ms later)."""
    fleet = make_sim_fleet(1, "ardupilot")
    (vehicle,) = await connect_vehicles(fleet)
    fleet[0].cut_link()
    upload = asyncio.get_running_loop().create_task(vehicle.set_fence(_ring(fleet[0].config.home)))
    await asyncio.sleep(0.3)
    start = time.monotonic()
    await vehicle.close()
    assert upload.done(), "close returned while the upload was still running"
    assert time.monotonic() - start > 0.2
    with pytest.raises(Exception, match="set_fence"):
        upload.result()


async def test_a_call_that_outlasts_the_wait_keeps_its_plugins(
    make_sim_fleet: Any, connect_vehicles: Any, caplog: pytest.LogCaptureFixture
) -> None:
    """With a short command timeout the upload outlasts close's wait (three timeouts): the
    plugins are kept, not destroyed, and the process lives on past the call's end."""
    fleet = make_sim_fleet(1, "ardupilot")
    (vehicle,) = await connect_vehicles(fleet, command_timeout_s=0.2)
    fleet[0].cut_link()
    calls = vehicle._calls
    upload = asyncio.get_running_loop().create_task(vehicle.set_fence(_ring(fleet[0].config.home)))
    await asyncio.sleep(0.1)
    assert calls.running == 1
    with caplog.at_level(logging.WARNING, logger="fleet.mavsdk_adapter"):
        await vehicle.close()
    assert any("plugins are kept" in r.getMessage() for r in caplog.records)
    assert calls.running == 1  # still in the native upload
    with pytest.raises(Exception, match="set_fence"):
        await upload
    assert await calls.settle(15.0)  # it returned into a live plugin
    await asyncio.sleep(0.5)
