"""Swap search, tabu search and greedy fill: never worse, separated, locally optimal."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import PlannerInputError
from planner.instances import brute_force, city_instance
from planner.local_search import (
    LocalSearchOptions,
    PairSwapOptions,
    TabuOptions,
    greedy_fill,
    low_count,
    objective,
    pair_swap_search,
    swap_search,
    tabu_pool,
    tabu_search,
)
from planner.separation import ConflictGraph, conflict_graph, greedy_separated
from planner.solve import solve
from tests.planner.search_oracle import pair_swap_reference


def _instance(seed: int, n: int = 60, m: int = 15) -> tuple[np.ndarray, ConflictGraph]:
    rng = np.random.default_rng(seed)
    A = rng.random((m, n)) * (rng.random((m, n)) < 0.5)
    g = rng.uniform(0, 80, size=(n, 2))
    return A, conflict_graph(g, 10.0)


def _start(A: np.ndarray, graph: ConflictGraph, s: int, seed: int) -> np.ndarray:
    order = np.random.default_rng(seed).permutation(A.shape[1])
    return np.sort(greedy_separated(order, graph, s))


def _key(A: np.ndarray, sel: np.ndarray, q: int) -> tuple[float, float]:
    return objective(A[:, sel].sum(axis=1), q)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 100_000), s=st.integers(1, 5))
def test_swap_search_never_worse_and_separated(seed: int, s: int) -> None:
    """The result keeps S distinct separated guards and a lexicographic key >= the start."""
    A, graph = _instance(seed)
    start = _start(A, graph, s, seed)
    q = low_count(A.shape[0], 0.1)
    out = swap_search(A, start, graph)
    assert out.selected.size == start.size
    assert np.unique(out.selected).size == out.selected.size
    assert graph.is_separated(out.selected)
    before, after = _key(A, start, q), _key(A, out.selected, q)
    assert after[0] >= before[0] - 1e-12
    assert after[0] > before[0] + 1e-9 or after[1] >= before[1] - 1e-12
    assert out.min_coverage == pytest.approx(after[0])


@pytest.mark.parametrize("seed", range(5))
def test_swap_search_ends_in_a_1swap_local_optimum(seed: int) -> None:
    """No single separated swap improves the minimum of the result (checked by brute force)."""
    A, graph = _instance(seed, n=30, m=10)
    out = swap_search(A, _start(A, graph, 3, seed), graph)
    cur = A[:, out.selected].sum(axis=1).min()
    for pos in range(out.selected.size):
        rest = np.delete(out.selected, pos)
        for i in range(A.shape[1]):
            if i in out.selected or not graph.is_separated(np.append(rest, i)):
                continue
            assert A[:, np.append(rest, i)].sum(axis=1).min() <= cur + 1e-9


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 100_000))
def test_tabu_never_worse_and_separated(seed: int) -> None:
    """Tabu search returns the best visited selection: separated, key >= the start."""
    A, graph = _instance(seed)
    start = _start(A, graph, 4, seed)
    q = low_count(A.shape[0], 0.1)
    pool = tabu_pool(A, TabuOptions(), start)
    out = tabu_search(A, start, graph, pool, TabuOptions(iterations=30, patience=30))
    assert out.selected.size == 4
    assert graph.is_separated(out.selected)
    before, after = _key(A, start, q), _key(A, out.selected, q)
    assert after[0] >= before[0] - 1e-12
    assert (out.min_coverage, out.mean_low) == pytest.approx(after)


def test_tabu_then_swap_improves_city_instances() -> None:
    """From a poor greedy start, tabu + swap reach at least the plain swap's minimum."""
    inst = city_instance(40, 400, 7)
    keep = np.flatnonzero(inst.A.any(axis=0))
    A = np.ascontiguousarray(inst.A[:, keep])
    graph = conflict_graph(inst.guards, 10.0).subgraph(keep)
    start = _start(A, graph, 6, 1)
    plain = swap_search(A, start, graph)
    tb = tabu_search(A, start, graph, tabu_pool(A, TabuOptions(), start))
    both = swap_search(A, tb.selected, graph)
    assert both.min_coverage >= plain.min_coverage - 1e-9
    assert both.min_coverage > A[:, start].sum(axis=1).min()


def test_greedy_fill_reaches_s_and_keeps_start() -> None:
    """Greedy fill keeps the start, adds separated guards up to S."""
    A, graph = _instance(11)
    out = greedy_fill(A, [0], graph, 5)
    assert out[0] == 0
    assert out.size == 5
    assert graph.is_separated(out)


def test_greedy_fill_stops_when_nothing_is_separable() -> None:
    """With every candidate conflicting, greedy fill returns what it could."""
    g = np.zeros((4, 2)) + np.arange(4)[:, None]
    graph = conflict_graph(g, 10.0)
    out = greedy_fill(np.ones((3, 4)), [], graph, 3)
    assert out.size == 1


def test_objective_and_low_count() -> None:
    """Objective is (min, mean of the q lowest); q = ceil(fraction m), at least 1."""
    c = np.array([3.0, 1.0, 2.0, 5.0])
    assert objective(c, 2) == (1.0, 1.5)
    assert objective(c, 4) == (1.0, 2.75)
    assert low_count(60, 0.1) == 6
    assert low_count(5, 0.01) == 1
    assert low_count(3, 1.0) == 3


@pytest.mark.parametrize(
    ("factory", "kwargs", "field"),
    [
        (LocalSearchOptions, {"low_fraction": 0.0}, "low_fraction"),
        (LocalSearchOptions, {"max_moves": -1}, "max_moves"),
        (TabuOptions, {"iterations": -1}, "iterations"),
        (TabuOptions, {"patience": 0}, "patience"),
        (TabuOptions, {"low_rows": 0}, "low_rows"),
    ],
)
def test_options_validation(factory: type, kwargs: dict[str, float], field: str) -> None:
    """Bad search parameters raise PlannerInputError naming the field."""
    with pytest.raises(PlannerInputError) as err:
        factory(**kwargs)
    assert err.value.field == field


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 100_000), s=st.integers(1, 5))
def test_pair_swap_never_worse_and_separated(seed: int, s: int) -> None:
    """2-swaps keep S distinct separated guards and never lower the minimum."""
    A, graph = _instance(seed)
    start = _start(A, graph, s, seed)
    out = pair_swap_search(A, start, graph, np.arange(A.shape[1]))
    assert out.selected.size == start.size
    assert np.unique(out.selected).size == out.selected.size
    assert graph.is_separated(out.selected)
    before = A[:, start].sum(axis=1).min()
    assert out.min_coverage >= before - 1e-12
    assert out.min_coverage == pytest.approx(A[:, out.selected].sum(axis=1).min())
    assert (out.moves > 0) == (out.min_coverage > before + 1e-9)


def test_pair_swap_escapes_a_tabu_and_1swap_optimum() -> None:
    """Where the tabu + 1-swap pipeline stalls below the optimum, a 2-swap reaches it."""
    rng = np.random.default_rng(227)
    A = rng.random((8, 16)) * (rng.random((8, 16)) < 0.4)
    g = rng.uniform(0, 60, size=(16, 2))
    graph = conflict_graph(g, 10.0)
    best, _ = brute_force(A, 3, graph.pairs)
    stuck = solve(A, 3, guards=g, pair_swap=False)
    assert stuck.min_coverage < best - 1e-3
    out = pair_swap_search(A, stuck.selected, graph, np.arange(16))
    assert out.moves >= 1
    assert out.min_coverage == pytest.approx(best, abs=1e-9)
    assert graph.is_separated(out.selected)


def test_pair_swap_options_validation() -> None:
    """Bad 2-swap parameters raise PlannerInputError naming the field."""
    for kwargs, field in (
        ({"first_in": 0}, "first_in"),
        ({"rounds": -1}, "rounds"),
        ({"max_pairs": 0}, "max_pairs"),
    ):
        with pytest.raises(PlannerInputError) as err:
            PairSwapOptions(**kwargs)
        assert err.value.field == field


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 100_000),
    s=st.integers(2, 7),
    ties=st.booleans(),
    first_in=st.sampled_from([1, 3, 16]),
    max_pairs=st.sampled_from([1, 4, 66]),
)
def test_pair_swap_matches_the_pair_by_pair_scan(
    seed: int, s: int, ties: bool, first_in: int, max_pairs: int
) -> None:
    """The batched 2-swap search makes exactly the moves of the pair-by-pair reference."""
    rng = np.random.default_rng(seed)
    A, graph = _instance(seed, n=50, m=12)
    if ties:  # coarse values: many equal bounds and moves, so the tie-breaking is exercised
        A = np.round(4 * A) / 4
    start = _start(A, graph, s, seed)
    pool = np.flatnonzero(rng.random(A.shape[1]) < 0.7)
    opts = PairSwapOptions(first_in=first_in, max_pairs=max_pairs)
    out = pair_swap_search(A, start, graph, pool, opts)
    ref = pair_swap_reference(A, start, graph, pool, opts)
    assert out.moves == ref.moves
    assert np.array_equal(out.selected, ref.selected)
    assert out.min_coverage == ref.min_coverage
