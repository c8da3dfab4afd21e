"""Noticing that someone else flies a vehicle, and standing back (:class:`TakeoverWatch`).

A pilot at the sticks, a failsafe or another ground station puts a vehicle in a mode the
service's commands do not use (:func:`service.dispatch.takeover.foreign_mode`, the rule). The
dispatcher's watch hands every vehicle's telemetry to :meth:`TakeoverWatch.judge` each poll
(and every pilot command asks :meth:`TakeoverWatch.foreign_mode` before it goes out); a
vehicle taken over has its pilot stopped and is sent nothing more until an operator's
``resume``. Every mode change heard is judged, not only the latest, and a HEARTBEAT heard
before the service's last command was answered that still shows the mode from before it is
not (:class:`service.dispatch.takeover.Sending`). A mode the service's own landing or return
leaves a vehicle in is accepted (:meth:`TakeoverWatch.accept`); a goto that was on its way
when the takeover came and undid it is answered by giving the taken mode back.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import time
from collections.abc import Awaitable, Callable, Coroutine
from typing import Any, Protocol

from fleet.manager import Fleet
from fleet.types import CommandOutcome, ModeSeen, Telemetry
from service.dispatch.config import DispatchConfig
from service.dispatch.takeover import (
    Sending,
    Takeover,
    foreign_mode,
    give_back_command,
    reason_of,
)
from service.events import EventBus, EventKind
from service.metrics import Metrics

__all__ = ["GIVE_BACK_WAIT_S", "OWN_MODES", "TakeoverWatch"]

logger = logging.getLogger(__name__)

#: Modes the service's own landing and return leave a vehicle in (PX4's and ArduCopter's
#: names alike): accepted, not taken for a takeover, until the vehicle is down.
OWN_MODES = frozenset({"land", "rtl"})
#: How long a mode given back waits for the command that undid it to be answered and a
#: HEARTBEAT after that (a 1 Hz HEARTBEAT, a slow ACK).
GIVE_BACK_WAIT_S = 10.0


class SendCommand(Protocol):
    """:meth:`service.dispatch.dispatcher.Dispatcher.command` for a vehicle outside a plan."""

    def __call__(
        self,
        order: None,
        command: str,
        payload: dict[str, Any],
        send: Callable[[Fleet], Awaitable[CommandOutcome | dict[str, CommandOutcome]]],
        *,
        vehicle_id: str,
    ) -> Awaitable[CommandOutcome]: ...


class TakeoverWatch:
    """The vehicles someone else took, and the judging of every mode they show.

    Parameters
    ----------
    fleet
        The fleet (telemetry, the modes and STATUSTEXTs heard).
    config
        The poll interval.
    manual
        The dispatcher's vehicles under manual control (shared: a takeover adds to it).
    release
        Stops a vehicle's pilot and keeps it under manual control.
    command
        Logs, sends and completes one command (the mode given back).
    spawn
        Runs a coroutine in the background.
    metrics, bus
        Where takeovers are counted and published (optional).
    """

    def __init__(
        self,
        fleet: Fleet,
        config: DispatchConfig,
        manual: set[str],
        release: Callable[[str], None],
        command: SendCommand,
        spawn: Callable[[Coroutine[Any, Any, None]], None],
        *,
        metrics: Metrics | None = None,
        bus: EventBus | None = None,
    ) -> None:
        self._fleet = fleet
        self._config = config
        self._manual = manual
        self._release = release
        self._command = command
        self._spawn = spawn
        self._metrics = metrics
        self._bus = bus
        #: vehicles someone else took; each is in ``manual`` too
        self.taken_over: dict[str, Takeover] = {}
        #: called (on the loop) when a vehicle is taken over: the fleet link re-plans
        self.on_takeover: Callable[[Takeover], None] | None = None
        # a mode the service itself left a vehicle in (its landing, its return, a mode an
        # operator resumed it in), per vehicle
        self._accepted: dict[str, str] = {}
        # the service's last command to each vehicle: a HEARTBEAT heard before its answer that
        # still shows the mode from before it is not judged (a take-off from the LAND a landing
        # left showed LAND with the vehicle already in the air: the 3-hour benchmark took a
        # relief for taken over, and it hovered until its battery failsafe)
        self._last_sent: dict[str, Sending] = {}
        #: the last mode change of each vehicle judged (fleet.modes_seen's seq)
        self._mode_seq: dict[str, int] = {}

    def sending(self, vehicle_id: str, command: str) -> Sending:
        """The service sends ``command`` to ``vehicle_id`` now (its ``answered_s`` is the
        caller's to set)."""
        sending = Sending(command, self._fleet.telemetry(vehicle_id)[vehicle_id].flight_mode)
        self._last_sent[vehicle_id] = sending
        return sending

    def accept(self, vehicle_id: str, mode: str) -> None:
        """The service's own command leaves ``vehicle_id`` in ``mode`` (one of
        :data:`OWN_MODES`): not a takeover, from before it is sent (the HEARTBEAT showing it
        can come before the ACK) until the vehicle is down."""
        self._accepted[vehicle_id] = mode

    def unaccept(self, vehicle_id: str, mode: str) -> None:
        """The command that was to leave ``vehicle_id`` in ``mode`` failed."""
        if self._accepted.get(vehicle_id) == mode:
            del self._accepted[vehicle_id]

    def resume(self, vehicle_id: str) -> None:
        """An operator hands ``vehicle_id`` back: no longer taken over, the mode changes of
        the takeover are not judged again, and the mode it is in now is accepted until the
        service's own commands have switched it to one of theirs."""
        self.taken_over.pop(vehicle_id, None)
        self.new_modes(vehicle_id)
        mode = self._fleet.telemetry(vehicle_id)[vehicle_id].flight_mode
        if mode not in self._fleet.client_modes(vehicle_id):
            self._accepted[vehicle_id] = mode

    def foreign_mode(self, vehicle_id: str, telemetry: Telemetry | None = None) -> str | None:
        """The mode someone else put ``vehicle_id`` in (:func:`takeover.foreign_mode`);
        ``None`` from a HEARTBEAT heard before the service's last command was answered that
        still shows the mode from before it (:meth:`takeover.Sending.stale`)."""
        t = telemetry if telemetry is not None else self._fleet.telemetry(vehicle_id)[vehicle_id]
        sending = self._last_sent.get(vehicle_id)
        if sending is not None and sending.stale(t.heard_at_s, t.flight_mode):
            return None
        modes = self._fleet.client_modes(vehicle_id)
        accepted = self._accepted.get(vehicle_id)
        # back under the service's own modes: the accepted one is over -- but the service's own
        # landing or return only once down (a HEARTBEAT from before it still shows GUIDED/Hold)
        own = accepted in OWN_MODES
        over = t.flight_mode in modes and not (own and t.in_air)
        if accepted is not None and (over or (own and not t.in_air)):
            del self._accepted[vehicle_id]
            accepted = None
        return foreign_mode(t, modes, accepted)

    def take_over(
        self, vehicle_id: str, mode: str, *, heard_s: float | None = None
    ) -> Takeover | None:
        """Someone else flies ``vehicle_id`` now: stop its pilot, send it nothing more, say
        so (log, ``takeover`` event, the ``on_takeover`` hook); ``None`` if already known or
        under an operator's manual control. ``heard_s``: when the mode was heard (default:
        the latest HEARTBEAT)."""
        if vehicle_id in self._manual:
            return None
        self._log_evidence(vehicle_id, mode, heard_s)
        now = time.monotonic()
        texts = self._fleet.status_texts(vehicle_id)
        event = Takeover(vehicle_id, mode, reason_of(mode, texts, now), now)
        self.taken_over[vehicle_id] = event
        self._release(vehicle_id)
        sending = self._last_sent.get(vehicle_id)
        if heard_s is None:
            heard_s = self._fleet.telemetry(vehicle_id)[vehicle_id].heard_at_s
        if sending is not None and sending.may_have_undone(heard_s):
            self._spawn(self._give_back(event, sending))
        logger.warning(
            "%s taken over: %s; the service sends it nothing until resumed",
            vehicle_id,
            event.reason,
            extra={"vehicle_id": vehicle_id},
        )
        if self._metrics is not None:
            self._metrics.inc("paradeguard_takeovers_total", mode=mode)
        if self._bus is not None:
            self._bus.publish(
                EventKind.TAKEOVER,
                {"mode": mode, "reason": event.reason},
                vehicle=vehicle_id,
            )
        if self.on_takeover is not None:
            self.on_takeover(event)
        return event

    async def _give_back(self, taken: Takeover, sending: Sending) -> None:
        """``sending`` was on its way when ``taken`` was seen: once it is answered and a later
        HEARTBEAT is in, a vehicle it switched back to the client's mode is put back in the
        taken mode (:func:`takeover.give_back_command`) -- the failsafe's RTL wins over a goto
        that crossed it. Nothing when the vehicle was resumed meanwhile, or is down."""
        vid = taken.vehicle_id
        end = time.monotonic() + GIVE_BACK_WAIT_S
        while True:
            t = self._fleet.telemetry(vid)[vid]
            if sending.answered_s is not None and t.heard_at_s > sending.answered_s:
                break
            if time.monotonic() > end:
                return  # no HEARTBEAT since: nothing to tell the mode from
            await asyncio.sleep(self._config.poll_s)
        if self.taken_over.get(vid) is not taken or not t.in_air:
            return
        if t.flight_mode not in self._fleet.client_modes(vid):
            return  # the taken mode (or another one not the service's) stands
        command = give_back_command(taken.mode)
        reason = (
            f"give back {taken.mode}: the {sending.command} on its way when {vid} was taken "
            f"over switched it to {t.flight_mode}"
        )
        logger.warning("%s: %s", vid, reason, extra={"vehicle_id": vid})
        sends: dict[str, Callable[[Fleet], Awaitable[dict[str, CommandOutcome]]]] = {
            "return_to_launch": lambda f: f.return_to_launch(vid),
            "land": lambda f: f.land(vid),
            "hold": lambda f: f.hold(vid),
        }
        await self._command(None, command, {"reason": reason}, sends[command], vehicle_id=vid)

    def judge(self, vehicle_id: str, t: Telemetry) -> None:
        """One watch pass over one vehicle (its latest telemetry ``t``): take it over if a
        mode someone else chose shows (nothing for a vehicle under manual control, whose mode
        changes are passed over)."""
        changes = self.new_modes(vehicle_id)
        if vehicle_id in self._manual:
            return
        # every mode shown since the last pass, then the latest: a failsafe's RTL that a
        # goto on its way undid within 6 ms showed in one HEARTBEAT, which the latest
        # mode read every 50 ms missed 3 times in 4 (ArduCopter SITL), and it flew on
        for change in changes:
            now = time.monotonic()
            heard = dataclasses.replace(
                t,
                flight_mode=change.mode,
                armed=t.armed if change.armed is None else change.armed,
                heartbeat_age_s=max(now - change.at_s, 0.0),
                sampled_at_s=now,
            )
            mode = self.foreign_mode(vehicle_id, heard)
            if mode is not None:
                self.take_over(vehicle_id, mode, heard_s=change.at_s)
                return
        mode = self.foreign_mode(vehicle_id, t)
        if mode is not None:
            self.take_over(vehicle_id, mode)

    def _log_evidence(self, vehicle_id: str, mode: str, heard_s: float | None) -> None:
        """Say what a takeover was judged from: the mode and when it was heard, the latest
        telemetry, the last mode changes and the service's last command: a false takeover
        (the 3-hour benchmark's take-offs from LAND, a HEARTBEAT's time misread) is told from
        a real one by this line alone."""
        now = time.monotonic()
        t = self._fleet.telemetry(vehicle_id)[vehicle_id]
        sending = self._last_sent.get(vehicle_id)
        sent = "none"
        if sending is not None:
            answered = sending.answered_s
            age = "on its way" if answered is None else f"answered {now - answered:.3f} s ago"
            sent = f"{sending.command} (sent in {sending.mode}, {age})"
        heard = "latest" if heard_s is None else f"{now - heard_s:.3f} s ago"
        changes = self._fleet.modes_seen(vehicle_id)[-6:]
        logger.warning(
            "%s: takeover judged from %s heard %s; now %s armed=%s in_air=%s heartbeat "
            "%.3f s ago; modes %s; last command %s",
            vehicle_id,
            mode,
            heard,
            t.flight_mode,
            t.armed,
            t.in_air,
            t.heartbeat_age_s,
            [(m.mode, round(now - m.at_s, 3), m.armed) for m in changes],
            sent,
            extra={"vehicle_id": vehicle_id},
        )

    def new_modes(self, vehicle_id: str) -> list[ModeSeen]:
        """The mode changes ``vehicle_id`` showed since the last pass, oldest first (none on
        the first pass: what it showed before the service watched, the latest mode tells)."""
        seen = self._fleet.modes_seen(vehicle_id, self._mode_seq.get(vehicle_id, 0))
        first = vehicle_id not in self._mode_seq
        self._mode_seq[vehicle_id] = seen[-1].seq if seen else self._mode_seq.get(vehicle_id, 0)
        return [] if first else seen
