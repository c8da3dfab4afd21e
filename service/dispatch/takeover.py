"""The pilot and the autopilot win: telling that someone else took a vehicle.

A flying vehicle whose flight mode is none of those the service's own commands leave it in
(:attr:`fleet.autopilots.Flavour.client_modes`: PX4 Hold and Takeoff, ArduCopter GUIDED and
BRAKE) is flown by someone else: a pilot's mode switch or sticks (PX4 leaves an auto mode for
Position when the sticks move), another ground station, or the autopilot's own failsafe
(battery, geofence, link loss, EKF: RTL or LAND). From then on the service sends it nothing
(the dispatcher refuses every pilot command and treats it as under manual control) until an
operator's ``resume``; the reason is the vehicle's own STATUSTEXTs around the change.

A mode the vehicle is in when an operator resumes it is accepted until it first shows a client
mode (the service's next goto switches it back), so ``resume`` from LOITER works.

A failsafe (or a pilot) can also strike while one of the service's commands is on its way: the
goto's DO_REPOSITION then switches the vehicle back to Hold / GUIDED (both autopilots leave any
mode for it) and the failsafe's RTL is undone. The mode seen in a HEARTBEAT heard before that
command was answered is judged all the same when it changed since the command went out
(:meth:`Sending.stale`), and the mode the command undid is given back
(:func:`give_back_command`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from fleet.types import StatusText, Telemetry

__all__ = [
    "REASON_WINDOW_S",
    "UNDOES_MODE",
    "Sending",
    "Takeover",
    "foreign_mode",
    "give_back_command",
    "reason_of",
]

#: STATUSTEXTs this many seconds before a takeover was seen count as its reason.
REASON_WINDOW_S = 5.0


@dataclass(frozen=True)
class Takeover:
    """Who or what took a vehicle: the mode it was put in, the reason, when (monotonic s)."""

    vehicle_id: str
    mode: str
    reason: str
    at_s: float


#: The service's commands that switch a flying vehicle's mode to one of the client's: one on its
#: way when someone else switched the mode may have switched it back (a turn on PX4 is the
#: goto again, MAVSDK's DO_SET_MODE included).
UNDOES_MODE = frozenset({"goto", "takeoff", "hold", "turn"})


@dataclass
class Sending:
    """The service's last command to a vehicle: what, the vehicle's mode when it went out, and
    when it was answered (monotonic s; ``None`` while on its way)."""

    command: str
    mode: str
    answered_s: float | None = None

    def before_answer(self, heard_s: float) -> bool:
        """Whether a HEARTBEAT heard at ``heard_s`` came before this command was answered."""
        return self.answered_s is None or heard_s <= self.answered_s

    def stale(self, heard_s: float, mode: str) -> bool:
        """A HEARTBEAT from before the answer that still shows the mode from before the
        command: it says nothing about the command's effect (a PX4 taking off from the LAND a
        landing left is in the air while it still shows LAND)."""
        return self.before_answer(heard_s) and mode == self.mode

    def may_have_undone(self, heard_s: float) -> bool:
        """Whether this command may have switched the vehicle out of a mode someone else set,
        seen in a HEARTBEAT heard at ``heard_s``: a mode-switching command not yet answered
        then (the autopilot runs a command before it answers)."""
        return self.command in UNDOES_MODE and self.before_answer(heard_s)


def give_back_command(mode: str) -> Literal["return_to_launch", "land", "hold"]:
    """The command that puts a vehicle back in ``mode``, someone else's, after the service's
    own command undid it: a return or a landing as such (a failsafe's, most likely); any other
    mode (a pilot's Position or LOITER, which MAVSDK's Action cannot set) a hold, which stops
    the vehicle where it is for the pilot to take."""
    if mode in ("rtl", "smart_rtl"):
        return "return_to_launch"
    if mode == "land":
        return "land"
    return "hold"


def foreign_mode(
    telemetry: Telemetry, client_modes: frozenset[str], accepted: str | None = None
) -> str | None:
    """The mode someone else put a flying vehicle in, or ``None``.

    ``None`` too when the vehicle is on the ground or disarmed (ArduCopter sits in STABILIZE
    until the service's takeoff switches it to GUIDED), when its mode is not known yet, when
    the flavour's mode names are unknown (``client_modes`` empty), or when the mode is the
    one an operator resumed it in (``accepted``).
    """
    mode = telemetry.flight_mode
    if not (telemetry.armed and telemetry.in_air) or not client_modes or mode == "unknown":
        return None
    if mode in client_modes or mode == accepted:
        return None
    return mode


def reason_of(mode: str, texts: Iterable[StatusText], now_s: float) -> str:
    """A line saying why: the vehicle's recent STATUSTEXTs, or that none came with it."""
    recent = [t.text for t in texts if t.at_s >= now_s - REASON_WINDOW_S]
    if recent:
        return f"mode {mode}: " + "; ".join(recent[-3:])
    return f"mode {mode} (a pilot, another ground station or a failsafe; no STATUSTEXT)"
