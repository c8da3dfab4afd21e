"""The in-process event bus: plans, dispatch results, telemetry, health, refusals, re-plans.

Publishers call :meth:`EventBus.publish` (never blocks, never raises); every subscriber owns a
bounded queue (:class:`Subscription`), and when a slow client lets its queue fill up the
*oldest* undelivered events are dropped and counted (``dropped``), so one slow WebSocket can
neither block the service nor make it grow without bound. Publish from the service's event
loop (the plan listeners, the fleet watchdog's callbacks and the dispatcher all run there);
:meth:`EventBus.publish_threadsafe` is for the rare caller on another thread.

Event kinds (:class:`EventKind`) and their ``data``:

=====================  ======================================================================
``plan``               the plan's collection ``properties`` (mission, seq, revision, trigger,
                       min_coverage, ...)
``dispatch``           a dispatch's per-vehicle results (:class:`service.schemas.DispatchPublic`)
``dispatch_vehicle``   one vehicle's progress or failure later on (arrived, refused, lost ...)
``command_refused``    a command refused (safety gate, vehicle, lost), with its reason
``telemetry``          every vehicle's :class:`service.schemas.VehiclePublic`, about 2 Hz
``health``             a watchdog transition (vehicle, previous, current, reason)
``replan``             a re-plan caused by a vehicle lost or returned (trigger, result)
``planner_error``      a re-plan failed: the mission's vehicles hold where they are
``takeover``           a pilot, another ground station or a failsafe took a vehicle (mode,
                       reason): the service sends it nothing until an operator's ``resume``
``statustext``         a STATUSTEXT from a vehicle (severity 0 emergency .. 7 debug, text)
=====================  ======================================================================
"""

from __future__ import annotations

import asyncio
import itertools
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from enum import StrEnum
from typing import Any

from pydantic import BaseModel, Field

logger = logging.getLogger(__name__)

#: Undelivered events a subscriber may hold before the oldest are dropped.
DEFAULT_QUEUE_SIZE = 512


class EventKind(StrEnum):
    PLAN = "plan"
    DISPATCH = "dispatch"
    DISPATCH_VEHICLE = "dispatch_vehicle"
    COMMAND_REFUSED = "command_refused"
    TELEMETRY = "telemetry"
    HEALTH = "health"
    REPLAN = "replan"
    PLANNER_ERROR = "planner_error"
    TAKEOVER = "takeover"
    STATUSTEXT = "statustext"


class Event(BaseModel):
    """One event as sent on ``GET /v1/events``."""

    id: int = Field(description="increases by one per published event (gaps = dropped)")
    type: EventKind
    at: datetime
    mission: int | None = None
    vehicle: str | None = None
    data: dict[str, Any] = Field(default_factory=dict)


class Subscription:
    """One subscriber's bounded queue; iterate it, or :meth:`get` with a timeout."""

    def __init__(self, bus: EventBus, maxsize: int, kinds: frozenset[EventKind] | None) -> None:
        self._bus = bus
        self._queue: asyncio.Queue[Event] = asyncio.Queue(maxsize)
        self.kinds = kinds
        self.dropped = 0
        self.closed = False

    def _offer(self, event: Event) -> None:
        if self.kinds is not None and event.type not in self.kinds:
            return
        while self._queue.full():
            self._queue.get_nowait()
            self.dropped += 1
        self._queue.put_nowait(event)

    async def get(self, timeout_s: float | None = None) -> Event:
        """The next event (``TimeoutError`` after ``timeout_s``)."""
        async with asyncio.timeout(timeout_s):
            return await self._queue.get()

    def get_nowait(self) -> Event | None:
        try:
            return self._queue.get_nowait()
        except asyncio.QueueEmpty:
            return None

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._bus._subscribers.discard(self)

    def __aiter__(self) -> Subscription:
        return self

    async def __anext__(self) -> Event:
        if self.closed:
            raise StopAsyncIteration
        return await self.get()


class EventBus:
    """Fan-out of :class:`Event` to every :class:`Subscription`."""

    def __init__(self) -> None:
        self._subscribers: set[Subscription] = set()
        self._ids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None

    @property
    def subscribers(self) -> int:
        return len(self._subscribers)

    def subscribe(
        self, *, maxsize: int = DEFAULT_QUEUE_SIZE, kinds: set[EventKind] | None = None
    ) -> Subscription:
        """A new subscription receiving every event published from now on (of ``kinds``)."""
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self._loop = asyncio.get_running_loop()
        subscription = Subscription(self, maxsize, None if kinds is None else frozenset(kinds))
        self._subscribers.add(subscription)
        return subscription

    @contextmanager
    def subscription(
        self, *, maxsize: int = DEFAULT_QUEUE_SIZE, kinds: set[EventKind] | None = None
    ) -> Iterator[Subscription]:
        """``with bus.subscription() as sub:`` -- closed when the block ends."""
        sub = self.subscribe(maxsize=maxsize, kinds=kinds)
        try:
            yield sub
        finally:
            sub.close()

    def publish(
        self,
        kind: EventKind,
        data: dict[str, Any] | None = None,
        *,
        mission: int | None = None,
        vehicle: str | None = None,
    ) -> Event:
        """Deliver an event to every subscriber now; never blocks, never raises for a subscriber."""
        event = Event(
            id=next(self._ids),
            type=kind,
            at=datetime.now(UTC),
            mission=mission,
            vehicle=vehicle,
            data=data or {},
        )
        for subscription in list(self._subscribers):
            try:
                subscription._offer(event)
            except Exception:  # pragma: no cover - a queue bug must not stop the publisher
                logger.exception("event delivery failed")
        return event

    def publish_threadsafe(
        self,
        kind: EventKind,
        data: dict[str, Any] | None = None,
        *,
        mission: int | None = None,
        vehicle: str | None = None,
    ) -> None:
        """:meth:`publish` from another thread (scheduled on the subscribers' loop)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        loop.call_soon_threadsafe(
            lambda: self.publish(kind, data, mission=mission, vehicle=vehicle)
        )
