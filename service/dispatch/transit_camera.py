"""Where one vehicle's camera looks while it flies: :class:`TransitCamera`.

A goto's yaw is its guard's, the heading it holds on station; on the way -- minutes at a
transit layer while the parade walks on -- the camera turns to where it sees the parade from
where the vehicle is (the dispatcher's ``watch_yaw``, :mod:`service.transit_yaw`), every
:attr:`~service.dispatch.config.DispatchConfig.transit_watch_s`, and back to the guard's yaw
on station. The pilot (:mod:`service.dispatch.pilot`) owns one per vehicle and says when a
goto went, when it waits and when it is on station; the turns go through its ``turn``
callable (the dispatcher's logged ``turn`` command).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Awaitable, Callable

from fleet.types import CommandOutcome, GeoPosition
from service.dispatch.config import DispatchConfig

__all__ = ["TransitCamera", "Turn", "WatchYaw", "angle_deg"]

logger = logging.getLogger(__name__)

#: ``(mission, here) -> compass yaw`` that watches the parade from ``here`` (None: nothing seen)
WatchYaw = Callable[[int, GeoPosition], float | None]
#: ``(yaw, why) -> outcome``: send one turn (``why``: ``transit`` or ``on_station``)
Turn = Callable[[float, str], Awaitable[CommandOutcome]]


def angle_deg(a: float, b: float) -> float:
    """How far apart two compass yaws are, degrees in ``[0, 180]``."""
    return abs((a - b + 180.0) % 360.0 - 180.0)


class TransitCamera:
    """One vehicle's camera heading over its flights.

    ``here()`` is where the vehicle is (None: unknown), ``watch()`` the dispatcher's current
    ``watch_yaw`` (None: nobody watches; every goto keeps its guard's yaw). A *flight* is any
    object standing for one order (the pilot's :class:`~service.dispatch.pilot.FlightOrder`):
    turns on the way belong to the flight whose goto went last.
    """

    def __init__(
        self,
        vehicle_id: str,
        config: DispatchConfig,
        here: Callable[[], GeoPosition | None],
        watch: Callable[[], WatchYaw | None],
    ) -> None:
        self.vehicle_id = vehicle_id
        self.config = config
        self._here = here
        self._watch = watch
        #: the yaw the vehicle was last told (a goto's or a turn's), None before any
        self.facing_deg: float | None = None
        self._flight: object | None = None
        self._due = 0.0
        self._turning: asyncio.Task[None] | None = None

    @property
    def _extra(self) -> dict[str, str]:
        return {"vehicle_id": self.vehicle_id}

    def goto_yaw(self, mission_id: int, guard_yaw_deg: float, *, final: bool) -> float:
        """A goto's yaw: the guard's for the goto onto the guard; on the way, where the camera
        sees the parade from where the vehicle is, when it sees any (so no goto turns the
        camera back to the guard's yaw mid-flight)."""
        if final or self.config.transit_watch_s <= 0:
            return guard_yaw_deg
        yaw = self._watched(mission_id)
        return guard_yaw_deg if yaw is None else yaw

    def went(self, flight: object, yaw_deg: float) -> None:
        """A goto of ``flight`` went with ``yaw_deg``: its waits look from now on."""
        self.facing_deg = yaw_deg
        if self._flight is not flight:
            self._flight = flight
            self._due = time.monotonic() + self.config.transit_watch_s

    def look(self, flight: object, mission_id: int, turn: Turn) -> None:
        """Every ``transit_watch_s`` of a flight whose goto went, turn the camera to where it
        sees the parade from here when that is ``transit_turn_deg`` or more off. The turn goes
        beside the flight (the wait that calls this goes on polling: a corner's next goto is
        not held up by a turn's answer); one that fails is logged and the flight goes on
        looking where it looks, without further turns."""
        period = self.config.transit_watch_s
        now = time.monotonic()
        if self._flight is not flight or period <= 0 or now < self._due:
            return
        if self._turning is not None and not self._turning.done():
            return
        self._due = now + period
        yaw = self._watched(mission_id)
        if yaw is None or self.facing_deg is None:
            return
        if angle_deg(yaw, self.facing_deg) < self.config.transit_turn_deg:
            return
        loop = asyncio.get_running_loop()
        self._turning = loop.create_task(self._on_the_way(flight, yaw, turn))

    async def on_station(
        self, flight: object, guard_yaw_deg: float, turn: Turn
    ) -> CommandOutcome | None:
        """``flight`` is over: the guard's yaw again if the camera was turned on the way (after
        a turn still going). The failed outcome of two tries, or None (done or not needed: a
        flight none of whose gotos went has nothing to turn back from)."""
        went = self._flight is flight
        self._flight = None
        if not went:
            return None
        if self._turning is not None:
            await asyncio.shield(self._turning)
        if self.facing_deg is None or angle_deg(self.facing_deg, guard_yaw_deg) <= 1.0:
            return None
        outcome: CommandOutcome | None = None
        for _ in range(2):
            outcome = await self._turn(guard_yaw_deg, "on_station", turn)
            if outcome.ok:
                return None
        return outcome

    async def close(self) -> None:
        if self._turning is not None:
            self._turning.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._turning

    async def _on_the_way(self, flight: object, yaw_deg: float, turn: Turn) -> None:
        outcome = await self._turn(yaw_deg, "transit", turn)
        if not outcome.ok:
            logger.warning(
                "%s: camera not re-aimed on the way: %s",
                self.vehicle_id,
                outcome.error,
                extra=self._extra,
            )
            if self._flight is flight:
                self._due = math.inf  # not again this flight: the flight matters more

    async def _turn(self, yaw_deg: float, why: str, turn: Turn) -> CommandOutcome:
        outcome = await turn(yaw_deg, why)
        if outcome.ok:
            self.facing_deg = yaw_deg
        return outcome

    def _watched(self, mission_id: int) -> float | None:
        """The watch's yaw from where the vehicle is (None: no watch, no position, or it sees
        nothing of the parade); a watch that raises is logged, never the flight's end."""
        watch = self._watch()
        here = self._here()
        if watch is None or here is None:
            return None
        try:
            return watch(mission_id, here)
        except Exception:
            logger.exception("%s: where to look on the way", self.vehicle_id, extra=self._extra)
            return None
