"""The fleet: N vehicle adapters, their health watchdog, the safety gate and batch commands.

:class:`Fleet` builds one :class:`fleet.adapter.VehicleAdapter` per :class:`VehicleSpec`
through an injected factory (the MAVSDK adapter in production, whatever a test wants
otherwise), connects them in parallel, refuses duplicate MAVLink system ids, evaluates the
:class:`fleet.health.HealthWatchdog` every ``poll_interval_s`` and publishes its events.

Batch commands return a :class:`fleet.types.CommandOutcome` per vehicle, failures included as
values (``summarize`` turns them into "4 of 6 accepted, d3 timed out"); one vehicle's failure
never stops the others. :meth:`Fleet.goto_many` runs the safety gate on the whole batch first,
then sends the accepted gotos in parallel. A vehicle the watchdog marks lost is not sent
anything (:class:`fleet.errors.VehicleLost`). Every command also has a fleet-level deadline on
top of the adapter's own (a backstop: an adapter that hangs becomes a
:class:`fleet.errors.CommandTimeout`).

Separation claims: the gate compares a new target with where the other vehicles are going. The
fleet remembers each vehicle's last accepted goto target (a hold claims the position it holds
at); a vehicle with no target claim that is in the air claims its live position. A land or
return-to-launch drops the target claim (the live position takes over while airborne). A goto
in flight claims both its previous position and its new target (so a batch checked meanwhile
sees it); success keeps the new target, a refusal restores the previous claim, a timeout keeps
both (it may be flying there) until the next goto or hold.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable, Mapping, Sequence
from dataclasses import replace
from typing import Protocol, runtime_checkable

from fleet.adapter import VehicleAdapter
from fleet.altitude import amsl_from_relative
from fleet.autopilots import flavour_for
from fleet.errors import (
    CommandError,
    CommandTimeout,
    ConnectionFailed,
    DuplicateSystemId,
    FleetError,
    SafetyViolation,
    UnknownVehicle,
    VehicleLost,
)
from fleet.fleetfile import load_fleet_file
from fleet.health import HealthConfig, HealthWatchdog
from fleet.safety import SafetyGate
from fleet.types import (
    CommandOutcome,
    GeoPosition,
    GotoTarget,
    HealthEvent,
    HealthState,
    ModeSeen,
    Performance,
    StatusText,
    Telemetry,
    VehicleSpec,
)

__all__ = ["AdapterFactory", "Fleet", "HealthSubscription", "summarize"]

logger = logging.getLogger(__name__)

AdapterFactory = Callable[[VehicleSpec], VehicleAdapter]
"""Builds the adapter of one vehicle (not yet connected) from its spec."""

HealthCallback = Callable[[HealthEvent], None]


@runtime_checkable
class _ReportsSystemId(Protocol):
    """Adapters that know the system id they found on the link (optional capability)."""

    @property
    def system_id(self) -> int | None: ...


class HealthSubscription:
    """An async iterator of health events, registered when created (no event is missed).

    ``async for event in fleet.subscribe(): ...``; :meth:`close` (or leaving a ``with`` block)
    ends the iteration. Holds at most ``maxsize`` undelivered events, dropping the oldest.
    """

    def __init__(self, fleet: Fleet, maxsize: int = 256) -> None:
        self._fleet = fleet
        self._queue: asyncio.Queue[HealthEvent | None] = asyncio.Queue(maxsize)
        self._closed = False

    def _put(self, event: HealthEvent | None) -> None:
        if self._queue.full():
            dropped = self._queue.get_nowait()
            logger.warning("health subscriber too slow, dropped %s", dropped)
        self._queue.put_nowait(event)

    def __aiter__(self) -> HealthSubscription:
        return self

    async def __anext__(self) -> HealthEvent:
        if self._closed and self._queue.empty():
            raise StopAsyncIteration
        event = await self._queue.get()
        if event is None:
            raise StopAsyncIteration
        return event

    async def next(self, timeout_s: float) -> HealthEvent:
        """The next event, or :class:`TimeoutError` after ``timeout_s``."""
        async with asyncio.timeout(timeout_s):
            return await self.__anext__()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._fleet._unsubscribe(self)
            self._put(None)

    def __enter__(self) -> HealthSubscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Fleet:
    """N vehicles behind one API.

    Parameters
    ----------
    specs
        The vehicles (ids and system ids must be unique).
    factory
        Builds each vehicle's adapter.
    safety
        The gate every goto must pass. Without one, every goto is refused (rule
        ``no_safety_gate``): there is no way to fly around the gate. Settable later through
        :attr:`safety` (e.g. when a mission defines its geofence).
    health
        Watchdog thresholds; defaults to :class:`HealthConfig()`.
    clock
        Monotonic seconds for the watchdog's event stamps.
    command_deadline_s
        Fleet-level backstop deadline per command and vehicle; must exceed the adapter's own
        deadline (retries included) so that the adapter's typed error normally wins.

    Raises
    ------
    ValueError
        Duplicate vehicle ids.
    DuplicateSystemId
        Two specs with the same ``sysid``.
    """

    def __init__(
        self,
        specs: Sequence[VehicleSpec],
        factory: AdapterFactory,
        *,
        safety: SafetyGate | None = None,
        health: HealthConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        command_deadline_s: float = 60.0,
    ) -> None:
        if not (math.isfinite(command_deadline_s) and command_deadline_s > 0):
            raise ValueError(f"command_deadline_s must be > 0, got {command_deadline_s}")
        ids = [s.vehicle_id for s in specs]
        duplicates = sorted({i for i in ids if ids.count(i) > 1})
        if duplicates:
            raise ValueError(f"duplicate vehicle ids: {', '.join(duplicates)}")
        by_sysid: dict[int, list[str]] = {}
        for spec in specs:
            if spec.sysid is not None:
                by_sysid.setdefault(spec.sysid, []).append(spec.vehicle_id)
        for sysid, owners in by_sysid.items():
            if len(owners) > 1:
                raise DuplicateSystemId(sysid, tuple(owners))
        self.specs: dict[str, VehicleSpec] = {s.vehicle_id: s for s in specs}
        self.safety = safety
        self.health_config = health if health is not None else HealthConfig()
        self.command_deadline_s = command_deadline_s
        self._watchdog = HealthWatchdog(self.health_config, clock=clock)
        self._adapters: dict[str, VehicleAdapter] = {s.vehicle_id: factory(s) for s in specs}
        self._targets: dict[str, tuple[GeoPosition, ...]] = {}
        self._subscriptions: set[HealthSubscription] = set()
        self._callbacks: list[HealthCallback] = []
        self._watch_task: asyncio.Task[None] | None = None

    @classmethod
    def from_fleet_file(
        cls,
        path: str | os.PathLike[str],
        factory: AdapterFactory,
        *,
        safety: SafetyGate | None = None,
        health: HealthConfig | None = None,
        command_deadline_s: float = 60.0,
    ) -> Fleet:
        """A fleet of the vehicles of a fleet file (see :mod:`fleet.fleetfile`)."""
        return cls(
            load_fleet_file(path),
            factory,
            safety=safety,
            health=health,
            command_deadline_s=command_deadline_s,
        )

    # -- life cycle ------------------------------------------------------------------------

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        return tuple(self._adapters)

    def adapter(self, vehicle_id: str) -> VehicleAdapter:
        """The adapter of one vehicle (``KeyError`` if unknown)."""
        return self._adapters[vehicle_id]

    async def connect(self, timeout_s: float = 30.0) -> dict[str, CommandOutcome]:
        """Connect every vehicle in parallel and start the watchdog.

        A vehicle that does not connect is an outcome, not an exception: it stays ``lost``
        until its heartbeats show up.

        Raises
        ------
        DuplicateSystemId
            Two vehicles announce the same system id: an adapter refused one (MAVSDK would merge
            them), or two connected adapters report the same ``system_id``. The fleet is
            misconfigured; close it.
        """

        duplicates: list[DuplicateSystemId] = []

        async def connect_one(adapter: VehicleAdapter) -> None:
            try:
                await adapter.connect(timeout_s)
            except DuplicateSystemId as exc:
                duplicates.append(exc)
                raise

        outcomes = await self._run_many(
            "connect", self.vehicle_ids, connect_one, deadline_s=timeout_s + 5.0, check_lost=False
        )
        if duplicates:
            raise duplicates[0]
        self._check_system_ids()
        self.start_watchdog()
        return outcomes

    def _check_system_ids(self) -> None:
        owners: dict[int, list[str]] = {}
        for vehicle_id, adapter in self._adapters.items():
            sysid = adapter.system_id if isinstance(adapter, _ReportsSystemId) else None
            if sysid is not None:
                owners.setdefault(sysid, []).append(vehicle_id)
        for sysid, ids in owners.items():
            if len(ids) > 1:
                raise DuplicateSystemId(sysid, tuple(ids))

    def start_watchdog(self) -> None:
        """Evaluate health every ``poll_interval_s`` in a background task (idempotent)."""
        if self._watch_task is None or self._watch_task.done():
            self._watch_task = asyncio.get_running_loop().create_task(
                self._watch(), name="fleet-health-watchdog"
            )

    async def close(self) -> None:
        """Stop the watchdog, end subscriptions and close every adapter."""
        if self._watch_task is not None:
            self._watch_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._watch_task
            self._watch_task = None
        for subscription in list(self._subscriptions):
            subscription.close()
        results = await asyncio.gather(
            *(a.close() for a in self._adapters.values()), return_exceptions=True
        )
        for vehicle_id, result in zip(self._adapters, results, strict=True):
            if isinstance(result, BaseException):
                logger.warning(
                    "%s: close failed: %s", vehicle_id, result, extra={"vehicle_id": vehicle_id}
                )

    async def __aenter__(self) -> Fleet:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # -- health ----------------------------------------------------------------------------

    async def _watch(self) -> None:
        while True:
            self.check_health()
            await asyncio.sleep(self.health_config.poll_interval_s)

    def check_health(self) -> list[HealthEvent]:
        """Evaluate every vehicle once and publish the transitions (the watchdog loop's step)."""
        events = []
        for vehicle_id, adapter in self._adapters.items():
            try:
                snapshot = adapter.telemetry()
            except Exception as exc:  # an adapter bug must not stop the watchdog
                logger.exception(
                    "%s: telemetry() failed: %s", vehicle_id, exc, extra={"vehicle_id": vehicle_id}
                )
                snapshot = Telemetry(vehicle_id=vehicle_id)
            event = self._watchdog.update(replace(snapshot, vehicle_id=vehicle_id))
            if event is not None:
                events.append(event)
                self._publish(event)
        return events

    def _publish(self, event: HealthEvent) -> None:
        for subscription in list(self._subscriptions):
            subscription._put(event)
        for callback in list(self._callbacks):
            try:
                callback(event)
            except Exception:
                logger.exception(
                    "health callback failed for %s",
                    event.vehicle_id,
                    extra={"vehicle_id": event.vehicle_id},
                )

    def subscribe(self, maxsize: int = 256) -> HealthSubscription:
        """A new stream of health events (from now on)."""
        subscription = HealthSubscription(self, maxsize)
        self._subscriptions.add(subscription)
        return subscription

    def _unsubscribe(self, subscription: HealthSubscription) -> None:
        self._subscriptions.discard(subscription)

    async def health_events(self) -> AsyncIterator[HealthEvent]:
        """``async for event in fleet.health_events()``: like :meth:`subscribe`, registered at
        the first iteration."""
        with self.subscribe() as subscription:
            async for event in subscription:
                yield event

    def on_health_event(self, callback: HealthCallback) -> Callable[[], None]:
        """Call ``callback(event)`` on every transition; returns a function that unregisters it."""
        self._callbacks.append(callback)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._callbacks.remove(callback)

        return remove

    def health(self, vehicle_id: str) -> HealthState:
        """The watchdog's current state of one vehicle."""
        self._require(vehicle_id)
        return self._watchdog.state(vehicle_id)

    def health_reason(self, vehicle_id: str) -> str:
        self._require(vehicle_id)
        return self._watchdog.reason(vehicle_id)

    # -- telemetry -------------------------------------------------------------------------

    def telemetry(self, vehicle_id: str | None = None) -> dict[str, Telemetry]:
        """Latest snapshots, keyed by vehicle id, with the watchdog's health state."""
        ids = self._select(vehicle_id)
        return {
            vid: replace(
                self._adapters[vid].telemetry(), vehicle_id=vid, health=self._watchdog.state(vid)
            )
            for vid in ids
        }

    def performance(self, vehicle_id: str) -> Performance:
        """How one vehicle flies a goto (read from its parameters at connect)."""
        self._require(vehicle_id)
        return self._adapters[vehicle_id].performance

    def client_modes(self, vehicle_id: str) -> frozenset[str]:
        """The flight modes this fleet's own commands leave the vehicle in (empty: its
        autopilot's mode names are unknown), :attr:`fleet.autopilots.Flavour.client_modes`."""
        self._require(vehicle_id)
        return flavour_for(self._adapters[vehicle_id].autopilot).client_modes

    def status_texts(self, vehicle_id: str, after: int = 0) -> list[StatusText]:
        """One vehicle's STATUSTEXTs with ``seq > after``, oldest first."""
        self._require(vehicle_id)
        return self._adapters[vehicle_id].status_texts(after)

    def modes_seen(self, vehicle_id: str, after: int = 0) -> list[ModeSeen]:
        """One vehicle's flight modes with ``seq > after``, oldest first, once per change."""
        self._require(vehicle_id)
        return self._adapters[vehicle_id].modes_seen(after)

    def current_targets(self) -> dict[str, tuple[GeoPosition, ...]]:
        """Separation claims: each vehicle's last accepted target, else its position if flying.

        Usually one position per vehicle; two after a goto whose outcome is unknown (timed out):
        the old claim and the new target, until the next goto or hold of that vehicle.
        """
        claims: dict[str, tuple[GeoPosition, ...]] = {}
        for vehicle_id in self._adapters:
            own = self._claims_of(vehicle_id)
            if own:
                claims[vehicle_id] = own
        return claims

    def _claims_of(self, vehicle_id: str) -> tuple[GeoPosition, ...]:
        if vehicle_id in self._targets:
            return self._targets[vehicle_id]
        snapshot = self._adapters[vehicle_id].telemetry()
        if snapshot.in_air and snapshot.position is not None:
            return (snapshot.position,)
        return ()

    # -- commands --------------------------------------------------------------------------

    async def goto_many(self, targets: Mapping[str, GotoTarget]) -> dict[str, CommandOutcome]:
        """Send many vehicles to their targets: safety gate for the batch, then gotos in parallel.

        Returns one outcome per requested vehicle, in request order: unknown vehicle
        (``UnknownVehicle``), lost (``VehicleLost``; not checked by the gate, it keeps its
        current claim), refused by the gate (``SafetyViolation``, with the rule and margin in
        ``error``), or what the vehicle answered.
        """
        outcomes: dict[str, CommandOutcome] = {}
        known: dict[str, GotoTarget] = {}
        for vehicle_id, target in targets.items():
            if vehicle_id not in self._adapters:
                error: FleetError = UnknownVehicle(vehicle_id, "goto")
            elif self._watchdog.state(vehicle_id) is HealthState.LOST:
                age = self._adapters[vehicle_id].telemetry().heartbeat_age_s
                error = VehicleLost(vehicle_id, "goto", age)
            else:
                known[vehicle_id] = target
                continue
            outcomes[vehicle_id] = _failure(vehicle_id, "goto", error)
        refused = self._gate(known)
        for vehicle_id, violation in refused.items():
            logger.warning(
                "%s", violation, extra={"vehicle_id": vehicle_id, "rule": violation.rule}
            )
            outcomes[vehicle_id] = _failure(vehicle_id, "goto", violation)
        accepted = {vid: t for vid, t in known.items() if vid not in refused}
        # Reserve the new targets before the first await, so that a batch checked while these
        # gotos are in flight sees them (with the old claims, as either may turn out true).
        recorded = {vid: self._targets.get(vid) for vid in accepted}
        for vehicle_id, target in accepted.items():
            old = tuple(p for p in self._claims_of(vehicle_id) if p != target.position)
            self._targets[vehicle_id] = (*old, target.position)

        async def goto_one(adapter: VehicleAdapter, vehicle_id: str) -> None:
            await adapter.goto(accepted[vehicle_id])

        sent = await self._run_many("goto", accepted, goto_one, pass_id=True)
        for vehicle_id, outcome in sent.items():
            previous = recorded[vehicle_id]
            if outcome.ok:
                self._targets[vehicle_id] = (accepted[vehicle_id].position,)
            elif outcome.error_type in _NOT_EXECUTED and previous is not None:
                self._targets[vehicle_id] = previous
            elif outcome.error_type in _NOT_EXECUTED:
                self._targets.pop(vehicle_id, None)  # back to its live position
            # otherwise (timed out): it may be flying there; keep both claims until resolved
        outcomes.update(sent)
        return {vid: outcomes[vid] for vid in targets}

    def _gate(self, targets: Mapping[str, GotoTarget]) -> dict[str, SafetyViolation]:
        if self.safety is None:
            return {
                vid: SafetyViolation(
                    vid, "no_safety_gate", "no safety gate is configured (geofence, altitudes)"
                )
                for vid in targets
            }
        return self.safety.check_batch(targets, current_targets=self.current_targets())

    async def goto(self, vehicle_id: str, target: GotoTarget) -> CommandOutcome:
        """:meth:`goto_many` for one vehicle."""
        return (await self.goto_many({vehicle_id: target}))[vehicle_id]

    async def turn(self, vehicle_id: str, yaw_deg: float) -> CommandOutcome:
        """Turn a vehicle's camera to ``yaw_deg`` on its way (or on station): its target and
        its separation claim are unchanged, so no gate (the target passed it)."""
        self._require(vehicle_id)
        return (await self._run_many("turn", [vehicle_id], lambda a: a.turn(yaw_deg)))[vehicle_id]

    async def arm(self, vehicles: str | Iterable[str] | None = None) -> dict[str, CommandOutcome]:
        """Arm one vehicle, several, or all (``None``)."""
        return await self._run_many("arm", self._select(vehicles), lambda a: a.arm())

    async def takeoff(
        self, alt_rel_m: float, vehicles: str | Iterable[str] | None = None
    ) -> dict[str, CommandOutcome]:
        """Take off to ``alt_rel_m`` metres above each vehicle's home.

        Where the vehicle's home is known, the resulting AMSL altitude must pass the safety
        gate's altitude band (refused as ``SafetyViolation`` otherwise).
        """
        ids = self._select(vehicles)
        outcomes: dict[str, CommandOutcome] = {}
        allowed = []
        for vehicle_id in ids:
            home = self._adapters[vehicle_id].telemetry().home
            violation = None
            if self.safety is not None and home is not None:
                alt_amsl = amsl_from_relative(alt_rel_m, home.alt_amsl_m)
                violation = self.safety.check_altitude(vehicle_id, alt_amsl)
            if violation is not None:
                outcomes[vehicle_id] = _failure(vehicle_id, "takeoff", violation)
            else:
                allowed.append(vehicle_id)
        outcomes.update(await self._run_many("takeoff", allowed, lambda a: a.takeoff(alt_rel_m)))
        return {vid: outcomes[vid] for vid in ids}

    async def hold(self, vehicles: str | Iterable[str] | None = None) -> dict[str, CommandOutcome]:
        """Hold position; the held position becomes the vehicle's separation claim."""

        async def hold_one(adapter: VehicleAdapter, vehicle_id: str) -> None:
            await adapter.hold()
            position = adapter.telemetry().position
            if position is not None:
                self._targets[vehicle_id] = (position,)
            else:
                self._targets.pop(vehicle_id, None)

        return await self._run_many("hold", self._select(vehicles), hold_one, pass_id=True)

    async def return_to_launch(
        self, vehicles: str | Iterable[str] | None = None
    ) -> dict[str, CommandOutcome]:
        """Return to launch (drops the target claim)."""
        return await self._run_many(
            "return_to_launch",
            self._select(vehicles),
            self._dropping(lambda a: a.return_to_launch()),
            pass_id=True,
        )

    async def set_return_altitude(
        self, alt_rel_m: float | None, vehicles: str | Iterable[str] | None = None
    ) -> dict[str, CommandOutcome]:
        """Set the altitude above home each vehicle returns at (a parameter, no flight);
        ``None`` gives each its own back."""
        return await self._run_many(
            "set_return_altitude",
            self._select(vehicles),
            lambda a: a.set_return_altitude(alt_rel_m),
        )

    async def set_cruise_speed(
        self, speed_m_s: float | None, vehicles: str | Iterable[str] | None = None
    ) -> dict[str, CommandOutcome]:
        """Ask each vehicle for this transit speed, within its limit (``None``: its own
        again); :meth:`performance` then says the speed applied."""

        async def one(adapter: VehicleAdapter) -> None:
            await adapter.set_cruise_speed(speed_m_s)

        return await self._run_many("set_cruise_speed", self._select(vehicles), one)

    async def set_fence(
        self,
        polygon: Sequence[tuple[float, float]] | None,
        ceiling_rel_m: float = 0.0,
        vehicles: str | Iterable[str] | None = None,
    ) -> dict[str, CommandOutcome]:
        """Give each vehicle its own fence (``(lat, lon)`` polygon, ceiling above home);
        ``None`` clears it."""
        return await self._run_many(
            "set_fence",
            self._select(vehicles),
            lambda a: a.set_fence(polygon, ceiling_rel_m),
        )

    async def land(self, vehicles: str | Iterable[str] | None = None) -> dict[str, CommandOutcome]:
        """Land where the vehicle is (drops the target claim)."""
        return await self._run_many(
            "land", self._select(vehicles), self._dropping(lambda a: a.land()), pass_id=True
        )

    def _dropping(
        self, command: Callable[[VehicleAdapter], Awaitable[None]]
    ) -> Callable[[VehicleAdapter, str], Awaitable[None]]:
        async def run(adapter: VehicleAdapter, vehicle_id: str) -> None:
            await command(adapter)
            self._targets.pop(vehicle_id, None)

        return run

    # -- plumbing --------------------------------------------------------------------------

    def _require(self, vehicle_id: str) -> None:
        if vehicle_id not in self._adapters:
            raise UnknownVehicle(vehicle_id, "query")

    def _select(self, vehicles: str | Iterable[str] | None) -> list[str]:
        if vehicles is None:
            return list(self._adapters)
        ids = [vehicles] if isinstance(vehicles, str) else list(vehicles)
        for vehicle_id in ids:
            self._require(vehicle_id)
        return ids

    async def _run_many(
        self,
        command: str,
        vehicle_ids: Iterable[str],
        action: Callable[..., Awaitable[None]],
        *,
        pass_id: bool = False,
        deadline_s: float | None = None,
        check_lost: bool = True,
    ) -> dict[str, CommandOutcome]:
        """Run ``action(adapter[, vehicle_id])`` on each vehicle in parallel; outcomes as values."""
        deadline = deadline_s if deadline_s is not None else self.command_deadline_s

        async def one(vehicle_id: str) -> CommandOutcome:
            adapter = self._adapters[vehicle_id]
            start = time.monotonic()
            if check_lost and self._watchdog.state(vehicle_id) is HealthState.LOST:
                age = adapter.telemetry().heartbeat_age_s
                return _failure(vehicle_id, command, VehicleLost(vehicle_id, command, age))
            try:
                async with asyncio.timeout(deadline):
                    if pass_id:
                        await action(adapter, vehicle_id)
                    else:
                        await action(adapter)
            except TimeoutError:
                error: Exception = CommandTimeout(vehicle_id, command, deadline, 1)
            except FleetError as exc:
                error = exc
            except Exception as exc:  # an adapter bug is still one vehicle's failure
                logger.exception(
                    "%s: %s raised %s", vehicle_id, command, exc, extra={"vehicle_id": vehicle_id}
                )
                error = exc
            else:
                return CommandOutcome(
                    vehicle_id, command, ok=True, seconds=time.monotonic() - start
                )
            logger.warning(
                "%s: %s failed: %s", vehicle_id, command, error, extra={"vehicle_id": vehicle_id}
            )
            return _failure(vehicle_id, command, error, time.monotonic() - start)

        ids = list(vehicle_ids)
        results = await asyncio.gather(*(one(vid) for vid in ids))
        return dict(zip(ids, results, strict=True))


def _failure(
    vehicle_id: str, command: str, error: Exception, seconds: float = 0.0
) -> CommandOutcome:
    return CommandOutcome(
        vehicle_id,
        command,
        ok=False,
        error=str(error),
        error_type=type(error).__name__,
        seconds=seconds,
        other_vehicle=getattr(error, "other", None),
    )


# Failures after which a goto certainly did not take effect (refused, or never sent).
_NOT_EXECUTED = frozenset(
    kind.__name__
    for kind in (CommandError, VehicleLost, ConnectionFailed, UnknownVehicle, ValueError)
)

_PHRASES = {
    "CommandTimeout": "timed out",
    "CommandError": "refused by the vehicle",
    "SafetyViolation": "refused by the safety gate",
    "VehicleLost": "lost",
    "UnknownVehicle": "unknown",
    "ConnectionFailed": "not connected",
}


def summarize(outcomes: Mapping[str, CommandOutcome]) -> str:
    """One line for a batch: ``"4 of 6 accepted, d3 timed out, d5 refused by the safety gate"``."""
    ok = sum(1 for o in outcomes.values() if o.ok)
    parts = [f"{ok} of {len(outcomes)} accepted"]
    for vehicle_id, outcome in outcomes.items():
        if not outcome.ok:
            phrase = _PHRASES.get(outcome.error_type or "", f"failed ({outcome.error_type})")
            parts.append(f"{vehicle_id} {phrase}")
    return ", ".join(parts)
