"""The relief view's API shapes: ``GET /v1/missions/{id}/reliefs`` and the ``relief`` event."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict, Field

from planner.relief import VehicleState
from service.endurance_view import RemainingSource


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True)


class ReliefVehiclePublic(_Frozen):
    """One of the mission's vehicles as the relief schedule sees it."""

    vehicle: str
    state: VehicleState = Field(
        description="on_station, flying_out (to its guard), standby (airborne spare), ready"
        " (spare on the ground), returning, swapping (landed with a low battery) or"
        " unavailable (lost, under manual control, battery or position unknown)"
    )
    guard: int | None = Field(default=None, description="its guard in the latest plan")
    battery_percent: float | None = None
    remaining_s: float | None = Field(
        default=None, description="usable seconds to its landing reserve now (null: unknown)"
    )
    remaining_source: RemainingSource = Field(
        description="autopilot (its time_remaining), estimate (observed drain), percent"
        " (percent x endurance) or unknown"
    )
    reserve_percent: float = Field(description="the landing reserve it is counted with")
    endurance_s: float = Field(description="a fresh battery's usable seconds")
    reserve_at: datetime | None = Field(
        default=None, description="when it reaches its landing reserve if it stays airborne"
    )
    leave_by: datetime | None = Field(
        default=None,
        description="on station: the latest it may leave its guard and land above its reserve",
    )
    note: str | None = Field(default=None, description="why it is in this state, if not plain")


class ReliefOrderPublic(_Frozen):
    """Send ``vehicle`` to ``guard`` to relieve ``relieves``."""

    guard: int
    vehicle: str
    relieves: str | None = Field(description="the tired vehicle; null: the guard is empty")
    launch_at: datetime = Field(description="take-off (or leaving standby)")
    arrival_at: datetime = Field(description="on station")
    leave_by: datetime = Field(description="the latest the relieved vehicle may leave")
    reserve_at: datetime | None = Field(
        description="when the relieved vehicle lands at its reserve if it leaves at leave_by"
    )
    margin_s: float = Field(description="leave_by - overlap - arrival; below 0: a gap")
    from_standby: bool
    late: bool = Field(description="arrives after it was needed (a gap, or less margin)")


class ReliefGapPublic(_Frozen):
    """A guard held by nobody."""

    guard: int
    start: datetime
    end: datetime
    duration_s: float


class ReliefTimesPublic(_Frozen):
    """The durations the schedule was made with, seconds."""

    takeoff_s: float
    landing_s: float
    swap_s: float
    overlap_s: float
    margin_s: float


class ReliefPublic(_Frozen):
    """A mission's relief schedule, computed from its vehicles' telemetry."""

    mission: int
    seq: int = Field(description="the plan whose guards are kept")
    revision: int
    at: datetime = Field(description="when it was computed")
    until: datetime = Field(description="its horizon")
    guards: int = Field(description="S: the latest plan's guards")
    robots: int = Field(description="the guards the mission asks for")
    guards_kept: int = Field(description="guards the fleet can hold to the horizon")
    kept: list[int] = Field(description="which guards those are")
    short: bool = Field(description="fewer than S guards held at some time before the horizon")
    short_from: datetime | None = Field(default=None, description="from when")
    message: str | None = Field(default=None, description="the warning, when short")
    vehicles: list[ReliefVehiclePublic]
    orders: list[ReliefOrderPublic] = Field(description="the next reliefs, by launch time")
    orders_total: int = Field(description="reliefs to the horizon (orders may show fewer)")
    gaps: list[ReliefGapPublic]
    times: ReliefTimesPublic
    flown: bool = Field(
        default=False,
        description="the service flies these reliefs (the mission has auto_dispatch and the"
        " service relief_fly); false: a schedule for the operator to fly",
    )
    error: str | None = Field(
        default=None, description="why no schedule could be computed (then no orders)"
    )


class ReliefAnswer(_Frozen):
    """``GET /v1/missions/{id}/reliefs``."""

    mission: int
    relief: ReliefPublic | None = Field(
        description="null before the first schedule (no plan yet, or no fleet)"
    )
