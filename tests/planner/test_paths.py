"""Tests for :mod:`planner.paths`: free legs, shortest paths against a plain shapely graph and
against the all-pairs graph it replaced (:mod:`tests.planner.paths_oracle`), heights,
courtyards, the geofence, snapping, the goal cache, and a city of Munich's size."""

from __future__ import annotations

import itertools
import math

import networkx as nx
import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Polygon

from benchmarks.paths import jagged_city
from planner.candidates import sample_candidates
from planner.errors import PlannerInputError
from planner.paths import FlightGraph
from planner.scene import Building, Scene
from tests.planner.paths_oracle import AllPairsFlightGraph
from tests.planner.scenes import SIZE, general_building, grid_building

CLEARANCE = 5.0


def _reference_lengths(scene: Scene, starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Dijkstra on the full visibility graph, every leg checked one by one with shapely."""
    obst = scene.inflated(CLEARANCE)
    fence = scene.geofence_polygon
    verts: list[tuple[float, ...]] = []
    for poly in shapely.get_parts(obst):
        for ring in [poly.exterior, *poly.interiors]:
            verts.extend(tuple(map(float, c)) for c in ring.coords[:-1])
    if fence is not None:
        verts.extend(tuple(map(float, c)) for c in fence.exterior.coords[:-1])

    def free(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
        line = LineString([a, b])
        if obst.relate(line)[0] != "F":
            return False
        return fence is None or fence.covers(line)

    out = np.zeros((len(starts), len(goals)))
    for i, s in enumerate(starts):
        for j, g in enumerate(goals):
            nodes = [tuple(map(float, s)), tuple(map(float, g)), *verts]
            graph: nx.Graph[int] = nx.Graph()
            graph.add_nodes_from(range(len(nodes)))
            for u in range(len(nodes)):
                for v in range(u + 1, len(nodes)):
                    if free(nodes[u], nodes[v]):
                        graph.add_edge(u, v, weight=math.dist(nodes[u], nodes[v]))
            try:
                out[i, j] = nx.dijkstra_path_length(graph, 0, 1)
            except nx.NetworkXNoPath:
                out[i, j] = math.inf
    return out


def _check_path(fg: FlightGraph, path: np.ndarray, length: float) -> None:
    legs = np.hypot(*np.diff(path, axis=0).T)
    assert legs.sum() == pytest.approx(length, rel=1e-9, abs=1e-9)
    assert fg.free_legs(path[:-1], path[1:]).all()
    for a, b in itertools.pairwise(path):
        if np.array_equal(a, b):
            continue
        assert fg.obstacles.relate(LineString([a, b]))[0] == "F"


fences = st.one_of(
    st.none(),
    st.lists(st.floats(50, 100), min_size=5, max_size=9).map(
        lambda r: [
            (
                SIZE / 2 + v * math.cos(2 * math.pi * k / len(r)),
                SIZE / 2 + v * math.sin(2 * math.pi * k / len(r)),
            )
            for k, v in enumerate(r)
        ]
    ),
)


@settings(max_examples=20, deadline=None)
@given(st.lists(general_building(), min_size=1, max_size=4), st.integers(0, 1000), fences)
def test_shortest_paths_match_reference_graph(
    raw: list[tuple[np.ndarray, float | None]],
    seed: int,
    fence: list[tuple[float, float]] | None,
) -> None:
    """Lengths equal Dijkstra over a leg-by-leg shapely visibility graph; paths are free."""
    try:
        scene = Scene(tuple(Building(s, h) for s, h in raw), (0.0, 0.0, SIZE, SIZE), fence)
    except PlannerInputError:
        return  # the buildings fill the fence
    try:
        pts = sample_candidates(scene, 6, None, clearance_m=CLEARANCE, seed=seed)
    except PlannerInputError:
        return  # everything inflated away: nothing to fly
    starts, goals = pts[:3], pts[3:]
    fg = FlightGraph(scene, CLEARANCE)
    got = fg.distances(starts, goals)
    want = _reference_lengths(scene, starts, goals)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    paths, lengths = fg.paths(starts, goals)
    for path, length, s, g in zip(paths, lengths, starts, goals, strict=True):
        np.testing.assert_array_equal(path[0], s)
        np.testing.assert_array_equal(path[-1], g)
        if math.isinf(length):
            # unreachable: documented as just the endpoints, never a leg through an obstacle
            assert len(path) <= 4
            continue
        _check_path(fg, path, float(length))


def test_detour_around_a_wall_is_exact() -> None:
    """Around a 40 m wall inflated by 5 m: over its corner, a known length."""
    scene = Scene((Building([(-1, -20), (1, -20), (1, 20), (-1, 20)]),), (-50, -50, 50, 50))
    fg = FlightGraph(scene, CLEARANCE)
    [path], [length] = fg.paths([(-20.0, 0.0)], [(20.0, 0.0)])
    # corners of the inflated wall are (+-6, +-25)
    want = 2 * math.hypot(14, 25) + 12
    assert length == pytest.approx(want)
    assert len(path) == 4
    assert fg.distances([(-20.0, 0.0)], [(-20.0, 10.0)])[0, 0] == pytest.approx(10.0)


def test_paths_stay_inside_the_geofence() -> None:
    """A U-shaped geofence forces the path round its inner corner, inside the fence."""
    fence = [(0, 0), (100, 0), (100, 100), (60, 100), (60, 30), (40, 30), (40, 100), (0, 100)]
    scene = Scene((), (0, 0, 100, 100), geofence=fence)
    fg = FlightGraph(scene, CLEARANCE)
    [path], [length] = fg.paths([(20.0, 80.0)], [(80.0, 80.0)])
    assert Polygon(fence).covers(LineString(path))
    assert length == pytest.approx(2 * math.hypot(20, 50) + 20)


def test_start_inside_the_clearance_escapes_first() -> None:
    """A drone 2 m from a wall first flies straight out of the inflated region."""
    scene = Scene((Building([(-1, -20), (1, -20), (1, 20), (-1, 20)]),), (-50, -50, 50, 50))
    fg = FlightGraph(scene, CLEARANCE)
    [path], [length] = fg.paths([(-3.0, 0.0)], [(-30.0, 0.0)])
    assert path[1][0] == pytest.approx(-6.0, abs=1e-2)
    assert length == pytest.approx(27.0, abs=1e-2)


def test_disconnected_free_space_gives_inf() -> None:
    """A building across a narrow geofence cuts it in two: no path, infinite length."""
    fence = [(0, 0), (100, 0), (100, 20), (0, 20)]
    wall = Building([(45, -10), (55, -10), (55, 30), (45, 30)])
    scene = Scene((wall,), (0, 0, 100, 20), geofence=fence)
    fg = FlightGraph(scene, CLEARANCE)
    d = fg.distances([(10.0, 10.0)], [(90.0, 10.0), (20.0, 10.0)])
    assert d[0, 0] == math.inf
    assert d[0, 1] == pytest.approx(10.0)


def test_paths_need_one_goal_per_start() -> None:
    """paths() pairs starts and goals; different counts name the goals."""
    fg = FlightGraph(Scene((), (0, 0, 10, 10)))
    with pytest.raises(PlannerInputError) as err:
        fg.paths([(0.0, 0.0)], [(1.0, 1.0), (2.0, 2.0)])
    assert err.value.field == "goals"


def _legs_free_per_shapely(fg: FlightGraph, path: np.ndarray) -> bool:
    """Every leg of ``path`` meets no obstacle interior and stays in the fence (shapely)."""
    for a, b in itertools.pairwise(path):
        if np.array_equal(a, b):
            continue
        line = LineString([a, b])
        if shapely.relate_pattern(fg.obstacles, line, "T********"):
            return False
        if fg.fence is not None and not fg.fence.covers(line):
            return False
    return True


def _check_table(fg: FlightGraph, starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """The table's paths: from start to goal, as long as said, free after any snapping."""
    tab = fg.table(starts, goals)
    for i, j in itertools.product(range(len(starts)), range(len(goals))):
        path = tab.path(i, j)
        np.testing.assert_array_equal(path[0], starts[i])
        np.testing.assert_array_equal(path[-1], goals[j])
        if math.isinf(tab.lengths[i, j]):
            assert len(path) <= 4
            continue
        legs = np.hypot(*np.diff(path, axis=0).T)
        assert legs.sum() == pytest.approx(tab.lengths[i, j], rel=1e-9, abs=1e-9)
        # the legs out of an obstacle (to the snapped points) are the only ones allowed in it
        first = 1 if not np.array_equal(tab.snapped_starts[i], starts[i]) else 0
        last = len(path) - (1 if not np.array_equal(tab.snapped_goals[j], goals[j]) else 0)
        assert _legs_free_per_shapely(fg, path[first:last])
    return tab.lengths


def _assert_same_lengths(got: np.ndarray, want: np.ndarray) -> None:
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    fin = np.isfinite(want)
    np.testing.assert_allclose(got[fin], want[fin], rtol=1e-9, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.lists(general_building(), min_size=1, max_size=5), st.integers(0, 1000), fences)
def test_lengths_match_the_all_pairs_graph(
    raw: list[tuple[np.ndarray, float | None]],
    seed: int,
    fence: list[tuple[float, float]] | None,
) -> None:
    """Same lengths as the all-pairs graph (and either way round), for candidates and for
    points anywhere (inside obstacles or outside the fence: snapped); every path free."""
    try:
        scene = Scene(tuple(Building(s, h) for s, h in raw), (0.0, 0.0, SIZE, SIZE), fence)
        cand = sample_candidates(scene, 8, None, clearance_m=CLEARANCE, seed=seed)
    except PlannerInputError:
        return
    rng = np.random.default_rng(seed)
    anywhere = rng.uniform(-20, SIZE + 20, (4, 2))
    starts, goals = (
        np.concatenate([cand[:4], anywhere[:2]]),
        np.concatenate([cand[4:], anywhere[2:]]),
    )
    fg, oracle = FlightGraph(scene, CLEARANCE), AllPairsFlightGraph(scene, CLEARANCE)
    got = _check_table(fg, starts, goals)
    _assert_same_lengths(got, oracle.distances(starts, goals))
    _assert_same_lengths(fg.distances(goals, starts), got.T)


@settings(max_examples=40, deadline=None)
@given(st.lists(grid_building(), min_size=1, max_size=5), st.integers(0, 1000))
def test_lengths_match_on_a_grid(
    raw: list[tuple[list[tuple[int, int]], float | None]], seed: int
) -> None:
    """Degenerate geometry -- corners on one line, walls along one line, touching blocks,
    points on the grid: sight lines graze corners and run along walls. Same as the oracle."""
    try:
        scene = Scene(tuple(Building(r, h) for r, h in raw), (-10.0, -10.0, 60.0, 60.0))
    except PlannerInputError:
        return
    rng = np.random.default_rng(seed)
    pts = rng.integers(-8, 58, (12, 2)).astype(np.float64)
    fg, oracle = FlightGraph(scene, 1.0), AllPairsFlightGraph(scene, 1.0)
    got = _check_table(fg, pts[:6], pts[6:])
    _assert_same_lengths(got, oracle.distances(pts[:6], pts[6:]))


@settings(max_examples=40, deadline=None)
@given(st.lists(grid_building(), min_size=1, max_size=5), st.integers(0, 1000))
def test_free_legs_match_shapely(
    raw: list[tuple[list[tuple[int, int]], float | None]], seed: int
) -> None:
    """free_legs is shapely's answer, also for legs touching, grazing or along the boundary."""
    try:
        scene = Scene(tuple(Building(r, h) for r, h in raw), (-10.0, -10.0, 60.0, 60.0))
    except PlannerInputError:
        return
    fg = FlightGraph(scene, 1.0)
    rng = np.random.default_rng(seed)
    corners = shapely.get_coordinates(fg.obstacles)
    pts = np.concatenate([corners, rng.integers(-8, 58, (20, 2)).astype(np.float64)])
    a, b = pts[rng.integers(0, len(pts), 300)], pts[rng.integers(0, len(pts), 300)]
    want = [
        _legs_free_per_shapely(fg, np.array([x, y]))
        if not np.array_equal(x, y)
        else not fg.obstacles.contains(shapely.Point(x))  # a point: free unless inside
        for x, y in zip(a, b, strict=True)
    ]
    np.testing.assert_array_equal(fg.free_legs(a, b), want)


def _block(x0: float, y0: float, x1: float, y1: float, h: float | None) -> Building:
    return Building([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], h)


def test_a_low_building_is_flown_over_a_tall_one_is_not() -> None:
    """At 30 m with a 5 m clearance, a 10 m (and a 25 m) building is no obstacle; a 40 m one
    and one of unknown height are; with no altitude every building is."""
    walls = {
        10.0: _block(-2, -30, 2, 30, 10.0),
        25.0: _block(98, -30, 102, 30, 25.0),
        40.0: _block(198, -30, 202, 30, 40.0),
        None: _block(298, -30, 302, 30, None),
    }
    scene = Scene(tuple(walls.values()), (-50, -60, 350, 60))
    starts = np.array([[x - 20.0, 0.0] for x in (0, 100, 200, 300)])
    goals = starts + np.array([40.0, 0.0])
    at_30 = FlightGraph(scene, 5.0, altitude_m=30.0)
    every = FlightGraph(scene, 5.0)
    _, over = at_30.paths(starts, goals)
    _, round_all = every.paths(starts, goals)
    np.testing.assert_allclose(over[:2], 40.0)  # straight over the 10 m and the 25 m wall
    assert (over[2:] > 40.0 + 1).all()  # round the 40 m and the unknown one
    assert (round_all > 40.0 + 1).all()
    _assert_same_lengths(
        over, AllPairsFlightGraph(scene, 5.0, altitude_m=30.0).paths(starts, goals)[1]
    )


def test_a_closed_courtyard_is_free_but_unreachable() -> None:
    """A courtyard is free space: flights inside it are straight, and with no gap in its
    building nothing outside reaches it (inf). With a gap the path goes through it."""
    ring = [(0, 0), (100, 0), (100, 100), (0, 100)]
    hole = [(20, 20), (80, 20), (80, 80), (20, 80)]
    closed = Scene((Building(ring, 20.0, (hole,)),), (-50, -50, 150, 150))
    fg = FlightGraph(closed, 5.0)
    inside, also, outside = (50.0, 50.0), (60.0, 40.0), (-30.0, 50.0)
    d = fg.distances([inside], [also, outside])
    assert d[0, 0] == pytest.approx(math.dist(inside, also))
    assert d[0, 1] == math.inf
    assert fg.distances([outside], [inside])[0, 0] == math.inf
    # a C-shaped building: the same courtyard open by a 20 m gap in the west wall
    c_ring = [(0, 0), (100, 0), (100, 100), (0, 100), (0, 60), (20, 60), (20, 80), (80, 80)]
    c_ring += [(80, 20), (20, 20), (20, 40), (0, 40)]
    open_scene = Scene((Building(c_ring, 20.0),), (-50, -50, 150, 150))
    fg_open = FlightGraph(open_scene, 5.0)
    got = _check_table(fg_open, np.array([outside]), np.array([inside, also]))
    assert np.isfinite(got).all()
    _assert_same_lengths(
        got, AllPairsFlightGraph(open_scene, 5.0).distances([outside], [inside, also])
    )


def test_points_far_outside_the_city_are_joined_exactly() -> None:
    """Without a fence, a point far beyond the buildings (outside the triangulated domain)
    still gets its exact shortest path."""
    scene = Scene((_block(-1, -20, 1, 20, None), _block(30, -5, 40, 5, None)), (-50, -50, 50, 50))
    starts = np.array([[-5000.0, 0.0], [20.0, 0.0]])
    goals = np.array([[20.0, 0.0], [4000.0, 3000.0]])
    fg = FlightGraph(scene, 5.0)
    got = _check_table(fg, starts, goals)
    _assert_same_lengths(got, AllPairsFlightGraph(scene, 5.0).distances(starts, goals))


def test_the_goal_cache_is_bounded_and_changes_nothing() -> None:
    """Cached goals answer as a fresh graph does; a tiny cache evicts and stays correct."""
    scene = jagged_city((4, 4), 4, seed=3)
    cand = sample_candidates(scene, 60, None, clearance_m=5.0, seed=3)
    fresh = FlightGraph(scene, 5.0)
    want = fresh.distances(cand[:10], cand[10:])
    for budget in (10**9, 150_000):
        fg = FlightGraph(scene, 5.0, cache_bytes=budget)
        for k in range(10, 60, 10):  # goals in overlapping batches, some seen before
            fg.distances(cand[:3], cand[k - 5 : k + 5])
        assert fg._cache.used <= budget
        assert budget > 10**8 or len(fg._cache) < 50  # the small one forgot
        np.testing.assert_array_equal(fg.distances(cand[:10], cand[10:]), want)


#: The test city's streets: wide enough (24 m) that no inflated footprint (mitred: up to twice
#: the clearance out at a sharp corner) crosses a street's centre line.
STREET_M = 24.0
BLOCK_M = 70.0


@pytest.fixture(scope="module")
def city() -> tuple[Scene, FlightGraph, np.ndarray]:
    """A synthetic city of Munich's size: ~1,300 jagged buildings, ~26,000 vertices."""
    scene = jagged_city((18, 18), 5, block_m=BLOCK_M, street_m=STREET_M, seed=11)
    fg = FlightGraph(scene, 5.0)
    cand = sample_candidates(scene, 400, None, clearance_m=5.0, seed=11)
    return scene, fg, cand


def test_city_paths_are_free(city: tuple[Scene, FlightGraph, np.ndarray]) -> None:
    """Across a city of Munich's size, every leg of every path is free per shapely."""
    scene, fg, cand = city
    assert sum(sum(len(r) for r in b.rings) for b in scene.buildings) > 20_000
    rng = np.random.default_rng(0)
    starts = cand[:12] + rng.uniform(-8, 8, (12, 2))  # some of them inside the clearance
    lengths = _check_table(fg, starts, cand[12:24])
    assert np.isfinite(lengths).mean() > 0.5
    assert (
        lengths >= np.hypot(*(cand[None, 12:24] - starts[:, None]).transpose(2, 0, 1)) - 1e-9
    ).all()


def test_city_graph_is_the_bitangent_visibility_graph(
    city: tuple[Scene, FlightGraph, np.ndarray],
) -> None:
    """For sampled nodes and points, what the graph joins them to is exactly what a leg by
    leg test finds: every node seen along a line tangent there (both ends for nodes)."""
    _, fg, cand = city
    rng = np.random.default_rng(1)
    nodes = fg.nodes
    edges = {tuple(e) for e in fg.edges.tolist()}
    for i in rng.choice(len(nodes), 3, replace=False):
        j = np.flatnonzero(np.arange(len(nodes)) != i)
        d = nodes[j] - nodes[i]
        j = j[fg._corners.tangent(np.full(len(j), i), d) & fg._corners.tangent(j, -d)]
        seen = j[fg.free_legs(np.repeat(nodes[i : i + 1], len(j), axis=0), nodes[j])]
        assert {(min(i, k), max(i, k)) for k in seen} == {e for e in edges if i in e}
    pts = cand[rng.choice(len(cand), 3, replace=False)]
    q, u, _ = fg._connect(pts, *fg._mesh.locate(pts))
    for k, p in enumerate(pts):
        j = np.arange(len(nodes))
        j = j[fg._corners.tangent(j, p - nodes[j])]
        seen = j[fg.free_legs(np.repeat(p[None], len(j), axis=0), nodes[j])]
        assert set(seen.tolist()) == set(u[q == k].tolist())


def test_city_lengths_match_the_oracle_on_a_district(
    city: tuple[Scene, FlightGraph, np.ndarray],
) -> None:
    """On a district of 2 x 2 blocks (its square runs along street centre lines, which no
    inflated footprint crosses) the all-pairs graph is feasible. Shortest paths between
    points in the district stay in the hull of its obstacles, clear of the others: the
    whole city gives the same lengths."""
    scene, fg, _ = city
    pitch = BLOCK_M + STREET_M
    lo, hi = 3 * pitch - STREET_M / 2, 5 * pitch - STREET_M / 2
    box = shapely.box(lo, lo, hi, hi)
    inside = tuple(b for b in scene.buildings if box.contains(b.polygon))
    assert len(inside) >= 4
    for part in shapely.get_parts(fg.obstacles):  # each inflated block wholly in or out
        assert box.contains(part) or not box.intersects(part)
    district = Scene(inside, (lo, lo, hi, hi))
    pts = sample_candidates(district, 20, None, clearance_m=5.0, seed=2)
    starts, goals = pts[:10], pts[10:]
    oracle = AllPairsFlightGraph(district, 5.0).distances(starts, goals)
    assert np.isfinite(oracle).mean() > 0.5
    _assert_same_lengths(fg.distances(starts, goals), oracle)
