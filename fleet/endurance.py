"""Endurance arithmetic, pure: drain rates per flight phase, the reserve a vehicle needs to fly
home and land, and an estimate of time remaining from the observed consumption.

Percent means state of charge, 0..100, as ``BATTERY_STATUS.battery_remaining`` reports it.
Rates are %/s on whatever clock the caller's telemetry uses (wall seconds; for a simulator run
``X`` times faster than life its batteries also drain ``X`` times faster, so percentages, which
are what a reserve is made of, come out the same at any speed-up).

The service calls :func:`hover_drain_pct_s` (fleet-file ``endurance_min``, before any flight),
:func:`reserve_needed_percent` (the fly-home-and-land reserve) and reads
``Telemetry.battery_time_remaining_s`` (the autopilot's, else :class:`ConsumptionEstimator`'s).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass

__all__ = [
    "DEFAULT_ENDURANCE_MIN",
    "ConsumptionEstimator",
    "DrainRates",
    "hover_drain_pct_s",
    "reserve_needed_percent",
]

#: Minutes of hover on a full battery when neither the fleet file nor the vehicle says.
DEFAULT_ENDURANCE_MIN = 25.0


@dataclass(frozen=True)
class DrainRates:
    """Consumption per flight phase as multiples of hover (hover = 1).

    Why these numbers: an ArduPilot developer's survey of copters
    (discuss.ardupilot.org/t/32200, 3DR Solo: hover 20 A, climb +20 %, descent -10 %, level
    cruise -20 %) and wind-tunnel runs (Sage, Int. J. Micro Air Vehicles 2020, doi
    10.1177/1756829320923565: power dips below hover at moderate airspeed from translational
    lift, then rises above it) agree on climb and descent; forward flight depends on speed and
    airframe, so it is taken as 10 % above hover: a reserve must not be planned on the dip.
    Armed on the ground the motors idle (a tenth of hover); disarmed they draw nothing (the
    autopilot's own draw is left out).
    """

    forward: float = 1.1
    climb: float = 1.2
    descent: float = 0.9
    idle: float = 0.1

    def __post_init__(self) -> None:
        for name in ("forward", "climb", "descent", "idle"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite multiple of hover >= 0, got {value}")


def hover_drain_pct_s(endurance_min: float) -> float:
    """%/s hovering, for a battery that hovers ``endurance_min`` minutes from full to empty."""
    if not (math.isfinite(endurance_min) and endurance_min > 0.0):
        raise ValueError(f"endurance_min must be > 0, got {endurance_min}")
    return 100.0 / (endurance_min * 60.0)


def reserve_needed_percent(
    distance_home_m: float,
    cruise_m_s: float,
    *,
    altitude_m: float,
    descent_m_s: float,
    hover_drain_pct_s: float,
    min_percent: float,
    climb_m: float = 0.0,
    climb_m_s: float = 1.0,
    rates: DrainRates = DrainRates(),
) -> float:
    """Battery percent a vehicle needs now to return and land with ``min_percent`` left.

    The flight home as an RTL flies it: climb ``climb_m`` (to the autopilot's return altitude,
    e.g. PX4 ``RTL_RETURN_ALT`` 60 m, ArduCopter ``RTL_ALT`` 15 m, minus the current height;
    0 if already above) at ``climb_m_s``, cruise ``distance_home_m`` at ``cruise_m_s``, descend
    ``altitude_m + climb_m`` at ``descent_m_s``; each leg's time times its phase's drain.
    Speeds and the drain rate on one clock (both scaled alike in a sped-up simulation).
    """
    numbers = {
        "distance_home_m": distance_home_m,
        "altitude_m": altitude_m,
        "climb_m": climb_m,
        "min_percent": min_percent,
    }
    for name, value in numbers.items():
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"{name} must be finite and >= 0, got {value}")
    for name, value in (
        ("cruise_m_s", cruise_m_s),
        ("descent_m_s", descent_m_s),
        ("climb_m_s", climb_m_s),
        ("hover_drain_pct_s", hover_drain_pct_s),
    ):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} must be > 0, got {value}")
    if min_percent > 100.0:
        raise ValueError(f"min_percent must be <= 100, got {min_percent}")
    seconds_at = (
        climb_m / climb_m_s * rates.climb
        + distance_home_m / cruise_m_s * rates.forward
        + (altitude_m + climb_m) / descent_m_s * rates.descent
    )
    return min_percent + seconds_at * hover_drain_pct_s


class ConsumptionEstimator:
    """Drain rate and time remaining from observed percentages (for autopilots that do not
    report ``time_remaining``, like ArduPilot with an analog power monitor).

    The rate is the least-squares slope of percent over time across the last ``window_s``
    seconds of samples. A rise of more than ``jump_percent`` is a fresh battery (a swap): the
    samples before it are dropped. No estimate until the samples span ``min_span_s`` and the
    percent has fallen (a flat or rising window says nothing about consumption).

    Thread-safe: the MAVSDK adapter adds samples on its callback thread while the service reads
    the estimate on the event loop (seen on ArduCopter SITL: "deque mutated during iteration").
    """

    def __init__(
        self, window_s: float = 120.0, min_span_s: float = 20.0, jump_percent: float = 2.0
    ) -> None:
        if not (math.isfinite(window_s) and window_s > 0.0):
            raise ValueError(f"window_s must be > 0, got {window_s}")
        if not (math.isfinite(min_span_s) and 0.0 < min_span_s <= window_s):
            raise ValueError(f"min_span_s must be in (0, window_s], got {min_span_s}")
        if not (math.isfinite(jump_percent) and jump_percent > 0.0):
            raise ValueError(f"jump_percent must be > 0, got {jump_percent}")
        self.window_s = window_s
        self.min_span_s = min_span_s
        self.jump_percent = jump_percent
        self._samples: deque[tuple[float, float]] = deque()
        self._lock = threading.Lock()

    def reset(self) -> None:
        with self._lock:
            self._samples.clear()

    def add(self, t_s: float, percent: float) -> None:
        """One observation; times must not go backwards (an older sample is ignored)."""
        if not (math.isfinite(t_s) and math.isfinite(percent)):
            return
        with self._lock:
            self._add(t_s, percent)

    def _add(self, t_s: float, percent: float) -> None:
        if self._samples:
            last_t, last_p = self._samples[-1]
            if t_s < last_t:
                return
            if percent > last_p + self.jump_percent:
                self._samples.clear()
        self._samples.append((t_s, percent))
        while self._samples and self._samples[0][0] < t_s - self.window_s:
            self._samples.popleft()

    def drain_pct_s(self) -> float | None:
        """The consumption in %/s (> 0), or ``None`` when the samples cannot tell."""
        with self._lock:
            samples = list(self._samples)
        if len(samples) < 2:
            return None
        t0 = samples[0][0]
        if samples[-1][0] - t0 < self.min_span_s:
            return None
        n = len(samples)
        mean_t = sum(t - t0 for t, _ in samples) / n
        mean_p = sum(p for _, p in samples) / n
        sxx = sum((t - t0 - mean_t) ** 2 for t, _ in samples)
        sxy = sum((t - t0 - mean_t) * (p - mean_p) for t, p in samples)
        if sxx <= 0.0:
            return None
        slope = sxy / sxx
        return -slope if slope < 0.0 else None

    def time_remaining_s(self, percent: float, floor_percent: float = 0.0) -> float | None:
        """Seconds from ``percent`` down to ``floor_percent`` at the observed drain."""
        drain = self.drain_pct_s()
        if drain is None or not math.isfinite(percent):
            return None
        return max(0.0, percent - floor_percent) / drain
