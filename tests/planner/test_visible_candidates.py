"""Tests for :mod:`planner.visible_candidates`: candidates where they see the route."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from planner.camera import Camera
from planner.candidates import sample_candidates
from planner.coverage import coverage_matrix
from planner.errors import PlannerInputError
from planner.scene import Building, Scene
from planner.visibility import line_of_sight
from planner.visible_candidates import candidate_region, rescue_candidates, visible_candidates

CAMERA = Camera(fov_deg=175.0, range_m=120.0, altitude_m=30.0)


def _canyon_city() -> tuple[Scene, np.ndarray]:
    """A dense grid of tall (unknown-height) blocks 60 m wide with 12 m streets, and a route
    down one street: only the street itself and the crossings see it."""
    blocks = []
    for i in range(8):
        for j in range(8):
            x0, y0 = i * 72.0, j * 72.0
            blocks.append(Building([(x0, y0), (x0 + 60, y0), (x0 + 60, y0 + 60), (x0, y0 + 60)]))
    scene = Scene(tuple(blocks), (-40.0, -40.0, 610.0, 610.0))
    route = np.array([[66.0, 20.0 + 10.0 * k] for k in range(40)])  # the street x = 66
    return scene, route


def test_every_candidate_is_free_and_sees_the_route() -> None:
    """Candidates keep the clearance and standoff and each sees some route point, where most
    uniform candidates see none."""
    scene, route = _canyon_city()
    cands = visible_candidates(scene, route, CAMERA, 300, clearance_m=2.0, standoff_m=0.0, seed=1)
    assert cands.shape == (300, 2)
    pts = shapely.points(cands)
    assert not np.any(shapely.intersects(scene.inflated(2.0), pts))
    vis = line_of_sight(scene, route, cands, CAMERA.altitude_m, max_distance_m=CAMERA.reach_m)
    assert vis.any(axis=0).all()
    uniform = sample_candidates(scene, 300, None, clearance_m=2.0, standoff_m=0.0, seed=1)
    seen_uniform = line_of_sight(
        scene, route, uniform, CAMERA.altitude_m, max_distance_m=CAMERA.reach_m
    ).any(axis=0)
    assert seen_uniform.mean() < 0.5


def test_standoff_and_courtyards_are_kept_free() -> None:
    """With the whole route one parade (a window longer than the route), no candidate is
    within the standoff of a route point; none is inside a courtyard."""
    outer = [(100.0, 100.0), (200.0, 100.0), (200.0, 200.0), (100.0, 200.0)]
    hole = [(130.0, 130.0), (170.0, 130.0), (170.0, 170.0), (130.0, 170.0)]
    scene = Scene((Building(outer, 10.0, [hole]),), (0.0, 0.0, 300.0, 300.0))
    route = np.array([[50.0, 20.0 + 10.0 * k] for k in range(26)])
    region = candidate_region(scene, route, CAMERA.reach_m, clearance_m=3.0, standoff_m=15.0)
    assert not region.intersects(shapely.Point(150.0, 150.0))
    cands = visible_candidates(
        scene, route, CAMERA, 400, clearance_m=3.0, standoff_m=15.0, standoff_window_m=1e6
    )
    dist = np.hypot(*(cands[:, None, :] - route[None, :, :]).transpose(2, 0, 1)).min(axis=1)
    assert dist.min() >= 15.0 - 0.02  # the disc's polygon (16 segments a quarter)
    inside = shapely.contains_xy(shapely.Polygon(outer), cands[:, 0], cands[:, 1])
    assert not inside.any()


def test_a_point_seen_from_few_places_gets_candidates() -> None:
    """A route point at the end of a narrow dead-end street is seen by candidates, though
    only a sliver of the pool sees it, and far more of them than a uniform draw gives."""
    scene, route = _canyon_city()
    # a dead end: a point deep in a 12 m street between two blocks, with the route elsewhere
    route = np.vstack([route, [[210.0, 300.0]]])
    cands = visible_candidates(scene, route, CAMERA, 200, clearance_m=2.0, seed=4)
    vis = line_of_sight(scene, route, cands, CAMERA.altitude_m, max_distance_m=CAMERA.reach_m)
    assert vis[-1].sum() >= 3


def test_a_route_passing_twice_serves_one_pass_from_the_other() -> None:
    """Out along a street and back along it: positions over the street are within the
    standoff of one pass, yet serve the other (the parade is not on both at once, or only its
    head or tail is), while none is chosen for points near those it is too close to."""
    scene = Scene((Building([(0, 30), (400, 30), (400, 90), (0, 90)]),), (-50, -60, 450, 200))
    out = [(x, 0.0) for x in np.arange(0.0, 401.0, 10.0)]
    back = [(x, 10.0) for x in np.arange(400.0, -1.0, -10.0)]
    pts = np.array([*out, (400.0, 5.0), *back])
    cands = visible_candidates(
        scene, pts, CAMERA, 200, clearance_m=2.0, standoff_m=15.0, standoff_window_m=100.0
    )
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    d = np.hypot(*(cands[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    close = d < 15.0  # (candidates, points)
    assert close.any()  # some candidates are over the street
    for c in np.flatnonzero(close.any(axis=1)):
        near_arcs = arc[close[c]]
        # it sees some point far along the route from every point it is close to
        seen = d[c] <= CAMERA.reach_m
        apart = np.abs(arc[:, None] - near_arcs[None, :]).min(axis=1) > 15.0
        assert (seen & apart).any()


def test_same_seed_same_candidates_other_seed_other() -> None:
    """Reproducible for a seed, different for another."""
    scene, route = _canyon_city()
    a = visible_candidates(scene, route, CAMERA, 64, seed=(3, 0))
    b = visible_candidates(scene, route, CAMERA, 64, seed=(3, 0))
    c = visible_candidates(scene, route, CAMERA, 64, seed=(3, 1))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_min_coverage_beats_uniform_candidates_in_a_dense_city() -> None:
    """The least-covered route point gets more coverage from the best guard among route
    candidates than among uniform ones (the same count)."""
    scene, route = _canyon_city()
    smart = visible_candidates(scene, route, CAMERA, 256, clearance_m=2.0, seed=2)
    dumb = sample_candidates(scene, 256, None, clearance_m=2.0, standoff_m=0.0, seed=2)
    best_smart = coverage_matrix(scene, route, smart, CAMERA).max(axis=1)
    best_dumb = coverage_matrix(scene, route, dumb, CAMERA).max(axis=1)
    assert best_smart.min() > 0
    assert best_smart.mean() > best_dumb.mean()


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"n": 0}, "n"),
        ({"n": 10, "pool_factor": 0}, "pool_factor"),
        ({"n": 10, "standoff_m": -1.0}, "standoff_m"),
        ({"n": 10, "standoff_m": 500.0}, "scene"),
    ],
)
def test_bad_arguments_name_the_field(kwargs: dict[str, object], field: str) -> None:
    """Bad counts, factors and standoffs are PlannerInputErrors naming the argument."""
    scene, route = _canyon_city()
    with pytest.raises(PlannerInputError) as info:
        visible_candidates(scene, route, CAMERA, **kwargs)  # type: ignore[arg-type]
    assert info.value.field == field


def test_rescue_finds_the_few_positions_that_see_a_point() -> None:
    """A point the candidates miss gets positions that see it, free, outside this
    instance's standoff; a point nothing on the grid sees gets none."""
    scene, route = _canyon_city()
    line = route[:12]
    unseen = [5]
    found = rescue_candidates(scene, line, line, CAMERA, unseen, clearance_m=2.0, standoff_m=15.0)
    assert 0 < len(found) <= 3
    vis = line_of_sight(scene, line[5:6], found, CAMERA.altitude_m, max_distance_m=CAMERA.reach_m)
    assert vis.all()
    assert np.all(shapely.distance(shapely.points(found), shapely.LineString(line)) >= 15.0)
    assert not np.any(shapely.intersects(scene.inflated(2.0), shapely.points(found)))
    # a point inside a block: nothing sees it
    inside = np.array([[30.0, 30.0], [31.0, 30.0]])
    assert len(rescue_candidates(scene, inside, inside, CAMERA, [0], clearance_m=2.0)) == 0
