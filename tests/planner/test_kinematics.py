"""Flight times from cruise speed and acceleration (planner.kinematics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.kinematics import motion_time_s, travel_time_s


def simulate(distance: float, speed: float, accel: float, dt: float = 1e-3) -> float:
    """An explicit integration of accelerate / cruise / brake, the oracle."""
    x = v = t = 0.0
    while x < distance - 1e-9:
        brake = math.sqrt(2.0 * accel * max(distance - x, 0.0))
        target = min(speed, brake)
        v = min(target, v + accel * dt) if target >= v else max(target, v - accel * dt)
        if v <= 1e-9 and distance - x < 1e-6:
            break
        x += v * dt
        t += dt
    return t


@pytest.mark.parametrize(
    ("distance", "speed", "accel"), [(200.0, 5.0, 3.0), (1000.0, 10.0, 2.5), (10.0, 10.0, 2.5)]
)
def test_matches_an_integrated_trapezoid(distance: float, speed: float, accel: float) -> None:
    """Long legs: d/v + v/a; short ones (no cruise): 2 sqrt(d/a); both match integration."""
    assert float(travel_time_s(distance, speed, accel)) == pytest.approx(
        simulate(distance, speed, accel), rel=0.02
    )


def test_limits_and_broadcasting() -> None:
    """No acceleration limit is d/v; zero distance takes no time; arrays broadcast."""
    assert float(travel_time_s(100.0, 5.0, math.inf)) == pytest.approx(20.0)
    assert float(travel_time_s(0.0, 5.0, 3.0)) == 0.0
    out = travel_time_s(np.array([[0.0, 100.0], [50.0, 400.0]]), np.array([[5.0], [10.0]]), 2.5)
    assert out.shape == (2, 2)
    assert out[1, 1] == pytest.approx(400.0 / 10.0 + 10.0 / 2.5)
    assert float(travel_time_s(math.inf, 5.0, 3.0)) == math.inf


@pytest.mark.parametrize(
    ("distance", "speed", "accel", "field"),
    [(-1.0, 5.0, 3.0, "distance_m"), (1.0, 0.0, 3.0, "speed_m_s"), (1.0, 5.0, 0.0, "accel_m_s2")],
)
def test_bad_input_names_the_argument(
    distance: float, speed: float, accel: float, field: str
) -> None:
    """Negative distances and non-positive speeds or accelerations are refused."""
    with pytest.raises(ValueError, match=field):
        travel_time_s(distance, speed, accel)


def test_a_move_takes_as_long_as_its_slower_axis() -> None:
    """A descent of 30 m at 1.5 m/s outlasts 20 m across at 10 m/s."""
    kw = {"cruise_m_s": 10.0, "accel_m_s2": 2.5, "climb_m_s": 3.0, "descent_m_s": 1.5}
    t = motion_time_s(20.0, -30.0, accel_z_m_s2=1.0, **kw)
    assert t == pytest.approx(30.0 / 1.5 + 1.5 / 1.0)
    assert motion_time_s(500.0, 10.0, accel_z_m_s2=1.0, **kw) == pytest.approx(50.0 + 4.0)
