"""MAVSDK's one-shot command callbacks are released after they fired (they used to pile up in
every plugin's ``_callbacks`` for the life of the process)."""

from __future__ import annotations

from typing import Any

from fleet.mavsdk_callbacks import FiredCallbacks, newest_callback
from fleet.types import GotoTarget
from tests.fleet.test_mavsdk_adapter import fly_up, offset


class _Plugin:
    def __init__(self) -> None:
        self._callbacks: list[object] = []


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_fired_callbacks_are_released_after_the_grace_period_only() -> None:
    plugin = _Plugin()
    clock = _Clock()
    fired = FiredCallbacks(grace_s=5.0, clock=clock)
    a, b, never = object(), object(), object()
    plugin._callbacks += [a, never, b]
    assert newest_callback(plugin) is b and newest_callback(object()) is None
    fired.fired(plugin, a)
    clock.now = 2.0
    fired.fired(plugin, b)
    clock.now = 4.9
    assert fired.prune() == 0 and plugin._callbacks == [a, never, b]
    clock.now = 5.0
    assert fired.prune() == 1 and plugin._callbacks == [never, b]
    clock.now = 7.5
    assert fired.prune() == 1 and plugin._callbacks == [never]  # the unfired one stays
    assert fired.released == 2
    fired.fired(plugin, None)  # a plugin that keeps nothing: nothing to release
    clock.now = 100.0
    assert fired.prune() == 0


async def test_a_vehicle_commanded_many_times_keeps_few_callbacks(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any
) -> None:
    """Sixty gotos and holds through real MAVSDK: the action plugin keeps only the callbacks
    of the last grace period, not one per command."""
    fleet = make_sim_fleet(1, "px4")
    (vehicle,) = await connect_vehicles(fleet)
    vehicle._hub.fired.grace_s = 0.0
    await fly_up([vehicle], fleet, wait_until)
    home = vehicle.telemetry().home
    for i in range(30):
        await vehicle.goto(GotoTarget(offset(home, 5.0 + i % 3, 5.0, 12.0), 0.0))
        await vehicle.hold()
    kept = len(vehicle._action._callbacks)
    assert kept <= 3, kept
    assert vehicle._hub.fired.released >= 55
