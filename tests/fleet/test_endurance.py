"""fleet.endurance: the reserve to fly home and land, and the consumption estimate, against
hand-computed cases."""

from __future__ import annotations

import pytest

from fleet.endurance import (
    ConsumptionEstimator,
    DrainRates,
    hover_drain_pct_s,
    reserve_needed_percent,
)


def test_hover_drain_of_a_25_minute_battery() -> None:
    assert hover_drain_pct_s(25.0) == pytest.approx(100.0 / 1500.0)
    with pytest.raises(ValueError, match="endurance_min"):
        hover_drain_pct_s(0.0)


def test_reserve_is_the_flight_home_at_each_phase_rate_plus_the_minimum() -> None:
    """1500 m at 10 m/s (150 s x 1.1) and 30 m down at 2 m/s (15 s x 0.9) = 178.5 hover-s;
    at 1/15 %/s that is 11.9 %, + 10 % minimum; a 30 m climb at 3 m/s first adds 10 s x 1.2
    and 15 s more of descent."""
    hover = hover_drain_pct_s(25.0)
    common = {"altitude_m": 30.0, "descent_m_s": 2.0, "hover_drain_pct_s": hover}
    assert reserve_needed_percent(1500.0, 10.0, min_percent=10.0, **common) == pytest.approx(
        10.0 + 178.5 / 15.0
    )
    with_climb = reserve_needed_percent(
        1500.0, 10.0, min_percent=10.0, climb_m=30.0, climb_m_s=3.0, **common
    )
    assert with_climb == pytest.approx(10.0 + 204.0 / 15.0)
    flat = reserve_needed_percent(
        1500.0, 10.0, min_percent=0.0, rates=DrainRates(forward=1.0, descent=1.0), **common
    )
    assert flat == pytest.approx(165.0 / 15.0)


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"distance_home_m": -1.0}, "distance_home_m"),
        ({"cruise_m_s": 0.0}, "cruise_m_s"),
        ({"min_percent": 120.0}, "min_percent"),
        ({"hover_drain_pct_s": float("nan")}, "hover_drain_pct_s"),
    ],
)
def test_reserve_rejects_impossible_numbers(kwargs: dict[str, float], word: str) -> None:
    args = {
        "distance_home_m": 100.0,
        "cruise_m_s": 5.0,
        "altitude_m": 20.0,
        "descent_m_s": 1.0,
        "hover_drain_pct_s": 0.1,
        "min_percent": 5.0,
    } | kwargs
    distance, cruise = args.pop("distance_home_m"), args.pop("cruise_m_s")
    with pytest.raises(ValueError, match=word):
        reserve_needed_percent(distance, cruise, **args)


def test_estimator_least_squares_slope_of_whole_percent_steps() -> None:
    """80, 80, 79, 79, 78 % at 0..40 s: slope -50/1000 = -0.05 %/s; from 78 % that is 1560 s."""
    est = ConsumptionEstimator(window_s=120.0, min_span_s=20.0)
    for t, p in ((0, 80), (10, 80), (20, 79), (30, 79), (40, 78)):
        est.add(float(t), float(p))
    assert est.drain_pct_s() == pytest.approx(0.05)
    assert est.time_remaining_s(78.0) == pytest.approx(1560.0)
    assert est.time_remaining_s(78.0, floor_percent=18.0) == pytest.approx(1200.0)


def test_estimator_needs_a_span_a_fall_and_forgets_old_samples() -> None:
    est = ConsumptionEstimator(window_s=60.0, min_span_s=20.0)
    est.add(0.0, 90.0)
    est.add(10.0, 89.0)
    assert est.drain_pct_s() is None  # 10 s span < 20 s
    for t in range(20, 70, 10):
        est.add(float(t), 90.0)  # flat: no consumption to measure
    assert est.drain_pct_s() is None
    for t in range(70, 140, 10):
        est.add(float(t), 90.0 - 0.1 * (t - 60))
    assert est.drain_pct_s() == pytest.approx(0.1)  # the flat part fell out of the window


def test_estimator_drops_the_old_battery_after_a_swap() -> None:
    """A jump up is a fresh battery: the slope starts over from it."""
    est = ConsumptionEstimator(window_s=300.0, min_span_s=20.0)
    for t in range(0, 100, 10):
        est.add(float(t), 30.0 - 0.2 * t)
    assert est.drain_pct_s() == pytest.approx(0.2)
    est.add(100.0, 100.0)
    assert est.drain_pct_s() is None
    for t in range(110, 140, 10):
        est.add(float(t), 100.0 - 0.05 * (t - 100))
    assert est.drain_pct_s() == pytest.approx(0.05)


def test_the_estimate_can_be_read_while_samples_arrive_on_another_thread() -> None:
    """The MAVSDK callback thread adds samples while the event loop reads the drain (ArduCopter
    SITL: 'deque mutated during iteration' in a GET /v1/fleet). Reads during 0.3 s of writes
    never raise and see a falling battery."""
    import threading
    import time

    est = ConsumptionEstimator(window_s=5.0, min_span_s=0.01)
    stop = threading.Event()

    def write() -> None:
        t, p = 0.0, 100.0
        while not stop.is_set():
            t += 0.001
            p -= 0.0001
            est.add(t, p)

    writer = threading.Thread(target=write)
    writer.start()
    errors: list[BaseException] = []
    seen: list[float] = []
    end = time.monotonic() + 0.3
    try:
        while time.monotonic() < end:
            try:
                drain = est.drain_pct_s()
            except RuntimeError as exc:  # the old generator over the deque
                errors.append(exc)
                break
            if drain is not None:
                seen.append(drain)
    finally:
        stop.set()
        writer.join()
    assert not errors
    assert seen and all(d == pytest.approx(0.1, rel=0.05) for d in seen)
