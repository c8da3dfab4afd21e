"""The public solve(): optimality on small cases, bounds, separation, determinism, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import InfeasibleError, PlannerInputError
from planner.instances import brute_force, city_instance
from planner.l1 import L1Options
from planner.separation import conflict_graph, conflict_pairs
from planner.solve import Selection, SeparationInfeasibleError, solve


def _small(seed: int, n: int = 16, m: int = 8) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    A = np.round(rng.random((m, n)) * (rng.random((m, n)) < 0.6), 3)
    g = rng.uniform(0, 35, size=(n, 2))
    return A, g


def test_default_method_finds_most_small_optima() -> None:
    """l1+swap reaches the brute-force optimum on at least 90% of 30 small cases."""
    hits = 0
    for seed in range(10):
        for s in (1, 2, 3):
            A, g = _small(seed)
            best, _ = brute_force(A, s, conflict_pairs(g, 10.0))
            hits += solve(A, s, guards=g).min_coverage >= best - 1e-9
    assert hits >= 27


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("s", [1, 2, 3])
def test_small_cases_against_brute_force(seed: int, s: int) -> None:
    """milp = brute force; l1+swap <= optimum <= LP bound; l1 <= l1+swap (n = 16, S <= 3)."""
    A, g = _small(seed)
    best, _ = brute_force(A, s, conflict_pairs(g, 10.0))
    exact = solve(A, s, "milp", guards=g, time_limit_s=20.0)
    heur = solve(A, s, "l1+swap", guards=g)
    plain = solve(A, s, "l1", guards=g)
    assert exact.proven_optimal
    assert exact.min_coverage == pytest.approx(best, abs=1e-9)
    assert heur.min_coverage <= best + 1e-9
    assert heur.min_coverage >= plain.min_coverage - 1e-12
    assert heur.min_coverage >= 0.95 * best - 1e-9
    for sel in (exact, heur, plain):
        assert sel.upper_bound >= best - 1e-9
        assert sel.selected.size == s


def test_default_method_is_near_optimal_on_city_instances() -> None:
    """On city-like instances l1+swap is within 2% of the proven MILP optimum."""
    ratios = []
    for seed in range(3):
        inst = city_instance(30, 160, seed)
        exact = solve(inst.A, 4, "milp", guards=inst.guards, time_limit_s=30.0)
        heur = solve(inst.A, 4, guards=inst.guards)
        assert exact.proven_optimal
        assert heur.min_coverage <= exact.min_coverage + 1e-9
        ratios.append(heur.min_coverage / exact.min_coverage)
    assert min(ratios) >= 0.98


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 100_000),
    s=st.integers(1, 6),
    d=st.sampled_from([5.0, 10.0, 25.0]),
    method=st.sampled_from(["l1", "l1+swap"]),
)
def test_separation_never_violated(seed: int, s: int, d: float, method: str) -> None:
    """Chosen guards are pairwise at least min_separation_m apart, whatever the method."""
    rng = np.random.default_rng(seed)
    n = 50
    A = rng.random((10, n)) * (rng.random((10, n)) < 0.4)
    g = rng.uniform(0, 120, size=(n, 2))
    try:
        sel = solve(A, s, method, min_separation_m=d, guards=g)
    except SeparationInfeasibleError:
        assert not conflict_graph(g, d).is_separated(np.arange(n))
        return
    chosen = g[sel.selected]
    dist = np.linalg.norm(chosen[:, None] - chosen[None, :], axis=2)
    assert np.all(dist[np.triu_indices(s, 1)] >= d)
    assert np.array_equal(sel.selected, np.unique(sel.selected))
    assert sel.coverage == pytest.approx(A[:, sel.selected].sum(axis=1))
    assert sel.min_coverage == pytest.approx(sel.coverage.min())


def test_selection_fields_and_determinism() -> None:
    """Same input, same output; fields are consistent with A."""
    inst = city_instance(40, 600, 2)
    a = solve(inst.A, 8, guards=inst.guards)
    b = solve(inst.A, 8, guards=inst.guards)
    assert isinstance(a, Selection)
    assert np.array_equal(a.selected, b.selected)
    assert a.selected.dtype == np.int64
    assert a.min_coverage == b.min_coverage
    assert a.upper_bound == b.upper_bound
    assert a.method == "l1+swap" and a.backend == "highs"
    assert a.iterations >= 1
    assert a.seconds > 0
    assert a.candidates_used == int(inst.A.any(axis=0).sum())
    assert a.upper_bound >= a.min_coverage
    assert a.min_coverage >= a.l1_min_coverage - 1e-12
    assert 0.0 <= a.bound_gap < 1.0


def test_backends_agree_through_solve() -> None:
    """backend='cvxpy' gives the same LP bound as 'highs'."""
    inst = city_instance(30, 300, 5)
    h = solve(inst.A, 6, "l1", guards=inst.guards)
    c = solve(inst.A, 6, "l1", guards=inst.guards, backend="cvxpy")
    assert c.upper_bound == pytest.approx(h.upper_bound, rel=1e-6)
    assert c.backend == "cvxpy"


def test_plain_l1_and_naive_baseline_run() -> None:
    """The report's literal alpha and the naive recompile baseline are reachable."""
    inst = city_instance(30, 200, 1)
    plain = solve(inst.A, 4, "l1", guards=inst.guards, l1_options=L1Options(scale_alpha=False))
    naive = solve(
        inst.A,
        4,
        "l1",
        guards=inst.guards,
        backend="cvxpy",
        l1_options=L1Options(scale_alpha=False),
        recompile_each_iteration=True,
        drop_zero_columns=False,
    )
    assert plain.alpha_effective == 1.0
    assert naive.candidates_used == inst.A.shape[1]
    assert naive.upper_bound == pytest.approx(plain.upper_bound, rel=1e-6)


def test_warm_start_and_reused_conflicts() -> None:
    """A previous selection as warm start never makes it worse; a reused graph is the same."""
    inst = city_instance(40, 500, 3)
    base = solve(inst.A, 6, guards=inst.guards)
    warm = solve(inst.A, 6, guards=inst.guards, warm_start=base.selected)
    assert warm.min_coverage >= base.min_coverage - 1e-12
    graph = conflict_graph(inst.guards, 10.0)
    reused = solve(inst.A, 6, conflicts=graph)
    assert np.array_equal(reused.selected, base.selected)


def test_zero_columns_are_filled_when_needed() -> None:
    """With fewer useful candidates than robots, zero columns fill in, still separated."""
    A = np.zeros((3, 10))
    A[:, 0] = [1.0, 0.5, 0.2]
    g = np.stack([np.arange(10) * 20.0, np.zeros(10)], axis=1)
    sel = solve(A, 3, guards=g)
    assert sel.selected.size == 3
    assert 0 in sel.selected
    assert sel.min_coverage == pytest.approx(0.2)


def test_route_point_nobody_sees() -> None:
    """A route point with zero coverage everywhere gives min 0 and still a valid selection."""
    A, g = _small(0)
    A[2] = 0.0
    sel = solve(A, 3, guards=g)
    assert sel.min_coverage == 0.0
    assert sel.upper_bound == pytest.approx(0.0, abs=1e-12)
    assert sel.selected.size == 3


def test_infeasible_separation() -> None:
    """Fewer than S mutually separated candidates: an InfeasibleError that is a ValueError."""
    g = np.stack([np.arange(6) * 3.0, np.zeros(6)], axis=1)  # all within 15 m
    A = np.ones((4, 6))
    with pytest.raises(SeparationInfeasibleError) as err:
        solve(A, 3, min_separation_m=10.0, guards=g)
    assert isinstance(err.value, InfeasibleError)
    assert isinstance(err.value, ValueError)
    assert err.value.field == "min_separation_m"
    assert "robots = 3" in str(err.value)


_A = np.full((4, 5), 0.5)
_G = np.stack([np.arange(5) * 20.0, np.zeros(5)], axis=1)


@pytest.mark.parametrize(
    ("args", "kwargs", "field"),
    [
        ((_A, 6), {"guards": _G}, "robots"),
        ((_A, 0), {"guards": _G}, "robots"),
        ((_A, -2), {"guards": _G}, "robots"),
        ((_A, 2.5), {"guards": _G}, "robots"),
        ((_A, True), {"guards": _G}, "robots"),
        ((np.where(np.eye(4, 5) > 0, np.nan, _A), 2), {"guards": _G}, "A"),
        ((np.where(np.eye(4, 5) > 0, np.inf, _A), 2), {"guards": _G}, "A"),
        ((-_A, 2), {"guards": _G}, "A"),
        ((_A[0], 2), {"guards": _G}, "A"),
        ((np.zeros((0, 5)), 2), {"guards": _G}, "A"),
        ((np.array([["a", "b"]]), 1), {"guards": _G[:2]}, "A"),
        ((_A, 2), {}, "guards"),
        ((_A, 2), {"guards": _G[:4]}, "guards"),
        ((_A, 2), {"guards": np.zeros((5, 3))}, "guards"),
        ((_A, 2), {"guards": np.full((5, 2), np.nan)}, "guards"),
        ((_A, 2), {"guards": _G, "method": "greedy"}, "method"),
        ((_A, 2), {"guards": _G, "backend": "gurobi"}, "backend"),
        ((_A, 2), {"guards": _G, "min_separation_m": -1.0}, "min_separation_m"),
        ((_A, 2), {"guards": _G, "time_limit_s": 0.0}, "time_limit_s"),
        ((_A, 2), {"guards": _G, "warm_start": [7]}, "warm_start"),
        ((_A, 2), {"guards": _G, "recompile_each_iteration": True}, "recompile_each_iteration"),
        ((_A, 2), {"conflicts": conflict_graph(_G[:3], 10.0)}, "conflicts"),
    ],
)
def test_bad_input_names_the_field(
    args: tuple[object, ...], kwargs: dict[str, object], field: str
) -> None:
    """Bad input raises PlannerInputError (a ValueError) naming the offending field."""
    with pytest.raises(PlannerInputError) as err:
        solve(*args, **kwargs)  # type: ignore[arg-type]
    assert err.value.field == field
    assert isinstance(err.value, ValueError)


def test_no_separation_needs_no_guards() -> None:
    """min_separation_m = 0 works without positions."""
    A, _ = _small(4)
    sel = solve(A, 3, min_separation_m=0.0)
    best, _ = brute_force(A, 3)
    assert sel.min_coverage <= best + 1e-9
    assert sel.selected.size == 3


def test_default_pair_swaps_reach_the_optimum_where_tabu_stalls() -> None:
    """A small case where l1 + tabu + 1-swap stay below the brute-force optimum and the
    default method (with the 2-swaps) reaches it; the 2-swaps never hurt elsewhere."""
    rng = np.random.default_rng(227)
    A = rng.random((8, 16)) * (rng.random((8, 16)) < 0.4)
    g = rng.uniform(0, 60, size=(16, 2))
    best, _ = brute_force(A, 3, conflict_pairs(g, 10.0))
    without = solve(A, 3, guards=g, pair_swap=False)
    default = solve(A, 3, guards=g)
    assert without.min_coverage < best - 1e-3
    assert default.min_coverage == pytest.approx(best, abs=1e-9)
    for seed in range(10):
        A2, g2 = _small(seed)
        for s in (2, 3):
            off = solve(A2, s, guards=g2, pair_swap=False)
            on = solve(A2, s, guards=g2)
            assert on.min_coverage >= off.min_coverage - 1e-12
