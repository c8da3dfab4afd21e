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
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from fleet.types import StatusText, Telemetry

__all__ = ["REASON_WINDOW_S", "Takeover", "foreign_mode", "reason_of"]

#: STATUSTEXTs this many seconds before a takeover was seen count as its reason.
REASON_WINDOW_S = 5.0


@dataclass(frozen=True)
class Takeover:
    """Who or what took a vehicle: the mode it was put in, the reason, when (monotonic s)."""

    vehicle_id: str
    mode: str
    reason: str
    at_s: float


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
