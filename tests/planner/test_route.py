"""Tests for :mod:`planner.route`: arc-length discretization and route validation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point

from planner.errors import PlannerInputError
from planner.route import RouteGrid, discretize_route, route_length, validate_route
from planner.scene import Building, Scene

coordinate = st.floats(-500, 500).map(lambda v: round(v, 3))
vertex = st.tuples(coordinate, coordinate)


@settings(max_examples=80, deadline=None)
@given(st.lists(vertex, min_size=2, max_size=8), st.floats(0.5, 50))
def test_points_keep_corners_and_spacing(route: list[tuple[float, float]], spacing: float) -> None:
    """Every corner is a point, in order; gaps are <= spacing; all points lie on the route."""
    arr = np.asarray(route)
    keep = np.ones(len(arr), dtype=bool)
    keep[1:] = np.any(arr[1:] != arr[:-1], axis=1)
    arr = arr[keep]
    if len(arr) < 2:
        with pytest.raises(PlannerInputError):
            discretize_route(route, spacing)
        return
    pts = discretize_route(route, spacing)
    gaps = np.hypot(*np.diff(pts, axis=0).T)
    assert gaps.max() <= spacing * (1 + 1e-9)
    # corners appear, in order
    pos = 0
    for corner in arr:
        hits = np.flatnonzero(np.all(pts[pos:] == corner, axis=1))
        assert len(hits) > 0
        pos += int(hits[0])
    line = LineString(arr)
    assert max(line.distance(Point(p)) for p in pts) < 1e-6
    # arc length is preserved (points in route order along each segment)
    assert gaps.sum() == pytest.approx(route_length(arr), rel=1e-9, abs=1e-9)


def test_point_count_per_segment() -> None:
    """A 25 m segment at 10 m gives 3 equal parts; a 30 m segment exactly 3."""
    pts = discretize_route([(0, 0), (25, 0), (25, 30)], 10.0)
    assert len(pts) == 1 + 3 + 3
    np.testing.assert_allclose(pts[:4, 0], [0, 25 / 3, 50 / 3, 25])


def test_default_spacing_is_ten_metres() -> None:
    """The default spacing is 10 m."""
    assert len(discretize_route([(0, 0), (100, 0)])) == 11


def test_route_touching_a_wall_is_allowed() -> None:
    """Running along a wall or touching a corner does not count as through the building."""
    scene = Scene((Building([(0, 0), (10, 0), (10, 10), (0, 10)]),), (-50, -50, 50, 50))
    pts = discretize_route([(-5, 0), (20, 0), (20, 20), (10, 10)], scene=scene)
    assert len(pts) > 2


@pytest.mark.parametrize(
    ("route", "field"),
    [
        ([], "route"),
        ([(1.0, 2.0)], "route"),
        ([(1.0, 2.0), (1.0, 2.0), (1.0, 2.0)], "route"),
        ([(0.0, 0.0), (np.nan, 1.0)], "route"),
        ([(0.0, 0.0, 0.0), (1.0, 1.0, 1.0)], "route"),
        ([(-20.0, 5.0), (20.0, 5.0)], "route"),  # through the building
        ([(5.0, 5.0), (6.0, 6.0)], "route"),  # inside the building
    ],
)
def test_bad_route_names_the_field(route: list[tuple[float, ...]], field: str) -> None:
    """Empty, single-point, NaN, 3D and through-a-building routes raise naming the route."""
    scene = Scene((Building([(0, 0), (10, 0), (10, 10), (0, 10)]),), (-50, -50, 50, 50))
    with pytest.raises(PlannerInputError) as err:
        discretize_route(route, scene=scene)
    assert err.value.field == field


@pytest.mark.parametrize("spacing", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_spacing_names_the_field(spacing: float) -> None:
    """A non-positive or non-finite spacing raises naming spacing_m."""
    with pytest.raises(PlannerInputError) as err:
        discretize_route([(0, 0), (1, 0)], spacing)
    assert err.value.field == "spacing_m"


def test_validate_route_drops_consecutive_duplicates() -> None:
    """Repeated vertices are removed; the rest is kept in order."""
    out = validate_route([(0, 0), (0, 0), (5, 0), (5, 0), (5, 5)])
    np.testing.assert_array_equal(out, [(0, 0), (5, 0), (5, 5)])


ROUTE = np.array([(0.0, 0.0), (100.0, 0.0), (100.0, 55.0), (30.0, 55.0)])


@settings(max_examples=60, deadline=None)
@given(st.floats(0, 224), st.floats(0.5, 225))
def test_stretch_is_the_instance_on_the_route_grid(start: float, length: float) -> None:
    """Ends at the right arc lengths, inner points from the route's grid, gaps <= spacing."""
    grid = RouteGrid(ROUTE, 10.0)
    end = min(start + length, grid.length_m)
    if end <= start:
        return
    pts = grid.stretch(start, end)
    line = LineString(ROUTE)
    np.testing.assert_allclose(pts[0], line.interpolate(start).coords[0], atol=1e-9)
    np.testing.assert_allclose(pts[-1], line.interpolate(end).coords[0], atol=1e-9)
    assert max(line.distance(Point(p)) for p in pts) < 1e-9
    gaps = np.hypot(*np.diff(pts, axis=0).T)
    assert gaps.max() <= 10.0 + 1e-3  # a grid point within 1 mm of an end merges into it
    assert gaps.sum() == pytest.approx(end - start, abs=1e-6)
    for p in pts[1:-1]:
        assert np.any(np.all(grid.points == p, axis=1))
    for corner in ROUTE[1:-1]:
        if start + 1e-3 < line.project(Point(corner)) < end - 1e-3:
            assert np.any(np.all(pts == corner, axis=1))


def test_consecutive_stretches_share_their_inner_points() -> None:
    """A parade moving 7.3 m per step reuses all but a few points between steps."""
    grid = RouteGrid(ROUTE, 10.0)
    a = grid.stretch(12.1, 80.4)
    b = grid.stretch(19.4, 87.7)
    shared = {tuple(p) for p in a} & {tuple(p) for p in b}
    assert len(b) - len(shared) <= 3


@pytest.mark.parametrize(
    ("start", "end", "field"),
    [
        (10.0, 10.0, "end_m"),
        (-5.0, 10.0, "start_m"),
        (0.0, 1e4, "end_m"),
        (float("nan"), 3.0, "start_m"),
    ],
)
def test_bad_stretch_names_the_field(start: float, end: float, field: str) -> None:
    """Empty, reversed, non-finite or out-of-route stretches raise naming the field."""
    with pytest.raises(PlannerInputError) as err:
        RouteGrid(ROUTE).stretch(start, end)
    assert err.value.field == field
