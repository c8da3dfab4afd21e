"""Tests for :mod:`planner.paths`: free legs, shortest paths against a plain shapely graph."""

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

from planner.candidates import sample_candidates
from planner.errors import PlannerInputError
from planner.paths import FlightGraph
from planner.scene import Building, Scene
from tests.planner.scenes import SIZE, general_building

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
