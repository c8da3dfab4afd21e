"""What a mission sets on the vehicles themselves: their fence, return altitude and speed.

The service's layers and safety gate keep its own gotos apart and inside the mission; these
are the autopilots' own second lines behind them, for what the service does not command: a
failsafe's or an operator's RTL climbs to a return altitude one separation from every other
vehicle's (:func:`service.dispatch.layers.return_altitudes`), the mission's geofence and
ceiling become the vehicle's fence, and a mission's ``cruise_speed_m_s`` its transit speed.
:class:`VehicleLimits` sends only what changed, after an order's first command (a parameter
write must not delay a take-off or a goto), and takes them all back when the service stops.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Awaitable, Callable, Coroutine, Sequence
from typing import Any, Protocol

from shapely.geometry import Point, Polygon

from fleet.manager import Fleet
from fleet.safety import SafetyGate
from fleet.types import CommandOutcome, GeoPosition, HealthState
from service.dispatch.config import DispatchConfig
from service.dispatch.gate import vehicle_fence
from service.dispatch.layers import Layers, return_altitudes
from service.dispatch.pilot import FlightOrder
from service.schemas import MissionPublic

__all__ = ["VehicleLimits"]

logger = logging.getLogger(__name__)

#: A vehicle's limits as last set: return altitude AMSL, fence ring, ceiling AMSL, speed.
Limits = tuple[float | None, tuple[tuple[float, float], ...], float, float | None]


class SendCommand(Protocol):
    """:meth:`service.dispatch.dispatcher.Dispatcher.command` for an order's vehicle."""

    def __call__(
        self,
        order: FlightOrder | None,
        command: str,
        payload: dict[str, Any],
        send: Callable[[Fleet], Awaitable[CommandOutcome | dict[str, CommandOutcome]]],
    ) -> Awaitable[CommandOutcome]: ...


class VehicleLimits:
    """The limits each vehicle has, and the commands that set and clear them.

    Parameters
    ----------
    fleet
        The fleet (telemetry for the homes; the clearing commands at shutdown).
    config
        The dispatch limits (the ceiling above the guard altitude).
    command
        Logs, sends and completes one command (the dispatcher's command log).
    spawn
        Runs a coroutine in the background.
    """

    def __init__(
        self,
        fleet: Fleet,
        config: DispatchConfig,
        command: SendCommand,
        spawn: Callable[[Coroutine[Any, Any, None]], None],
    ) -> None:
        self._fleet = fleet
        self._config = config
        self._command = command
        self._spawn = spawn
        # the limits set on each vehicle (only changes are sent)
        self._limits: dict[str, Limits] = {}
        self._fenced: set[str] = set()
        self._sped: set[str] = set()  # vehicles whose cruise speed a mission changed
        self._returning: set[str] = set()  # ... and whose return altitude

    def send(
        self,
        mission: MissionPublic,
        orders: Sequence[FlightOrder],
        gate: SafetyGate,
        layers: Layers,
    ) -> None:
        """Set the mission's limits (:meth:`_set`) on each order's vehicle where they are not
        set yet, in the background."""
        returns = return_altitudes(mission, self._config)
        fence = vehicle_fence(gate.config.geofence, max(mission.min_separation_m, 5.0))
        ceiling = mission.origin.ground_alt_amsl_m + self._config.max_alt_m + layers.spacing_m
        for order in orders:
            limits = (
                returns.get(order.vehicle_id),
                tuple(fence),
                ceiling,
                mission.cruise_speed_m_s,
            )
            if self._limits.get(order.vehicle_id) != limits:
                self._limits[order.vehicle_id] = limits
                self._spawn(self._set(order, *limits))

    async def _set(
        self,
        order: FlightOrder,
        return_amsl_m: float | None,
        fence: Sequence[tuple[float, float]],
        ceiling_amsl_m: float,
        cruise_m_s: float | None,
    ) -> None:
        """What the mission sets on the vehicle itself: its own return altitude (a
        failsafe's or an operator's RTL climbs there, one separation from the others'), the
        mission's fence and ceiling as its own fence (second lines behind the layers and the
        gate), and the mission's transit speed, if it asks for one."""
        vid = order.vehicle_id
        # after the order's first command: parameter writes must not delay that one (the
        # shield keeps a cancelled task from cancelling the future the dispatch waits on)
        await asyncio.shield(order.first)
        t = self._fleet.telemetry(vid)[vid]
        if t.home is None:
            self._limits.pop(vid, None)  # try again with the next dispatch
            return
        home = t.home
        ok = True
        if return_amsl_m is not None:
            alt_rel = return_amsl_m - home.alt_amsl_m
            outcome = await self._command(
                order,
                "set_return_altitude",
                {"alt_rel_m": alt_rel, "alt_amsl_m": return_amsl_m},
                lambda f: f.set_return_altitude(alt_rel, vid),
            )
            ok = outcome.ok
            if ok:
                self._returning.add(vid)
        if cruise_m_s is not None or vid in self._sped:
            outcome = await self._command(
                order,
                "set_cruise_speed",
                {"speed_m_s": cruise_m_s},
                lambda f: f.set_cruise_speed(cruise_m_s, vid),
            )
            ok = ok and outcome.ok
            if outcome.ok and cruise_m_s is not None:
                self._sped.add(vid)
            elif outcome.ok:
                self._sped.discard(vid)
        if _inside(home, fence):
            ceiling_rel = ceiling_amsl_m - home.alt_amsl_m
            outcome = await self._command(
                order,
                "set_fence",
                {"vertices": len(fence), "ceiling_rel_m": ceiling_rel},
                lambda f: f.set_fence(fence, ceiling_rel, vid),
            )
            ok = ok and outcome.ok
            if outcome.ok:
                self._fenced.add(vid)
        else:
            logger.warning(
                "%s: home outside mission %s's fence; no fence uploaded to the vehicle",
                vid,
                order.mission_id,
                extra={"vehicle_id": vid},
            )
        if not ok:
            self._limits.pop(vid, None)

    async def clear(self, timeout_s: float = 10.0) -> None:
        """The missions end (shutdown): their fences come off the vehicles, and the vehicles'
        own cruise speeds and return altitudes go back."""

        def alive(vids: set[str]) -> list[str]:
            return [v for v in sorted(vids) if self._fleet.health(v) is not HealthState.LOST]

        fenced, sped, returning = alive(self._fenced), alive(self._sped), alive(self._returning)
        self._fenced.clear()
        self._sped.clear()
        self._returning.clear()
        self._limits.clear()
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                if fenced:
                    await self._fleet.set_fence(None, 0.0, fenced)
                if sped:
                    await self._fleet.set_cruise_speed(None, sped)
                if returning:
                    await self._fleet.set_return_altitude(None, returning)


def _inside(point: GeoPosition, ring: Sequence[tuple[float, float]]) -> bool:
    """Whether ``point`` lies inside the ``(lat, lon)`` polygon ``ring``."""
    return bool(Polygon(ring).contains(Point(point.lat, point.lon)))
