"""The interface every vehicle implementation offers (MAVSDK today)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from fleet.types import Autopilot, GotoTarget, ModeSeen, Performance, StatusText, Telemetry


class VehicleAdapter(Protocol):
    """One vehicle. Every command has a deadline and raises a :class:`fleet.errors.FleetError`."""

    @property
    def vehicle_id(self) -> str: ...

    @property
    def autopilot(self) -> Autopilot: ...

    async def connect(self, timeout_s: float) -> None: ...

    async def close(self) -> None: ...

    @property
    def performance(self) -> Performance:
        """How it flies a goto (speeds, accelerations), as known after connect."""
        ...

    def telemetry(self) -> Telemetry:
        """The latest snapshot; never blocks."""
        ...

    def status_texts(self, after: int = 0) -> list[StatusText]:
        """Its STATUSTEXTs with ``seq > after``, oldest first; never blocks."""
        ...

    def modes_seen(self, after: int = 0) -> list[ModeSeen]:
        """The flight modes it showed with ``seq > after``, oldest first, each once per change
        (a mode shown by one HEARTBEAT between two reads of :meth:`telemetry` too)."""
        ...

    async def arm(self) -> None: ...

    async def takeoff(self, alt_rel_m: float) -> None: ...

    async def goto(self, target: GotoTarget) -> None: ...

    async def turn(self, yaw_deg: float) -> None:
        """Face ``yaw_deg`` (compass degrees), flying on to the last goto's target."""
        ...

    async def hold(self) -> None: ...

    async def return_to_launch(self) -> None: ...

    async def set_return_altitude(self, alt_rel_m: float | None) -> None: ...

    async def set_cruise_speed(self, speed_m_s: float | None) -> float: ...

    async def set_fence(
        self, polygon: Sequence[tuple[float, float]] | None, ceiling_rel_m: float = 0.0
    ) -> None: ...

    async def land(self) -> None: ...
