r"""How long a multicopter takes to fly a distance: cruise speed and acceleration.

A position controller (PX4's trajectory generator, ArduCopter's waypoint navigator) flies a
straight leg from rest to rest with a trapezoidal speed profile: it accelerates at :math:`a`
up to the cruise speed :math:`v`, cruises, and brakes at :math:`a` to stop on the target. Over
a distance :math:`d`

.. math::

    t(d) = \begin{cases} d / v + v / a & d \ge v^2 / a \\ 2 \sqrt{d / a} & d < v^2 / a
    \end{cases}

(a triangle profile when the leg is too short to reach :math:`v`). Jerk limits add a fraction
of a second per leg, which the callers' margins absorb. ``a = inf`` is the ideal ``d / v``.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = ["motion_time_s", "travel_time_s"]


def travel_time_s(
    distance_m: npt.ArrayLike, speed_m_s: npt.ArrayLike, accel_m_s2: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Rest-to-rest time over ``distance_m`` (module docstring); arrays broadcast.

    Raises
    ------
    ValueError
        A negative or non-finite distance, or a speed or acceleration that is not > 0.
    """
    d = np.asarray(distance_m, dtype=np.float64)
    v = np.asarray(speed_m_s, dtype=np.float64)
    a = np.asarray(accel_m_s2, dtype=np.float64)
    if np.any(~np.isfinite(d) & ~np.isposinf(d)) or np.any(d < 0):
        raise ValueError("distance_m must be >= 0")
    if np.any(~(v > 0)) or np.any(~np.isfinite(v)):
        raise ValueError("speed_m_s must be finite and > 0")
    if np.any(~(a > 0)):
        raise ValueError("accel_m_s2 must be > 0")
    with np.errstate(divide="ignore", invalid="ignore"):
        ramp = np.where(np.isinf(a), 0.0, v * v / a)  # distance to reach v and stop again
        cruise = d / v + np.where(np.isinf(a), 0.0, v / a)
        short = 2.0 * np.sqrt(d / a)
    return np.asarray(np.where(d >= ramp, cruise, short), dtype=np.float64)


def motion_time_s(
    horizontal_m: float,
    vertical_m: float,
    *,
    cruise_m_s: float,
    accel_m_s2: float,
    climb_m_s: float,
    descent_m_s: float,
    accel_z_m_s2: float,
) -> float:
    """Time of one straight 3-D move: both axes at once, so the slower one counts.

    ``vertical_m`` > 0 climbs (at ``climb_m_s``), < 0 descends (at ``descent_m_s``).
    """
    h = float(travel_time_s(abs(horizontal_m), cruise_m_s, accel_m_s2))
    rate = climb_m_s if vertical_m > 0 else descent_m_s
    z = float(travel_time_s(abs(vertical_m), rate, accel_z_m_s2))
    return max(h, z) if math.isfinite(h + z) else math.inf
