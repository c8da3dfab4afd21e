"""Value types shared by the adapters, the health watchdog, the safety gate and the callers.

Altitude frames are part of every name: ``alt_amsl_m`` is metres above mean sea level,
``alt_rel_m`` is metres above the vehicle's home. :func:`fleet.altitude.amsl_from_relative`
and its inverse are the only conversions.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import StrEnum


class Autopilot(StrEnum):
    """Autopilot flavour, detected from the HEARTBEAT's ``autopilot`` field."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"
    UNKNOWN = "unknown"


class HealthState(StrEnum):
    """Liveness of one vehicle as judged by the watchdog."""

    CONNECTED = "connected"
    DEGRADED = "degraded"
    LOST = "lost"


class GpsFix(StrEnum):
    NONE = "none"
    FIX_2D = "2d"
    FIX_3D = "3d"
    DGPS = "dgps"
    RTK = "rtk"


@dataclass(frozen=True)
class GeoPosition:
    """A WGS84 position; altitude above mean sea level."""

    lat: float
    lon: float
    alt_amsl_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat) and -90.0 <= self.lat <= 90.0):
            raise ValueError(f"lat must be in [-90, 90], got {self.lat}")
        if not (math.isfinite(self.lon) and -180.0 <= self.lon <= 180.0):
            raise ValueError(f"lon must be in [-180, 180], got {self.lon}")
        if not math.isfinite(self.alt_amsl_m):
            raise ValueError(f"alt_amsl_m must be finite, got {self.alt_amsl_m}")


@dataclass(frozen=True)
class GotoTarget:
    """Where one vehicle is sent: a position (AMSL) and the yaw its camera should face.

    ``yaw_deg`` is a compass heading: 0 = north, 90 = east, clockwise.
    """

    position: GeoPosition
    yaw_deg: float

    def __post_init__(self) -> None:
        if not math.isfinite(self.yaw_deg):
            raise ValueError(f"yaw_deg must be finite, got {self.yaw_deg}")


@dataclass(frozen=True)
class Performance:
    """How a vehicle flies a goto: the speeds and accelerations its autopilot uses.

    Read from the vehicle's parameters at connect (PX4 ``MPC_XY_CRUISE`` ..., ArduCopter
    ``WPNAV_SPEED`` ...), else its autopilot's defaults (:data:`fleet.autopilots.PX4` ...).
    ``source`` says which: ``"parameters"``, ``"defaults"`` or ``"mixed"`` (some read).
    """

    cruise_m_s: float
    climb_m_s: float
    descent_m_s: float
    accel_m_s2: float
    accel_z_m_s2: float
    takeoff_m_s: float
    source: str = "defaults"

    def __post_init__(self) -> None:
        for name in (
            "cruise_m_s",
            "climb_m_s",
            "descent_m_s",
            "accel_m_s2",
            "accel_z_m_s2",
            "takeoff_m_s",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and value > 0 and not math.isnan(value)):
                raise ValueError(f"{name} must be > 0, got {value}")


@dataclass(frozen=True)
class ModeSeen:
    """A flight mode a vehicle showed (a HEARTBEAT or CURRENT_MODE unlike the one before):
    ``seq`` counts them per vehicle from 1, ``at_s`` is when it was first heard (monotonic),
    ``armed`` the HEARTBEAT's armed flag (None: not in that message)."""

    seq: int
    at_s: float
    mode: str
    armed: bool | None


@dataclass(frozen=True)
class StatusText:
    """One STATUSTEXT of a vehicle: ``seq`` counts them per vehicle from 1."""

    seq: int
    at_s: float
    severity: int
    text: str


@dataclass(frozen=True)
class VehicleSpec:
    """One entry of a fleet file: how to reach a vehicle."""

    vehicle_id: str
    url: str
    autopilot: Autopilot = Autopilot.UNKNOWN
    sysid: int | None = None
    home: GeoPosition | None = None
    #: minutes of hover on a full battery, for planning before any flight (None: unknown)
    endurance_min: float | None = None
    #: battery percent it must still have when back on the ground (None: the service's default)
    reserve_percent: float | None = None


@dataclass(frozen=True)
class Telemetry:
    """Latest known state of one vehicle; ``None`` where nothing has been received yet."""

    vehicle_id: str
    position: GeoPosition | None = None
    alt_rel_m: float | None = None
    heading_deg: float | None = None
    velocity_ned_m_s: tuple[float, float, float] | None = None
    armed: bool = False
    in_air: bool = False
    flight_mode: str = "unknown"
    battery_percent: float | None = None
    gps_fix: GpsFix = GpsFix.NONE
    home: GeoPosition | None = None
    heartbeat_age_s: float = math.inf
    health: HealthState = HealthState.LOST
    #: seconds of flight left at the current consumption: the autopilot's own figure
    #: (BATTERY_STATUS.time_remaining) where it sends one, else (``_estimated``) the observed
    #: rate of the percentage while armed (fleet.endurance.ConsumptionEstimator); None: unknown
    battery_time_remaining_s: float | None = None
    battery_time_remaining_estimated: bool = False
    #: when the snapshot was taken (monotonic s): ``heartbeat_age_s`` is as of then
    sampled_at_s: float = field(default_factory=time.monotonic, compare=False)

    @property
    def heard_at_s(self) -> float:
        """When (monotonic s) the HEARTBEAT behind this snapshot's mode was heard: its age
        counts from the snapshot, not from whenever it is read (the 3-hour benchmark's false
        takeovers to LAND: a snapshot taken a few ms before a take-off's answer was read
        after it, and its HEARTBEAT, from before the answer, seemed to come after)."""
        return self.sampled_at_s - self.heartbeat_age_s


@dataclass(frozen=True)
class HealthEvent:
    """A change of a vehicle's health state, as the watchdog saw it."""

    vehicle_id: str
    previous: HealthState
    current: HealthState
    reason: str
    at_s: float


@dataclass(frozen=True)
class CommandOutcome:
    """Result of one command to one vehicle, failures included as values (batch commands)."""

    vehicle_id: str
    command: str
    ok: bool
    error: str | None = None
    error_type: str | None = None
    seconds: float = 0.0
    #: a goto the safety gate refused for separation: the vehicle it would come too close to
    other_vehicle: str | None = None
