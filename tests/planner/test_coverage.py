"""Tests for :mod:`planner.coverage` and :mod:`planner.camera`: A(k) against the oracle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.camera import Camera, heading_to_yaw_deg
from planner.coverage import compute_coverage, coverage_matrix
from planner.errors import PlannerInputError
from planner.scene import Building, Scene
from planner.visibility import SightCache
from tests.planner import oracle
from tests.planner.scenes import ALTITUDE, general_case, grid_case

cameras = st.builds(
    Camera,
    fov_deg=st.sampled_from([60.0, 175.0, 200.0, 360.0]),
    range_m=st.floats(40.0, 250.0),
    altitude_m=st.just(ALTITUDE),
    heading_rule=st.sampled_from(["best_wedge", "mean"]),
)


def _total(camera: Camera, vis: np.ndarray, pts: np.ndarray, g: np.ndarray, h: float) -> float:
    return sum(oracle.coverage_value(camera, p, g, h) for p, v in zip(pts, vis, strict=True) if v)


@settings(max_examples=50, deadline=None)
@given(st.one_of(general_case(), grid_case()), cameras)
def test_matrix_matches_oracle(case: tuple[Scene, np.ndarray, np.ndarray], camera: Camera) -> None:
    """A[i, j] = oracle line of sight x FOV x falloff at the returned heading; values in [0, 1]."""
    scene, pts, gds = case
    cov = compute_coverage(scene, pts, gds, camera)
    vis = oracle.visible_matrix(scene, pts, gds, camera.altitude_m)
    assert cov.matrix.shape == (len(pts), len(gds))
    assert cov.headings_rad.shape == (len(gds),)
    assert np.all((cov.matrix >= 0) & (cov.matrix <= 1))
    assert np.all((cov.headings_rad > -math.pi) & (cov.headings_rad <= math.pi))
    want = np.array(
        [
            [
                oracle.coverage_value(camera, p, g, h) if vis[i, j] else 0.0
                for j, (g, h) in enumerate(zip(gds, cov.headings_rad, strict=True))
            ]
            for i, p in enumerate(pts)
        ]
    )
    np.testing.assert_allclose(cov.matrix, want, rtol=0, atol=1e-12)
    dist = np.hypot(*(pts[:, None, :] - gds[None, :, :]).transpose(2, 0, 1))
    np.testing.assert_array_equal(cov.visible, vis & (dist <= camera.reach_m))
    np.testing.assert_array_equal(coverage_matrix(scene, pts, gds, camera), cov.matrix)


@settings(max_examples=40, deadline=None)
@given(general_case(), st.sampled_from([60.0, 120.0, 175.0]))
def test_best_wedge_heading_is_optimal(
    case: tuple[Scene, np.ndarray, np.ndarray], fov: float
) -> None:
    """No heading (dense sweep plus window edges) gives a drone more total coverage."""
    scene, pts, gds = case
    camera = Camera(fov_deg=fov, range_m=200.0, altitude_m=ALTITUDE)
    cov = compute_coverage(scene, pts, gds, camera)
    half = math.radians(fov) / 2
    for j, g in enumerate(gds):
        vis = cov.visible[:, j]
        got = cov.matrix[:, j].sum()
        bearings = np.arctan2(pts[:, 1] - g[1], pts[:, 0] - g[0])
        trials = np.concatenate(
            [np.linspace(-math.pi, math.pi, 181), bearings + half - 1e-7, bearings - half + 1e-7]
        )
        best = max(_total(camera, vis, pts, g, float(h)) for h in trials)
        assert got >= best - 1e-9


def test_mean_rule_points_at_the_mean_of_visible_points() -> None:
    """The 'mean' rule looks at the mean of the visible in-range points."""
    scene = Scene((), (-100, -100, 100, 100))
    pts = np.array([(10.0, 0.0), (0.0, 10.0), (-90.0, -90.0)])  # the last is out of range
    cov = compute_coverage(scene, pts, [(0.0, 0.0)], Camera(range_m=60.0, heading_rule="mean"))
    assert cov.headings_rad[0] == pytest.approx(math.pi / 4)


def test_falloff_is_one_below_and_zero_at_range() -> None:
    """c = 1 - rho^2 / (R^2 - h^2): 1 below the drone, 0 at slant range, 0 beyond."""
    cam = Camera(range_m=50.0, altitude_m=30.0)  # horizontal reach 40 m
    np.testing.assert_allclose(cam.falloff(np.array([0.0, 20.0, 40.0, 60.0])), [1, 0.75, 0, 0])


def test_hidden_and_out_of_view_points_get_zero() -> None:
    """Behind a wall, or outside the FOV, coverage is 0; in view it is the falloff."""
    wall = Building([(10, -5), (12, -5), (12, 5), (10, 5)])
    scene = Scene((wall,), (-100, -100, 100, 100))
    cam = Camera(fov_deg=90.0, range_m=100.0, altitude_m=30.0)
    pts = np.array([(20.0, 0.0), (0.0, 30.0), (0.0, -30.0)])
    a = coverage_matrix(scene, pts, [(0.0, 0.0)], cam)
    assert a[0, 0] == 0.0  # behind the wall
    # the two visible points are 180 degrees apart: one is covered, the other is not
    assert sorted(a[1:, 0] > 0) == [False, True]
    assert a[1:, 0].max() == pytest.approx(cam.falloff(np.array(30.0)))


def test_cache_gives_the_same_matrix_and_checks_its_guards() -> None:
    """With a SightCache the matrix is identical; a cache for other guards is refused."""
    rng = np.random.default_rng(4)
    scene = Scene((Building([(10, -5), (12, -5), (12, 5), (10, 5)], 3.0),), (-60, -60, 60, 60))
    gds = rng.uniform(-60, 60, (80, 2))
    pts = rng.uniform(-60, 60, (12, 2))
    cam = Camera(range_m=80.0)
    cache = SightCache(scene, gds, cam.altitude_m)
    np.testing.assert_array_equal(
        coverage_matrix(scene, pts, gds, cam, cache=cache), coverage_matrix(scene, pts, gds, cam)
    )
    with pytest.raises(PlannerInputError) as err:
        coverage_matrix(scene, pts, gds[:-1], cam, cache=cache)
    assert err.value.field == "cache"
    with pytest.raises(PlannerInputError):
        coverage_matrix(scene, pts, gds, Camera(range_m=80.0, altitude_m=40.0), cache=cache)
    short = SightCache(scene, gds, cam.altitude_m, max_distance_m=cam.reach_m - 1)
    with pytest.raises(PlannerInputError):
        coverage_matrix(scene, pts, gds, cam, cache=short)
    reach = SightCache(scene, gds, cam.altitude_m, max_distance_m=cam.reach_m)
    np.testing.assert_array_equal(
        coverage_matrix(scene, pts, gds, cam, cache=reach), coverage_matrix(scene, pts, gds, cam)
    )


def test_heading_to_yaw() -> None:
    """ENU east is yaw 90, north is 0, west 270."""
    np.testing.assert_allclose(heading_to_yaw_deg([0.0, math.pi / 2, math.pi]), [90, 0, 270])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"fov_deg": 0.0}, "fov_deg"),
        ({"fov_deg": 361.0}, "fov_deg"),
        ({"fov_deg": float("nan")}, "fov_deg"),
        ({"altitude_m": -5.0}, "altitude_m"),
        ({"range_m": 20.0, "altitude_m": 30.0}, "range_m"),
        ({"range_m": float("inf")}, "range_m"),
        ({"heading_rule": "north"}, "heading_rule"),
    ],
)
def test_bad_camera_names_the_field(kwargs: dict[str, object], field: str) -> None:
    """Out-of-range camera parameters raise naming the field."""
    with pytest.raises(PlannerInputError) as err:
        Camera(**kwargs)  # type: ignore[arg-type]
    assert err.value.field == field


def test_point_straight_below_does_not_steer_the_heading() -> None:
    """A point under the drone is always in view; the heading follows the other points."""
    scene = Scene((), (-100, -100, 100, 100))
    cam = Camera(fov_deg=60.0, range_m=100.0)
    cov = compute_coverage(scene, [(0.0, 0.0), (0.0, 10.0)], [(0.0, 0.0)], cam)
    assert cov.headings_rad[0] == pytest.approx(math.pi / 2)
    assert np.all(cov.matrix[:, 0] > 0)
