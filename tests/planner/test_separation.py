"""Conflict pairs, conflict graphs, clique inequalities and separated greedy picks."""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import PlannerInputError
from planner.separation import (
    ConflictGraph,
    conflict_graph,
    conflict_pairs,
    greedy_separated,
    maximal_cliques,
    min_degree_order,
    violated_cliques,
)
from tests.planner.separation_oracle import subgraph_reference, violated_cliques_reference


def _brute_pairs(g: np.ndarray, d: float) -> set[tuple[int, int]]:
    return {(i, j) for i, j in combinations(range(len(g)), 2) if np.linalg.norm(g[i] - g[j]) < d}


@settings(max_examples=40, deadline=None)
@given(
    pts=st.lists(st.tuples(st.integers(0, 40), st.integers(0, 40)), min_size=0, max_size=30),
    d=st.sampled_from([0.0, 3.0, 5.0, 10.0]),
)
def test_conflict_pairs_match_brute_force(pts: list[tuple[int, int]], d: float) -> None:
    """Pairs are exactly those strictly closer than d (integer grid: many exact ties)."""
    g = np.asarray(pts, dtype=float).reshape(-1, 2)
    pairs = conflict_pairs(g, d)
    assert {(int(a), int(b)) for a, b in pairs} == _brute_pairs(g, d)
    assert np.all(pairs[:, 0] < pairs[:, 1])


def test_exactly_at_separation_is_allowed() -> None:
    """Two candidates exactly d apart do not conflict; slightly closer ones do."""
    g = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 9.999]])
    pairs = conflict_pairs(g, 10.0)
    assert pairs.tolist() == [[0, 2]]


@pytest.mark.parametrize(
    ("guards", "d", "field"),
    [
        (np.zeros((3, 3)), 10.0, "guards"),
        (np.array([[0.0, np.nan]]), 10.0, "guards"),
        (np.zeros((3, 2)), -1.0, "min_separation_m"),
        (np.zeros((3, 2)), float("inf"), "min_separation_m"),
    ],
)
def test_conflict_pairs_bad_input(guards: np.ndarray, d: float, field: str) -> None:
    """Bad guards or separation raise PlannerInputError naming the field."""
    with pytest.raises(PlannerInputError) as err:
        conflict_pairs(guards, d)
    assert err.value.field == field


def test_graph_neighbours_subgraph_and_separation() -> None:
    """Neighbour lists are symmetric; subgraph renumbers; is_separated sees conflicts."""
    g = np.array([[0.0, 0.0], [5.0, 0.0], [30.0, 0.0], [34.0, 0.0], [100.0, 0.0]])
    graph = conflict_graph(g, 10.0)
    assert graph.neighbours(0).tolist() == [1]
    assert graph.neighbours(1).tolist() == [0]
    assert graph.neighbours(4).tolist() == []
    assert graph.is_separated([0, 2, 4])
    assert not graph.is_separated([2, 3])
    sub = graph.subgraph(np.array([1, 2, 3]))
    assert sub.n == 3
    assert sub.pairs.tolist() == [[1, 2]]
    assert graph.conflict_counts([0, 3]).tolist() == [0, 1, 1, 0, 0]


def test_maximal_cliques_cover_every_pair() -> None:
    """Every conflicting pair lies in some maximal clique, and cliques are cliques."""
    rng = np.random.default_rng(3)
    g = rng.uniform(0, 40, size=(40, 2))
    graph = conflict_graph(g, 10.0)
    cliques = maximal_cliques(graph)
    edges = {(int(a), int(b)) for a, b in graph.pairs}
    covered = {pair for c in cliques for pair in combinations(c.tolist(), 2)}
    assert edges <= covered
    assert covered <= edges


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_violated_cliques_none_means_all_clique_rows_hold(seed: int) -> None:
    """When no violated clique is returned, x satisfies every maximal clique row."""
    rng = np.random.default_rng(seed)
    g = rng.uniform(0, 30, size=(14, 2))
    graph = conflict_graph(g, 10.0)
    x = rng.uniform(0, 1, size=14) * (rng.random(14) < 0.6)
    found = violated_cliques(x, graph)
    for c in found:
        assert x[c].sum() > 1.0
        assert all(int(b) in set(graph.neighbours(int(a)).tolist()) for a, b in combinations(c, 2))
    if not found:
        assert all(x[c].sum() <= 1.0 + 1e-9 for c in maximal_cliques(graph))


def test_greedy_separated_respects_order_and_start() -> None:
    """Greedy picks in order, skips conflicts, keeps the start first."""
    g = np.array([[0.0, 0.0], [5.0, 0.0], [20.0, 0.0], [24.0, 0.0], [50.0, 0.0]])
    graph = conflict_graph(g, 10.0)
    assert greedy_separated([1, 0, 2, 3, 4], graph, 3).tolist() == [1, 2, 4]
    assert greedy_separated([0, 1, 2, 3, 4], graph, 5, start=[3]).tolist() == [3, 0, 4]
    order = min_degree_order(graph)
    assert order[0] == 4


def test_empty_graph() -> None:
    """A graph without pairs separates everything and has no cliques."""
    graph = ConflictGraph.empty(4)
    assert graph.num_pairs == 0
    assert graph.is_separated([0, 1, 2, 3])
    assert maximal_cliques(graph) == []
    assert violated_cliques(np.ones(4), graph) == []


def _graph_parts(graph: ConflictGraph) -> tuple[int, list[list[int]], list[int], list[int]]:
    return graph.n, graph.pairs.tolist(), graph.indptr.tolist(), graph.indices.tolist()


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    layout=st.sampled_from(["canonical", "shuffled", "duplicated", "reversed"]),
    sorted_keep=st.booleans(),
)
def test_subgraph_matches_a_rebuild_from_pairs(seed: int, layout: str, sorted_keep: bool) -> None:
    """The CSR-cut subgraph equals the one rebuilt from its pairs, nested ones included."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 40))
    pairs = conflict_pairs(rng.uniform(0, 40, size=(n, 2)), 10.0)
    if layout == "shuffled":
        pairs = rng.permutation(pairs)
    elif layout == "duplicated":
        pairs = np.concatenate([pairs, pairs[: pairs.shape[0] // 2]])
    elif layout == "reversed":
        pairs = pairs[:, ::-1]
    graph = ConflictGraph(n, pairs)
    keep = np.flatnonzero(rng.random(n) < 0.6)
    if not sorted_keep:
        keep = rng.permutation(keep)
    sub = graph.subgraph(keep)
    assert _graph_parts(sub) == _graph_parts(subgraph_reference(graph, keep))
    inner = np.flatnonzero(rng.random(sub.n) < 0.6)
    assert _graph_parts(sub.subgraph(inner)) == _graph_parts(subgraph_reference(sub, inner))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), coarse=st.booleans())
def test_violated_cliques_match_the_unscreened_search(seed: int, coarse: bool) -> None:
    """The screened clique separation returns exactly the unscreened search's cliques."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 30))
    graph = conflict_graph(rng.uniform(0, 30, size=(n, 2)), 10.0)
    x = rng.uniform(0, 1, size=n) * (rng.random(n) < 0.6)
    if coarse:  # sums of exactly 1 sit on the screen's edge
        x = np.round(4 * x) / 4
    got = violated_cliques(x, graph)
    want = violated_cliques_reference(x, graph)
    assert [c.tolist() for c in got] == [c.tolist() for c in want]
