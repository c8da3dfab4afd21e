"""The camera's turns over one vehicle's flights (:class:`TransitCamera`), its own logic: when
it turns, what a goto carries, what a failed turn stops. The turns are recorded, not flown
(``tests/service/test_transit_yaw.py`` flies them on simulated PX4 and ArduCopter)."""

from __future__ import annotations

import asyncio

from fleet.types import CommandOutcome, GeoPosition
from service.dispatch.config import DispatchConfig
from service.dispatch.transit_camera import TransitCamera, angle_deg

HERE = GeoPosition(47.0, 8.0, 500.0)


class Turns:
    """Records each turn asked for; answers ok unless told to fail."""

    def __init__(self, fail: bool = False) -> None:
        self.fail = fail
        self.asked: list[tuple[float, str]] = []

    async def __call__(self, yaw: float, why: str) -> CommandOutcome:
        self.asked.append((yaw, why))
        await asyncio.sleep(0)
        if self.fail:
            return CommandOutcome("d1", "turn", ok=False, error="no", error_type="CommandError")
        return CommandOutcome("d1", "turn", ok=True)


async def looks(camera: TransitCamera, flight: object, turns: Turns, seconds: float) -> None:
    end = asyncio.get_running_loop().time() + seconds
    while asyncio.get_running_loop().time() < end:
        camera.look(flight, 1, turns)
        await asyncio.sleep(0.005)


def test_angles_the_short_way() -> None:
    assert angle_deg(350.0, 10.0) == 20.0
    assert angle_deg(10.0, 350.0) == 20.0
    assert angle_deg(0.0, 180.0) == 180.0


async def test_turns_on_the_way_only_when_far_enough_off_and_back_on_station() -> None:
    """Looks every 0.05 s: a watch 5 degrees off sends nothing, one 40 off a turn; a goto on
    the way carries the watch's yaw, the goto onto the guard the guard's; on station one
    turn back to the guard's yaw, none when already there or when no goto of that flight
    went; no watch, no turn."""
    watched = {"yaw": 95.0}
    config = DispatchConfig(transit_watch_s=0.05, transit_turn_deg=10.0)
    camera = TransitCamera("d1", config, lambda: HERE, lambda: lambda _m, _h: watched["yaw"])
    turns, flight = Turns(), object()
    assert camera.goto_yaw(1, 180.0, final=False) == 95.0
    assert camera.goto_yaw(1, 180.0, final=True) == 180.0
    await looks(camera, flight, turns, 0.2)
    assert turns.asked == []  # no goto of this flight went yet
    camera.went(flight, 90.0)
    await looks(camera, flight, turns, 0.2)
    assert turns.asked == []  # 5 degrees off
    watched["yaw"] = 130.0
    await looks(camera, flight, turns, 0.2)
    assert turns.asked == [(130.0, "transit")]
    assert camera.facing_deg == 130.0
    assert await camera.on_station(flight, 180.0, turns) is None
    assert turns.asked[-1] == (180.0, "on_station")
    camera.went(flight, 180.0)
    assert await camera.on_station(flight, 180.0, turns) is None
    assert len(turns.asked) == 2  # facing the guard's yaw already
    camera.went(flight, 90.0)
    assert await camera.on_station(object(), 180.0, turns) is None
    assert len(turns.asked) == 2  # another flight, none of whose gotos went: nothing
    nobody = TransitCamera("d1", config, lambda: HERE, lambda: None)
    assert nobody.goto_yaw(1, 180.0, final=False) == 180.0
    nobody.went(flight, 180.0)
    await looks(nobody, flight, turns, 0.2)
    assert len(turns.asked) == 2


async def test_a_failed_turn_stops_the_turns_of_that_flight_and_a_broken_watch_says_nothing() -> (
    None
):
    """A transit turn that fails: no more turns for that flight (a new flight looks again);
    on station two tries, then the failure is returned. A watch that raises is no watch."""
    config = DispatchConfig(transit_watch_s=0.05, transit_turn_deg=10.0)
    yaw = {"v": 0.0}

    def watch(_m: int, _h: GeoPosition) -> float:
        yaw["v"] = (yaw["v"] + 45.0) % 360.0
        return yaw["v"]

    camera = TransitCamera("d1", config, lambda: HERE, lambda: watch)
    turns, flight = Turns(fail=True), object()
    camera.went(flight, 0.0)
    await looks(camera, flight, turns, 0.3)
    assert len(turns.asked) == 1
    again = object()
    camera.went(again, 0.0)
    await looks(camera, again, turns, 0.12)
    assert len(turns.asked) == 2
    failed = await camera.on_station(again, 180.0, turns)
    assert failed is not None and not failed.ok
    assert [w for _, w in turns.asked[-2:]] == ["on_station", "on_station"]

    def broken(_m: int, _h: GeoPosition) -> float:
        raise RuntimeError("no view")

    quiet = TransitCamera("d1", config, lambda: HERE, lambda: broken)
    assert quiet.goto_yaw(1, 180.0, final=False) == 180.0
    quiet.went(flight, 180.0)
    ok = Turns()
    await looks(quiet, flight, ok, 0.2)
    assert ok.asked == []
