"""Tests for :mod:`planner.visibility`: the vectorized line of sight against the shapely oracle."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import sightlines
from planner.errors import PlannerInputError
from planner.scenarios import report_city
from planner.scene import Building, Scene
from planner.timeline import ParadeTimeline, TimelineOptions, scene_from_scenario
from planner.visibility import SightCache, line_of_sight
from tests.planner import oracle
from tests.planner.scenes import ALTITUDE, general_case, grid_case

WALL = Building([(10, -5), (12, -5), (12, 5), (10, 5)])


def _scene(*buildings: Building) -> Scene:
    return Scene(tuple(buildings), (-50.0, -50.0, 50.0, 50.0))


@settings(max_examples=60, deadline=None)
@given(general_case())
def test_matches_oracle_in_general_position(case: tuple[Scene, np.ndarray, np.ndarray]) -> None:
    """Rotated rectangles, star polygons and heights: exact agreement with shapely."""
    scene, pts, gds = case
    got = line_of_sight(scene, pts, gds, ALTITUDE)
    want = oracle.visible_matrix(scene, pts, gds, ALTITUDE)
    assert got.shape == (len(pts), len(gds))
    np.testing.assert_array_equal(got, want)


@settings(max_examples=60, deadline=None)
@given(grid_case())
def test_matches_oracle_on_degenerate_grid(case: tuple[Scene, np.ndarray, np.ndarray]) -> None:
    """Integer grids (grazing corners, walls, vertices on sight lines): exact agreement."""
    scene, pts, gds = case
    got = line_of_sight(scene, pts, gds, ALTITUDE)
    want = oracle.visible_matrix(scene, pts, gds, ALTITUDE)
    np.testing.assert_array_equal(got, want)


@settings(max_examples=40, deadline=None)
@given(st.one_of(general_case(), grid_case()), st.floats(0.0, 300.0))
def test_max_distance_only_drops_far_pairs(
    case: tuple[Scene, np.ndarray, np.ndarray], max_distance: float
) -> None:
    """With max_distance_m: the oracle's answer within the distance, not visible beyond."""
    scene, pts, gds = case
    got = line_of_sight(scene, pts, gds, ALTITUDE, max_distance_m=max_distance)
    dist = np.hypot(*(pts[:, None, :] - gds[None, :, :]).transpose(2, 0, 1))
    want = oracle.visible_matrix(scene, pts, gds, ALTITUDE) & (dist <= max_distance)
    np.testing.assert_array_equal(got, want)


@settings(max_examples=60, deadline=None)
@given(
    st.one_of(general_case(), grid_case()),
    st.sampled_from([None, 20.0, 300.0]),
    st.booleans(),
)
def test_without_the_edge_filters_the_answer_is_the_same(
    case: tuple[Scene, np.ndarray, np.ndarray], max_distance: float | None, brute: bool
) -> None:
    """Every edge tested for every guard (no angular filter) or the filtered triples: the
    oracle's answer either way."""
    scene, pts, gds = case
    with pytest.MonkeyPatch.context() as mp:
        if brute:
            mp.setattr("planner.sightlines.NEAR", 1e9)
        got = line_of_sight(scene, pts, gds, ALTITUDE, max_distance_m=max_distance)
    want = oracle.visible_matrix(scene, pts, gds, ALTITUDE)
    if max_distance is not None:
        want &= np.hypot(*(pts[:, None, :] - gds[None, :, :]).transpose(2, 0, 1)) <= max_distance
    np.testing.assert_array_equal(got, want)


def test_walls_across_every_direction_from_the_point() -> None:
    """Walls seen across the -x axis (the angle wraps at pi), all round the point, and one
    passing a hair from it: each guard direction finds its wall."""
    walls = (
        Building(_square(-12, -6, -10, 6), height_m=20.0),  # west: spans the +-pi direction
        Building(_square(10, -1, 12, 1), height_m=20.0),  # east, narrow
        Building([(-3, 8), (3, 8), (0, 10)], height_m=20.0),  # north
        Building(_square(-30, -0.5, 30, -1e-7), height_m=1.0),  # low, 0.1 um below the point
    )
    scene = _scene(*walls)
    ang = np.linspace(-np.pi, np.pi, 73)
    gds = np.vstack([np.stack([r * np.cos(ang), r * np.sin(ang)], 1) for r in (5.0, 15.0, 40.0)])
    pts = [(0.0, 0.0), (0.5, 0.3)]
    got = line_of_sight(scene, pts, gds, 30.0)
    np.testing.assert_array_equal(got, oracle.visible_matrix(scene, np.array(pts), gds, 30.0))
    west = [2 * 73, 3 * 73 - 1]  # 40 m due west, at -pi and at pi: 7.5 m high at the wall
    assert not got[0, west].any()
    assert not got[0, 2 * 73 + 18]  # due south: into the 1 m wall a hair from the point


def test_one_point_at_a_time_matches_the_batch_in_a_city() -> None:
    """The report's city: one new point at a time gives the batch's rows, bit for bit."""
    sc = report_city()
    timeline = ParadeTimeline(
        scene_from_scenario(sc), TimelineOptions(robots=4, candidates=1024), route=sc.route
    )
    cam = timeline.camera
    pts = np.vstack([timeline.route_points(inst)[[0, -1]] for inst in sc.instances[::4]])
    batch = line_of_sight(
        timeline.scene, pts, timeline.candidates, cam.altitude_m, max_distance_m=cam.reach_m
    )
    for i, p in enumerate(pts):
        one = line_of_sight(
            timeline.scene, p[None], timeline.candidates, cam.altitude_m, max_distance_m=cam.reach_m
        )
        np.testing.assert_array_equal(one[0], batch[i])


def test_wall_blocks_and_open_side_does_not() -> None:
    """A tall wall between point and drone blocks; a drone on the same side sees the point."""
    vis = line_of_sight(_scene(WALL), [(0.0, 0.0)], [(20.0, 0.0), (0.0, 20.0)], 30.0)
    assert vis.tolist() == [[False, True]]


def test_low_building_does_not_block_high_drone() -> None:
    """A 5 m prism right next to the point blocks a 30 m drone only when the drone is far."""
    low = Building([(10, -5), (12, -5), (12, 5), (10, 5)], height_m=5.0)
    # Sight line height at the wall x=10 is 30 * 10 / x_drone: above 5 m iff x_drone < 60.
    vis = line_of_sight(_scene(low), [(0.0, 0.0)], [(20.0, 0.0), (45.0, 0.0)], 30.0)
    assert vis.tolist() == [[True, True]]
    far = Scene((low,), (-100.0, -100.0, 100.0, 100.0))
    assert line_of_sight(far, [(0.0, 0.0)], [(70.0, 0.0)], 30.0).tolist() == [[False]]


def test_exact_roof_edge_grazing_is_visible() -> None:
    """Passing exactly over the roof edge (h t == H at entry) does not block."""
    low = Building([(10, -5), (12, -5), (12, 5), (10, 5)], height_m=5.0)
    scene = Scene((low,), (-100.0, -100.0, 100.0, 100.0))
    # Entry at x = 10 with t = 10 / 60 -> height 30 / 6 = 5 m == roof.
    assert line_of_sight(scene, [(0.0, 0.0)], [(60.0, 0.0)], 30.0).tolist() == [[True]]


SQUARE = [(5, 0), (10, 0), (10, 5), (5, 5)]
ELL = [(0, 0), (10, 0), (10, 5), (5, 5), (5, 10), (0, 10)]


@pytest.mark.parametrize(
    ("ring", "point", "guard", "visible"),
    [
        (SQUARE, (0.0, -5.0), (20.0, 15.0), False),  # diagonal through two opposite corners
        (SQUARE, (0.0, 0.0), (20.0, 0.0), True),  # along the bottom wall
        (SQUARE, (0.0, 10.0), (20.0, 0.0), True),  # grazing the corner (10, 5)
        (ELL, (20.0, 5.0), (-10.0, 5.0), False),  # along a wall, then in past the reflex vertex
        (ELL, (20.0, 0.0), (-10.0, 0.0), True),  # along the whole bottom wall
    ],
)
def test_boundary_semantics(
    ring: list[tuple[int, int]],
    point: tuple[float, float],
    guard: tuple[float, float],
    visible: bool,
) -> None:
    """Grazing a corner or running along a wall is visible; entering via vertices is not."""
    scene = _scene(Building(ring))
    got = line_of_sight(scene, [point], [guard], 30.0)
    want = oracle.visible_matrix(scene, np.array([point]), np.array([guard]), 30.0)
    assert got.tolist() == [[visible]] == want.tolist()


def test_point_inside_footprint_is_hidden() -> None:
    """A point strictly inside a footprint is hidden even from above a low building."""
    low = Building([(-5, -5), (5, -5), (5, 5), (-5, 5)], height_m=1.0)
    vis = line_of_sight(_scene(low), [(0.0, 0.0)], [(0.0, 0.0), (30.0, 0.0)], 30.0)
    assert vis.tolist() == [[False, False]]


def _square(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


#: A 40 m block, 10 m high, round a 20 m courtyard.
COURTYARD = Building(_square(-20, -20, 20, 20), height_m=10.0, holes=[_square(-10, -10, 10, 10)])


def _check(
    scene: Scene, pts: list[tuple[float, float]], gds: list[tuple[float, float]]
) -> list[list[bool]]:
    """The line of sight, checked against the oracle."""
    got = line_of_sight(scene, pts, gds, 30.0)
    want = oracle.visible_matrix(scene, np.array(pts, float), np.array(gds, float), 30.0)
    np.testing.assert_array_equal(got, want)
    return [[bool(v) for v in row] for row in got]


@pytest.mark.parametrize(
    ("point", "guard", "visible"),
    [
        ((0.0, 0.0), (0.0, 0.0), True),  # straight above the courtyard
        ((0.0, 0.0), (5.0, 5.0), True),  # drone over the courtyard
        ((0.0, 0.0), (15.0, 0.0), True),  # over the wall: 20 m high at x = 10
        ((0.0, 0.0), (50.0, 0.0), False),  # 6 m high at the wall: blocked
        ((-9.0, 0.0), (40.0, 0.0), True),  # low over the courtyard, over the far wall at 11.6 m
        ((-9.0, 0.0), (60.0, 0.0), False),  # 8.9 m at the far wall
        ((10.0, 0.0), (40.0, 0.0), False),  # from the courtyard's wall into the block
        ((10.0, 0.0), (-5.0, 0.0), True),  # from the courtyard's wall into the courtyard
        ((-40.0, 0.0), (0.0, 0.0), True),  # into the courtyard over the wall, 15 m at x = -20
        ((-25.0, 0.0), (0.0, 0.0), False),  # 6 m at the outer wall
        ((-40.0, -10.0), (40.0, -10.0), False),  # along the courtyard's wall, inside the block
        ((-40.0, -20.0), (40.0, -20.0), True),  # along the outer wall
        ((15.0, 0.0), (15.0, 0.0), False),  # a point inside the block is hidden
    ],
)
def test_courtyard(point: tuple[float, float], guard: tuple[float, float], visible: bool) -> None:
    """A courtyard is free space: lines out of it are blocked only by the walls round it."""
    assert _check(_scene(COURTYARD), [point], [guard]) == [[visible]]


def test_scene_indexes_every_ring() -> None:
    """Edges of every ring, each with its building; the R-trees index edges and buildings."""
    scene = _scene(WALL, COURTYARD, Building(ELL, height_m=3.0))
    segs, heights = scene.edges
    assert len(segs) == 4 + 8 + 6
    assert scene.edge_buildings.tolist() == [0] * 4 + [1] * 8 + [2] * 6
    np.testing.assert_array_equal(heights[4:12], 10.0)
    # each ring closes on itself: the courtyard's last edge ends at its first vertex
    np.testing.assert_array_equal(segs[11, 1], segs[8, 0])
    assert len(scene.edge_tree) == len(segs) and len(scene.building_tree) == 3


def test_courtyard_of_unknown_height_and_a_building_inside_it() -> None:
    """Unknown height: only drones over the courtyard see into it; a building standing in the
    courtyard is an obstacle of its own; two courtyards are separate."""
    tall = Building(
        _square(-30, -20, 30, 20),
        holes=[_square(-25, -10, -5, 10), _square(5, -10, 25, 10)],
    )
    kiosk = Building(_square(-18, -2, -12, 2), height_m=9.0)
    scene = _scene(tall, kiosk)
    # two points in the west courtyard, either side of the kiosk, one in the east courtyard
    pts = [(-20.0, 0.0), (-8.0, 0.0), (15.0, 0.0)]
    # over the west courtyard (three), over the east one, outside
    gds = [(-20.0, 5.0), (-24.0, 0.0), (-10.0, 0.0), (10.0, 0.0), (40.0, 0.0)]
    assert _check(scene, pts, gds) == [
        [True, True, False, False, False],  # (-10, 0): 6 m at the kiosk
        [True, False, True, False, False],  # (-20, 5): 10 m at the kiosk; (-24, 0): 7.5 m
        [False, False, False, True, False],
    ]


@st.composite
def courtyard_case(draw: st.DrawFn) -> tuple[Scene, np.ndarray, np.ndarray]:
    """Grid blocks with one or two courtyards (walls, corners and vertices on sight lines)."""
    buildings: list[Building] = []
    for _ in range(draw(st.integers(1, 3))):
        x, y = draw(st.integers(0, 30)), draw(st.integers(0, 30))
        w, d = draw(st.integers(6, 14)), draw(st.integers(6, 14))
        holes = [_square(x + 2, y + 2, x + w // 2, y + d - 2)]
        if w >= 9 and draw(st.booleans()):
            holes.append(_square(x + w // 2 + 1, y + 2, x + w - 2, y + d - 2))
        h = draw(st.one_of(st.none(), st.integers(1, 40).map(float)))
        block = Building(_square(x, y, x + w, y + d), height_m=h, holes=holes)
        if not any(block.polygon.intersects(b.polygon) for b in buildings):
            buildings.append(block)
    point = st.tuples(st.integers(-5, 50), st.integers(-5, 50))
    pts = np.array(draw(st.lists(point, min_size=1, max_size=8)), dtype=np.float64)
    gds = np.array(draw(st.lists(point, min_size=1, max_size=12)), dtype=np.float64)
    if draw(st.booleans()):  # off the grid: general position
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        pts = pts + rng.uniform(-0.5, 0.5, pts.shape)
        gds = gds + rng.uniform(-0.5, 0.5, gds.shape)
    return Scene(tuple(buildings), (-10.0, -10.0, 60.0, 60.0)), pts, gds


@settings(max_examples=80, deadline=None)
@given(courtyard_case(), st.sampled_from([ALTITUDE, 8.0]))
def test_courtyards_match_the_oracle(
    case: tuple[Scene, np.ndarray, np.ndarray], altitude: float
) -> None:
    """Blocks with courtyards, on the grid and off it: exact agreement with shapely."""
    scene, pts, gds = case
    got = line_of_sight(scene, pts, gds, altitude)
    np.testing.assert_array_equal(got, oracle.visible_matrix(scene, pts, gds, altitude))


def _city(seed: int) -> Scene:
    """About 1,100 buildings: a grid of 60 x 40 m blocks (streets 15 m) cut into terraced
    houses sharing walls, courtyard blocks, and rotated towers off the grid."""
    rng = np.random.default_rng(seed)
    buildings: list[Building] = []

    def height() -> float | None:
        return None if rng.random() < 0.3 else float(rng.choice([4.0, 9.0, 12.0, 30.0, 45.0]))

    for bx in range(24):
        for by in range(18):
            x0, y0 = bx * 75.0, by * 55.0
            kind = rng.choice(["terrace", "terrace", "courtyard", "tower"])
            if kind == "terrace":  # 3-5 houses side by side, walls shared exactly
                cuts = np.linspace(x0, x0 + 60, int(rng.integers(3, 6)) + 1)
                for a, b in itertools.pairwise(cuts):
                    buildings.append(Building(_square(a, y0, b, y0 + 40), height_m=height()))
            elif kind == "courtyard":
                buildings.append(
                    Building(
                        _square(x0, y0, x0 + 60, y0 + 40),
                        height_m=height(),
                        holes=[_square(x0 + 12, y0 + 10, x0 + 48, y0 + 30)],
                    )
                )
            else:  # two rotated towers in general position
                for cx in (x0 + 15, x0 + 45):
                    ang = rng.uniform(0, np.pi)
                    c, s_ = np.cos(ang), np.sin(ang)
                    base = np.array([[-9, -7], [9, -7], [9, 7], [-9, 7]], dtype=float)
                    ring = base @ np.array([[c, s_], [-s_, c]]) + [cx, y0 + 20]
                    buildings.append(Building(ring, height_m=height()))
    return Scene(tuple(buildings), (-20.0, -20.0, 1820.0, 1000.0))


def _near_edges(scene: Scene, rng: np.random.Generator, k: int) -> np.ndarray:
    """``k`` points on and near the walls: vertices, midpoints, a hair off a corner, on the
    lines of the walls (streets edges), and a metre off."""
    segs = scene.edges[0]
    e = rng.integers(0, len(segs), k)
    a, b = segs[e, 0], segs[e, 1]
    kind = rng.integers(0, 5, k)[:, None]
    along = a + (b - a) * rng.uniform(-2.0, 3.0, (k, 1))
    return np.select(
        [kind == 0, kind == 1, kind == 2, kind == 3],
        [a, (a + b) / 2, a + rng.normal(0, 1e-9, (k, 2)), along],
        a + rng.normal(0, 1.0, (k, 2)),
    )


@pytest.mark.parametrize("altitude", [30.0, 12.0])
def test_city_of_a_thousand_buildings_matches_the_oracle(
    altitude: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A city of 1,100 buildings (shared walls, courtyards, unknown heights): random pairs,
    and pairs from and to walls and corners, agree with the oracle one by one."""
    scene = _city(3)
    assert len(scene.buildings) >= 1000
    rng = np.random.default_rng(4)
    x0, y0, x1, y1 = scene.bounds
    pts = np.vstack([rng.uniform((x0, y0), (x1, y1), (150, 2)), _near_edges(scene, rng, 150)])
    gds = np.vstack([rng.uniform((x0, y0), (x1, y1), (1200, 2)), _near_edges(scene, rng, 600)])
    exact = []
    real_exact = sightlines.exact_blocked

    def counting(*args: Any) -> np.ndarray:
        exact.append(len(args[1]))
        return real_exact(*args)

    monkeypatch.setattr(sightlines, "exact_blocked", counting)
    vis = line_of_sight(scene, pts, gds, altitude, max_distance_m=150.0)
    dist = np.hypot(*(pts[:, None, :] - gds[None, :, :]).transpose(2, 0, 1))
    assert not vis[dist > 150.0].any()
    ii, jj = np.nonzero(dist <= 150.0)
    short = np.flatnonzero(dist[ii, jj] <= 30.0)  # more of them visible, round corners
    pick = np.union1d(rng.choice(len(ii), 1500, replace=False), rng.choice(short, 1000))
    prisms = oracle._prisms(scene)
    want = [
        not oracle.sight_blocked(scene, tuple(pts[i]), tuple(gds[j]), altitude, prisms)
        for i, j in zip(ii[pick], jj[pick], strict=True)
    ]
    np.testing.assert_array_equal(vis[ii[pick], jj[pick]], want)
    assert 0.1 < np.mean(want) < 0.9, np.mean(want)
    assert sum(exact) > 0  # the degenerate pairs did reach the exact fallback


def test_no_buildings_sees_everything() -> None:
    """Without buildings every pair is visible."""
    scene = Scene((), (0.0, 0.0, 10.0, 10.0))
    assert line_of_sight(scene, np.zeros((3, 2)), np.ones((4, 2)), 10.0).all()


def test_chunking_does_not_change_the_result(monkeypatch: pytest.MonkeyPatch) -> None:
    """Batches of one triple, or of two points, give the same matrix as one big batch."""
    rng = np.random.default_rng(3)
    scene = _scene(WALL, Building([(-20, 10), (-10, 10), (-15, 20)], height_m=8.0))
    pts, gds = rng.uniform(-50, 50, (7, 2)), rng.uniform(-50, 50, (50, 2))
    whole = line_of_sight(scene, pts, gds, 30.0)
    monkeypatch.setattr("planner.sightlines.CHUNK_TRIPLES", 1)
    np.testing.assert_array_equal(line_of_sight(scene, pts, gds, 30.0), whole)
    monkeypatch.setattr("planner.visibility.BATCH_PAIRS", 120)  # two points a batch
    np.testing.assert_array_equal(line_of_sight(scene, pts, gds, 30.0), whole)


def test_cache_computes_only_new_points() -> None:
    """The cache ray-casts only unseen points and returns the same rows as a direct call."""
    rng = np.random.default_rng(5)
    scene = _scene(WALL)
    gds = rng.uniform(-50, 50, (40, 2))
    cache = SightCache(scene, gds, 30.0)
    a = rng.uniform(-50, 50, (6, 2))
    b = np.vstack([a[2:], rng.uniform(-50, 50, (3, 2))])
    np.testing.assert_array_equal(cache.visible(a), line_of_sight(scene, a, gds, 30.0))
    assert (cache.misses, cache.hits, len(cache)) == (6, 0, 6)
    np.testing.assert_array_equal(cache.visible(b), line_of_sight(scene, b, gds, 30.0))
    assert (cache.misses, cache.hits, len(cache)) == (9, 4, 9)
    # Within the 1 mm quantum a point reuses the row of the point seen first.
    q = np.array([[1.0, 2.0]])
    first = cache.visible(q)
    np.testing.assert_array_equal(cache.visible(q + 4e-4), first)
    assert len(cache) == 10


def test_cache_grows_past_its_initial_capacity() -> None:
    """More distinct points than the initial row buffer are stored and looked up correctly."""
    rng = np.random.default_rng(6)
    scene = _scene(WALL)
    gds = rng.uniform(-50, 50, (5, 2))
    cache = SightCache(scene, gds, 30.0)
    pts = rng.uniform(-50, 50, (150, 2))
    for chunk in np.array_split(pts, 5):
        cache.visible(chunk)
    np.testing.assert_array_equal(cache.visible(pts), line_of_sight(scene, pts, gds, 30.0))


def test_cache_extend_appends_guards_and_keeps_rows_valid() -> None:
    """Guards appended later get the next ids; rows cached before gain their columns, so
    every row equals a direct call on all the guards; the points are not recomputed."""
    rng = np.random.default_rng(12)
    scene = _scene(WALL, COURTYARD)
    first, later = rng.uniform(-50, 50, (30, 2)), rng.uniform(-50, 50, (17, 2))
    cache = SightCache(scene, first, 30.0, max_distance_m=60.0)
    a = rng.uniform(-50, 50, (70, 2))  # past the initial 64 rows, so the buffer grows too
    cache.visible(a)
    cache.extend(later)
    cache.extend(np.zeros((0, 2)))
    every = np.vstack([first, later])
    np.testing.assert_array_equal(cache.guards, every)
    assert (cache.misses, len(cache)) == (70, 70)
    b = np.vstack([a[::2], rng.uniform(-50, 50, (5, 2))])
    want = line_of_sight(scene, b, every, 30.0, max_distance_m=60.0)
    np.testing.assert_array_equal(cache.visible(b), want)
    np.testing.assert_array_equal(
        want,
        oracle.visible_matrix(scene, b, every, 30.0)
        & (np.hypot(*(b[:, None, :] - every[None, :, :]).transpose(2, 0, 1)) <= 60.0),
    )
    assert (cache.misses, len(cache)) == (75, 75)
    with pytest.raises(PlannerInputError):
        cache.extend([(0.0, np.nan)])


def test_cache_extended_is_a_copy_and_leaves_the_original() -> None:
    """``extended`` returns a cache with the guards appended and the rows kept; the original
    keeps its guards, rows and answers (a trial extension can be dropped)."""
    rng = np.random.default_rng(5)
    scene = _scene(WALL, COURTYARD)
    first, later = rng.uniform(-50, 50, (20, 2)), rng.uniform(-50, 50, (9, 2))
    cache = SightCache(scene, first, 30.0, max_distance_m=60.0)
    a = rng.uniform(-50, 50, (30, 2))
    before = cache.visible(a).copy()
    grown = cache.extended(later)
    np.testing.assert_array_equal(grown.guards, np.vstack([first, later]))
    np.testing.assert_array_equal(
        grown.visible(a), line_of_sight(scene, a, grown.guards, 30.0, max_distance_m=60.0)
    )
    assert grown.misses == cache.misses  # the rows were kept, not recomputed
    np.testing.assert_array_equal(cache.guards, first)
    np.testing.assert_array_equal(cache.visible(a), before)
    c = rng.uniform(-50, 50, (4, 2))
    grown.visible(c)
    assert len(cache) == 30 and len(grown) == 34


@pytest.mark.parametrize(
    ("points", "guards", "altitude", "field"),
    [
        ([(0.0, np.nan)], [(1.0, 1.0)], 30.0, "points"),
        ([(0.0, 0.0)], [(1.0, 1.0, 1.0)], 30.0, "guards"),
        ([(0.0, 0.0)], [(1.0, 1.0)], 0.0, "altitude_m"),
        ([(0.0, 0.0)], [(1.0, 1.0)], float("nan"), "altitude_m"),
        ([(0.0, 0.0)], [(1.0, 1.0)], 30.0, "max_distance_m"),
    ],
)
def test_bad_input_names_the_field(
    points: list[tuple[float, ...]], guards: list[tuple[float, ...]], altitude: float, field: str
) -> None:
    """NaN coordinates, wrong shapes and a non-positive altitude raise naming the field."""
    kw = {"max_distance_m": -1.0} if field == "max_distance_m" else {}
    with pytest.raises(PlannerInputError) as err:
        line_of_sight(_scene(WALL), points, guards, altitude, **kw)
    assert err.value.field == field


def test_cache_handles_points_far_outside_the_scene() -> None:
    """Points beyond the extent the cache was prepared for still get the exact answer."""
    rng = np.random.default_rng(9)
    scene = _scene(WALL, Building([(-30, -30), (-20, -30), (-25, -20)], height_m=4.0))
    gds = rng.uniform(-50, 50, (30, 2))
    cache = SightCache(scene, gds, 30.0, max_distance_m=400.0)
    far = np.vstack([rng.uniform(-50, 50, (3, 2)), [(300.0, 0.0), (-250.0, 120.0)]])
    got = cache.visible(far)
    np.testing.assert_array_equal(got, line_of_sight(scene, far, gds, 30.0, max_distance_m=400.0))
    np.testing.assert_array_equal(got, oracle.visible_matrix(scene, far, gds, 30.0))
    empty = SightCache(scene, np.zeros((0, 2)), 30.0)
    assert empty.visible(far).shape == (5, 0)
