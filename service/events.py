"""The in-process event bus: plans, dispatch results, telemetry, health, refusals, re-plans.

Publishers call :meth:`EventBus.publish` (never blocks, never raises); every subscriber owns a
bounded queue (:class:`Subscription`). Publish from the service's event loop (the plan
listeners, the fleet watchdog's callbacks and the dispatcher all run there);
:meth:`EventBus.publish_threadsafe` is for the rare caller on another thread.

**Nothing is lost silently.** A subscriber receives every event published while it is
subscribed (of its kinds), in publish order, or it is *dropped*: when an event finds its
queue full (``maxsize`` events waiting), the subscription is closed, its queue freed and
removed from the bus, and its next :meth:`Subscription.get` raises
:class:`SlowSubscriberError` saying how many events it will never get. A slow consumer can
therefore neither block the publisher nor make the service grow, and what it has received
is always a gap-free prefix.

**Order and gaps.** ``Event.id`` counts every published event (one bus-wide counter) and
``Event.type_seq`` the events of one type. A subscriber of every kind sees ids increase by
exactly one; one subscribed to some kinds sees ids increase (the other kinds make gaps) and,
per kind, ``type_seq`` increase by exactly one. :attr:`EventBus.next_id` and
:meth:`EventBus.next_type_seq`, read when subscribing, say what the first event will carry,
so a subscriber can check its very first event too.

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
``coverage``           once a second per mission: the realized least coverage of its latest
                       route beside the plan's, and the time below the plan / unseen
                       (:mod:`service.coverage_monitor`)
``relief``             a mission's relief schedule when it changes materially: each vehicle's
                       remaining time and state, who relieves whom when, guards kept, and
                       ``message`` when the fleet cannot keep the plan's guards
                       (:mod:`service.relief_monitor`)
``relief_flight``      a step of a relief being flown (``action``: launched, waiting,
                       handed_over, home, landing, returning, return_refused, landed,
                       ready, failed, cancelled; the
                       vehicle, whom it relieves, ``note``) (:mod:`service.relief_flights`)
=====================  ======================================================================
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from enum import StrEnum
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr

from service.errors import ServiceError

logger = logging.getLogger(__name__)

#: Undelivered events a subscriber may hold; one more and it is dropped.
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
    COVERAGE = "coverage"
    RELIEF = "relief"
    RELIEF_FLIGHT = "relief_flight"


class SlowSubscriberError(ServiceError):
    """A subscriber let its queue overflow and was dropped: ``undelivered`` events (the ones
    waiting and the one that found the queue full) will never reach it."""

    def __init__(self, undelivered: int, maxsize: int, client: str | None = None) -> None:
        super().__init__(
            f"too slow: {undelivered} events undelivered (queue of {maxsize} overflowed)"
        )
        self.undelivered = undelivered
        self.maxsize = maxsize
        self.client = client


class SubscriptionClosedError(ServiceError):
    """:meth:`Subscription.get` on a closed subscription with nothing left to give."""


class Event(BaseModel):
    """One event as sent on ``GET /v1/events``."""

    # frozen: one instance goes to every subscriber, and its JSON is cached
    model_config = ConfigDict(frozen=True)

    id: int = Field(description="increases by one per published event, of any type")
    type: EventKind
    type_seq: int = Field(description="increases by one per published event of this type")
    at: datetime
    mission: int | None = None
    vehicle: str | None = None
    data: dict[str, Any] = Field(default_factory=dict)

    _text: str | None = PrivateAttr(default=None)

    def json_text(self) -> str:
        """The event as JSON, serialized once however many clients it is sent to."""
        if self._text is None:
            self._text = self.model_dump_json()
        return self._text


class Subscription:
    """One subscriber's bounded queue; iterate it, or :meth:`get` with a timeout.

    Parameters
    ----------
    bus
        The bus it is on.
    maxsize
        Events it may hold; the next one drops it (module docstring).
    kinds
        The kinds it receives (None: all).
    client
        Who consumes it, for the log and :attr:`EventBus.clients` (a stream's remote
        address); None for a consumer inside the service.
    """

    def __init__(
        self,
        bus: EventBus,
        maxsize: int,
        kinds: frozenset[EventKind] | None,
        client: str | None = None,
    ) -> None:
        self._bus = bus
        self._events: deque[Event] = deque()
        self._ready = asyncio.Event()
        self._closed_event = asyncio.Event()
        self.maxsize = maxsize
        self.kinds = kinds
        self.client = client
        self.closed = False
        self.overflowed = False
        #: Events lost to this subscriber when it was dropped (0 while it is live).
        self.undelivered = 0

    @property
    def pending(self) -> int:
        """Events waiting in the queue."""
        return len(self._events)

    def _offer(self, event: Event) -> None:
        if self.closed or (self.kinds is not None and event.type not in self.kinds):
            return
        if len(self._events) >= self.maxsize:
            self._drop(len(self._events) + 1)
            return
        self._events.append(event)
        self._ready.set()

    def _drop(self, undelivered: int) -> None:
        self.overflowed = True
        self.undelivered = undelivered
        self._events.clear()  # the memory comes back now, not when the consumer wakes
        self.close()
        logger.warning(
            "event subscriber %s dropped: too slow, %d events undelivered",
            self.client or "(in-process)",
            undelivered,
            extra={"client": self.client},
        )

    async def get(self, timeout_s: float | None = None) -> Event:
        """The next event.

        Raises
        ------
        TimeoutError
            Nothing within ``timeout_s``.
        SlowSubscriberError
            The subscription overflowed and was dropped.
        SubscriptionClosedError
            It was closed and every event it held was taken.
        """
        async with asyncio.timeout(timeout_s):
            while True:
                event = self.get_nowait()
                if event is not None:
                    return event
                if self.closed:
                    raise SubscriptionClosedError("the subscription is closed")
                self._ready.clear()
                await self._ready.wait()

    def get_nowait(self) -> Event | None:
        """The next event, None when none waits; raises :class:`SlowSubscriberError` once
        dropped (a None then would hide the loss)."""
        if self.overflowed:
            raise SlowSubscriberError(self.undelivered, self.maxsize, self.client)
        return self._events.popleft() if self._events else None

    async def wait_closed(self) -> None:
        """Return once the subscription is closed (by :meth:`close` or dropped)."""
        await self._closed_event.wait()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._bus._subscribers.discard(self)
            self._ready.set()
            self._closed_event.set()

    def __aiter__(self) -> Subscription:
        return self

    async def __anext__(self) -> Event:
        try:
            return await self.get()
        except SubscriptionClosedError:
            raise StopAsyncIteration from None


class EventBus:
    """Fan-out of :class:`Event` to every :class:`Subscription`."""

    def __init__(self) -> None:
        self._subscribers: set[Subscription] = set()
        self._next_id = 1
        self._type_seqs: dict[EventKind, int] = {}
        self._loop: asyncio.AbstractEventLoop | None = None

    @property
    def subscribers(self) -> int:
        return len(self._subscribers)

    @property
    def clients(self) -> int:
        """Subscriptions with a ``client`` (the event stream's connections)."""
        return sum(1 for s in self._subscribers if s.client is not None)

    @property
    def next_id(self) -> int:
        """The id the next published event gets."""
        return self._next_id

    def next_type_seq(self, kind: EventKind) -> int:
        """The ``type_seq`` the next published event of ``kind`` gets."""
        return self._type_seqs.get(kind, 0) + 1

    def subscribe(
        self,
        *,
        maxsize: int = DEFAULT_QUEUE_SIZE,
        kinds: set[EventKind] | None = None,
        client: str | None = None,
    ) -> Subscription:
        """A new subscription receiving every event published from now on (of ``kinds``)."""
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self._loop = asyncio.get_running_loop()
        wanted = None if kinds is None else frozenset(kinds)
        subscription = Subscription(self, maxsize, wanted, client)
        self._subscribers.add(subscription)
        return subscription

    @contextmanager
    def subscription(
        self,
        *,
        maxsize: int = DEFAULT_QUEUE_SIZE,
        kinds: set[EventKind] | None = None,
        client: str | None = None,
    ) -> Iterator[Subscription]:
        """``with bus.subscription() as sub:`` -- closed when the block ends."""
        sub = self.subscribe(maxsize=maxsize, kinds=kinds, client=client)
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
        """Deliver an event to every subscriber now; never blocks, never raises for a
        subscriber (one that is full is dropped instead)."""
        type_seq = self._type_seqs.get(kind, 0) + 1
        self._type_seqs[kind] = type_seq
        event = Event(
            id=self._next_id,
            type=kind,
            type_seq=type_seq,
            at=datetime.now(UTC),
            mission=mission,
            vehicle=vehicle,
            data=data or {},
        )
        self._next_id += 1
        # a copy: dropping a subscriber removes it from the set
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
