"""One error root for the fleet package; every subclass carries structured fields."""

from __future__ import annotations


class FleetError(Exception):
    """Root of every error raised by :mod:`fleet`."""


class ConnectionFailed(FleetError):
    """A vehicle could not be connected (bad URL, nothing answering, wrong system id)."""

    def __init__(self, vehicle_id: str, url: str, reason: str) -> None:
        super().__init__(f"{vehicle_id}: cannot connect to {url}: {reason}")
        self.vehicle_id = vehicle_id
        self.url = url
        self.reason = reason


class DuplicateSystemId(FleetError):
    """Two vehicles of one fleet announce the same MAVLink system id (MAVSDK would merge them)."""

    def __init__(self, sysid: int, vehicle_ids: tuple[str, ...]) -> None:
        super().__init__(f"system id {sysid} is used by several vehicles: {', '.join(vehicle_ids)}")
        self.sysid = sysid
        self.vehicle_ids = vehicle_ids


class CommandError(FleetError):
    """The vehicle answered a command with a refusal (a MAVLink or MAVSDK result code)."""

    def __init__(self, vehicle_id: str, command: str, result: str, detail: str = "") -> None:
        text = f"{vehicle_id}: {command} refused: {result}"
        super().__init__(f"{text} ({detail})" if detail else text)
        self.vehicle_id = vehicle_id
        self.command = command
        self.result = result
        self.detail = detail


class CommandTimeout(FleetError):
    """A command got no conclusive answer within its deadline (retries included)."""

    def __init__(self, vehicle_id: str, command: str, deadline_s: float, attempts: int) -> None:
        super().__init__(
            f"{vehicle_id}: {command} timed out after {deadline_s:.1f} s ({attempts} attempts)"
        )
        self.vehicle_id = vehicle_id
        self.command = command
        self.deadline_s = deadline_s
        self.attempts = attempts


class VehicleLost(FleetError):
    """A command was asked of a vehicle whose heartbeats stopped."""

    def __init__(self, vehicle_id: str, command: str, heartbeat_age_s: float) -> None:
        super().__init__(
            f"{vehicle_id}: {command} not sent: vehicle lost "
            f"(last heartbeat {heartbeat_age_s:.1f} s ago)"
        )
        self.vehicle_id = vehicle_id
        self.command = command
        self.heartbeat_age_s = heartbeat_age_s


class SafetyViolation(FleetError):
    """The safety gate refused a goto; ``rule`` names the limit, ``reason`` says by how much,
    ``other`` the vehicle a separation refusal keeps it from (``None`` for other rules)."""

    def __init__(
        self, vehicle_id: str, rule: str, reason: str, *, other: str | None = None
    ) -> None:
        super().__init__(f"{vehicle_id}: goto refused by safety gate ({rule}): {reason}")
        self.vehicle_id = vehicle_id
        self.rule = rule
        self.reason = reason
        self.other = other


class FleetFileError(FleetError):
    """A fleet file is malformed; ``where`` is the line or key, ``reason`` what is wrong."""

    def __init__(self, path: str, where: str, reason: str) -> None:
        super().__init__(f"{path}: {where}: {reason}")
        self.path = path
        self.where = where
        self.reason = reason


class UnknownVehicle(FleetError):
    """A command named a vehicle id that is not part of the fleet."""

    def __init__(self, vehicle_id: str, command: str) -> None:
        super().__init__(f"{vehicle_id}: {command} not sent: no such vehicle in the fleet")
        self.vehicle_id = vehicle_id
        self.command = command
