"""The planning-ahead loop benchmark (:mod:`benchmarks.ahead_loop`): its drones' motion and a
short parade through the service's own planning."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.ahead_loop import LoopOptions, Motion, run_loop


def test_a_drone_moves_along_its_path_at_an_even_pace() -> None:
    path = np.array([[0.0, 0.0], [30.0, 0.0], [30.0, 10.0]])  # 40 m in two legs
    m = Motion(10.0, 30.0, path)
    where, moving = m.at(5.0)  # before it leaves: where it was, its guard changed
    assert moving and where == pytest.approx(path[0])
    where, moving = m.at(20.0)  # half the time: 20 m along
    assert moving and where == pytest.approx([20.0, 0.0])
    where, moving = m.at(25.0)  # 30 m: the corner
    assert moving and where == pytest.approx([30.0, 0.0])
    where, moving = m.at(27.5)
    assert where == pytest.approx([30.0, 5.0])
    where, moving = m.at(30.0)
    assert not moving and where == pytest.approx(path[-1])
    rest = Motion.resting(np.array([3.0, 4.0]))
    assert not rest.at(0.0)[1]
    assert rest.at(99.0)[0] == pytest.approx([3.0, 4.0])


def test_two_parade_minutes_plan_ahead_and_bracket_the_realized_coverage() -> None:
    row = run_loop("report", 6, LoopOptions(minutes=2.0))
    # every update planned (at 0, 30, 60, 90 and 120 s) and re-plans between them
    assert row["plans_route"] == 1 + 5  # the untimed warm-up and the timed updates
    assert row["plans_predicted"] >= 4
    assert row["moves"] > 0 and row["flown_km"] > 0
    # a drone in transit counted blind can only lower a point's coverage
    assert 0.0 <= row["ratio_blind"] <= row["ratio_seeing"] <= 1.0
    assert row["unseen_pct_blind"] >= row["unseen_pct_seeing"]
    assert 0.0 < row["moving_pct"] < 100.0


def test_a_camera_watching_in_transit_changes_only_the_moments_a_drone_flies() -> None:
    """The transit yaw is the loop's camera only: the same plans, moves and blind bracket;
    the seeing bracket the same wherever no drone flies and different somewhere one does."""
    guard = run_loop("report", 6, LoopOptions(minutes=1.5))
    watch = run_loop("report", 6, LoopOptions(minutes=1.5, transit_yaw="watch"))
    assert watch["transit_yaw"] == "watch" and guard["transit_yaw"] == "guard"
    for key in ("plans_route", "plans_predicted", "moves", "flown_km", "ratio_blind"):
        assert watch[key] == guard[key], key
    g, w = guard["series"], watch["series"]
    assert g["moving"] == w["moving"] and g["blind"] == w["blind"]
    moving = np.array(g["moving"]) > 0
    assert moving.any() and not moving.all()
    seeing_g, seeing_w = np.array(g["seeing"]), np.array(w["seeing"])
    np.testing.assert_array_equal(seeing_w[~moving], seeing_g[~moving])
    assert np.any(seeing_w[moving] != seeing_g[moving])
    with pytest.raises(ValueError, match="transit_yaw"):
        LoopOptions(transit_yaw="gimbal")
