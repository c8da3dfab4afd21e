"""A vehicle's usable battery time, from its telemetry and its fleet-file entry (pure).

*Usable* means down to the **landing reserve**, the percent it must still hold on touching
down (:mod:`planner.relief` takes the flight home and the landing off itself). In order of
trust:

1. the autopilot's own ``time_remaining`` (PX4 with ``BAT1_CAPACITY`` set, smart batteries):
   seconds to empty at the current draw, scaled to the reserve,
   ``remaining x (percent - reserve) / percent``;
2. the adapter's estimate from the observed fall of the percentage
   (:class:`fleet.endurance.ConsumptionEstimator`, ArduPilot with an analog monitor), scaled
   alike;
3. the percentage alone, ``(percent - reserve) / 100 x endurance``: a full battery hovers
   ``endurance_min`` minutes (the fleet file's; else the service's ``relief_endurance_min``).

No percentage at all: unknown (``None``). The reserve is the fleet file's
``reserve_percent``, else the service's ``relief_reserve_percent`` (20 % by default: a relief
is planned to land its tired vehicle before PX4's 15 % low-battery warning, with a few
percent for the error of a percentage-based estimate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from fleet.types import Autopilot, Telemetry, VehicleSpec

__all__ = ["BatteryModel", "Remaining", "RemainingSource", "battery_model", "usable_remaining"]

RemainingSource = Literal["autopilot", "estimate", "percent", "unknown"]


@dataclass(frozen=True)
class BatteryModel:
    """One vehicle's battery as the relief view counts it.

    Parameters
    ----------
    endurance_min
        Minutes of hover from full to empty, ``> 0``.
    reserve_percent
        Percent left on landing, in ``[0, 100)``.
    """

    endurance_min: float
    reserve_percent: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.endurance_min) and self.endurance_min > 0):
            raise ValueError(f"endurance_min must be finite and > 0, got {self.endurance_min}")
        if not (math.isfinite(self.reserve_percent) and 0 <= self.reserve_percent < 100):
            raise ValueError(f"reserve_percent must be in [0, 100), got {self.reserve_percent}")

    @property
    def fresh_s(self) -> float:
        """A full battery's usable seconds (take-off to the reserve, at hover)."""
        return self.endurance_min * 60.0 * (1.0 - self.reserve_percent / 100.0)


#: ArduCopter's low-battery failsafe trips at ``BATT_LOW_VOLT`` 10.5 V, about 24.5 % charge on
#: the 3S resting curve of ArduPilot's SITL (fleet/sim/battery.py): a default reserve of 20 %
#: would land every ArduCopter in its failsafe (seen in the 3-hour endurance benchmark).
ARDUPILOT_RESERVE_PERCENT = 30.0


def battery_model(
    spec: VehicleSpec | None, *, endurance_min: float, reserve_percent: float
) -> BatteryModel:
    """The fleet file's figures for the vehicle, the given defaults where it has none; an
    ArduPilot vehicle's default reserve is at least :data:`ARDUPILOT_RESERVE_PERCENT`."""
    endurance = endurance_min if spec is None or spec.endurance_min is None else spec.endurance_min
    if spec is not None and spec.reserve_percent is not None:
        reserve = spec.reserve_percent
    else:
        reserve = default_reserve_percent(None if spec is None else spec.autopilot, reserve_percent)
    return BatteryModel(endurance, reserve)


def default_reserve_percent(autopilot: Autopilot | None, reserve_percent: float) -> float:
    """The landing reserve of a vehicle whose fleet file gives none: ``reserve_percent``, at
    least :data:`ARDUPILOT_RESERVE_PERCENT` for an ArduPilot vehicle."""
    if autopilot is Autopilot.ARDUPILOT:
        return max(reserve_percent, ARDUPILOT_RESERVE_PERCENT)
    return reserve_percent


@dataclass(frozen=True)
class Remaining:
    """Usable seconds left now (``None``: unknown) and where the figure came from."""

    seconds: float | None
    source: RemainingSource


def usable_remaining(telemetry: Telemetry, model: BatteryModel) -> Remaining:
    """The vehicle's usable time to its landing reserve now (module docstring); ``0`` at or
    below the reserve, never more than a fresh battery's."""
    percent = telemetry.battery_percent
    if percent is None or not math.isfinite(percent):
        return Remaining(None, "unknown")
    percent = min(max(percent, 0.0), 100.0)
    above = max(percent - model.reserve_percent, 0.0)
    to_empty = telemetry.battery_time_remaining_s
    if to_empty is not None and math.isfinite(to_empty) and to_empty > 0 and percent > 0:
        source: RemainingSource = (
            "estimate" if telemetry.battery_time_remaining_estimated else "autopilot"
        )
        seconds = to_empty * above / percent
    else:
        source = "percent"
        seconds = above / 100.0 * model.endurance_min * 60.0
    # a draw measured on the ground (idling, armed) would promise hours: no battery holds
    # more than a full one at hover
    return Remaining(min(seconds, model.fresh_s), source)
