"""Realized coverage: a hand-computed case, and the plan's own coverage as the oracle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings

from planner.camera import Camera
from planner.coverage import compute_coverage
from planner.errors import PlannerInputError
from planner.realized import realized_coverage, watch_headings
from planner.scene import Building, Scene
from tests.planner.scenes import general_case


def test_two_drones_one_building_by_hand() -> None:
    """A looks east from (0, 0), B looks west from (60, 0), both 30 m up; a 40 m block stands
    between x = 20 and 30. Camera: 90 deg, 50 m slant range, so a 40 m horizontal reach."""
    block = Building(np.array([[20.0, -5.0], [30.0, -5.0], [30.0, 5.0], [20.0, 5.0]]), 40.0)
    scene = Scene((block,), (-100.0, -100.0, 100.0, 100.0))
    camera = Camera(fov_deg=90.0, range_m=50.0, altitude_m=30.0)
    points = np.array([[10.0, 0.0], [35.0, 0.0], [0.0, 20.0], [-10.0, 0.0], [45.0, 20.0]])
    positions = np.array([[0.0, 0.0], [60.0, 0.0]])
    got = realized_coverage(scene, points, positions, [30.0, 30.0], [0.0, math.pi], camera)
    expected = [
        1 - 10**2 / 40**2,  # A sees it 10 m ahead; B is 50 m away, past its reach
        1 - 25**2 / 40**2,  # hidden from A by the block; B sees it 25 m ahead
        0.0,  # 90 deg left of A's heading, outside its 90 deg view; past B's reach
        0.0,  # behind A
        # B: 15 m west, 20 m north: bearing 53 deg off its heading, outside the 45 deg half
        0.0,
    ]
    assert got == pytest.approx(expected, abs=1e-12)
    # B turned to look north-west (135 deg ENU): the last point is 8.1 deg off its heading
    turned = realized_coverage(
        scene, points, positions, [30.0, 30.0], [0.0, 3 * math.pi / 4], camera
    )
    assert turned[4] == pytest.approx(1 - (15**2 + 20**2) / 40**2, abs=1e-12)
    # the point due west is 45 deg off 135: on the edge of the view, inside (as the plan's)
    assert turned[1] == pytest.approx(expected[1], abs=1e-12)
    # higher up the reach shrinks (sqrt(50^2 - 40^2) = 30 m): A's first point falls off faster
    high = realized_coverage(scene, points[:1], positions[:1], [40.0], [0.0], camera)
    assert high[0] == pytest.approx(1 - 10**2 / 30**2, abs=1e-12)
    # on the ground, or above the slant range, a drone sees nothing
    for height in (0.0, -1.0, 50.0, 80.0):
        none = realized_coverage(scene, points, positions[:1], [height], [0.0], camera)
        assert not none.any()


def test_no_drone_no_coverage_and_bad_shapes_are_refused() -> None:
    scene = Scene((), (0.0, 0.0, 10.0, 10.0))
    camera = Camera()
    assert realized_coverage(scene, [[1.0, 1.0]], np.zeros((0, 2)), [], [], camera).tolist() == [
        0.0
    ]
    with pytest.raises(PlannerInputError, match="heights_m"):
        realized_coverage(scene, [[1.0, 1.0]], [[0.0, 0.0]], [30.0, 30.0], [0.0], camera)
    with pytest.raises(PlannerInputError, match="heights_m"):
        realized_coverage(scene, [[1.0, 1.0]], [[0.0, 0.0]], [math.nan], [0.0], camera)


@settings(max_examples=60, deadline=None)
@given(general_case())
def test_guards_on_station_realize_the_plans_coverage(
    case: tuple[Scene, np.ndarray, np.ndarray],
) -> None:
    """Drones exactly on their guards, at the camera altitude, heading as the plan says: the
    realized coverage of each point is its row of the plan's coverage matrix, summed."""
    scene, points, guards = case
    camera = Camera(fov_deg=120.0, range_m=60.0, altitude_m=25.0)
    cov = compute_coverage(scene, points, guards, camera)
    heights = np.full(len(guards), camera.altitude_m)
    got = realized_coverage(scene, points, guards, heights, cov.headings_rad, camera)
    np.testing.assert_allclose(got, cov.matrix.sum(axis=1), atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(general_case())
def test_watch_headings_are_the_plans_headings_on_station(
    case: tuple[Scene, np.ndarray, np.ndarray],
) -> None:
    """At the camera altitude on a guard, where a drone would look is the heading the plan
    gives that guard (one rule for both), and no other of 72 headings covers more in sum
    under the default (best wedge) rule."""
    scene, points, guards = case
    camera = Camera(fov_deg=120.0, range_m=60.0, altitude_m=25.0)
    cov = compute_coverage(scene, points, guards, camera)
    heights = np.full(len(guards), camera.altitude_m)
    got = watch_headings(scene, points, guards, heights, camera)
    blind = np.isnan(got)  # sees no point whatever its heading: the plan's covers none either
    assert not cov.matrix[:, blind].any()
    np.testing.assert_allclose(np.cos(got[~blind]), np.cos(cov.headings_rad[~blind]), atol=1e-9)
    np.testing.assert_allclose(np.sin(got[~blind]), np.sin(cov.headings_rad[~blind]), atol=1e-9)
    if camera.heading_rule == "best_wedge":
        for j in np.flatnonzero(~blind):
            mine = realized_coverage(
                scene, points, guards[j : j + 1], heights[:1], got[j : j + 1], camera
            )
            for h in np.linspace(-math.pi, math.pi, 72, endpoint=False):
                other = realized_coverage(
                    scene, points, guards[j : j + 1], heights[:1], [h], camera
                )
                assert other.sum() <= mine.sum() + 1e-9


def test_watch_headings_by_hand() -> None:
    """The block of the hand case: a drone at (0, 0) with points only north of it looks north;
    one whose points are all behind the block (hidden) or out of reach looks nowhere (NaN); a
    drone higher up sees less far (a point 35 m away is out of its 30 m reach at 40 m)."""
    block = Building(np.array([[20.0, -5.0], [30.0, -5.0], [30.0, 5.0], [20.0, 5.0]]), 40.0)
    scene = Scene((block,), (-100.0, -100.0, 100.0, 100.0))
    camera = Camera(fov_deg=90.0, range_m=50.0, altitude_m=30.0)
    north = np.array([[0.0, 10.0], [3.0, 20.0], [-3.0, 25.0]])
    got = watch_headings(scene, north, [[0.0, 0.0]], [30.0], camera)
    assert abs(got[0] - math.pi / 2) < math.radians(15.0)
    assert realized_coverage(scene, north, [[0.0, 0.0]], [30.0], got, camera).min() > 0
    hidden = np.array([[35.0, 0.0], [36.0, 1.0]])  # behind the block, seen from (0, 0)
    assert np.isnan(watch_headings(scene, hidden, [[0.0, 0.0]], [30.0], camera)).all()
    far = np.array([[0.0, 35.0]])
    assert watch_headings(scene, far, [[0.0, 0.0]], [30.0], camera)[0] == pytest.approx(math.pi / 2)
    assert np.isnan(watch_headings(scene, far, [[0.0, 0.0]], [40.0], camera)).all()
    with pytest.raises(PlannerInputError, match="heights_m"):
        watch_headings(scene, north, [[0.0, 0.0]], [30.0, 30.0], camera)
