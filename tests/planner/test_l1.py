"""LP relaxation and iterated weighted l1: HiGHS vs cvxpy/Clarabel, convergence, scaling."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import csc_matrix

from planner.errors import PlannerInputError
from planner.instances import brute_force, city_instance, random_instance
from planner.l1 import L1Options, effective_alpha, is_boolean, weights
from planner.l1_cvxpy import l1_cvxpy
from planner.l1_highs import column_block, l1_highs
from planner.separation import ConflictGraph, conflict_graph


def _reduced(n: int, seed: int, m: int = 40) -> tuple[np.ndarray, ConflictGraph]:
    inst = city_instance(m, n, seed)
    keep = np.flatnonzero(inst.A.any(axis=0))
    graph = conflict_graph(inst.guards, 10.0).subgraph(keep)
    return np.ascontiguousarray(inst.A[:, keep]), graph


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_backends_agree_on_lp_bound_with_separation(seed: int) -> None:
    """HiGHS (lazy cliques, column generation) and Clarabel (all cliques) give one LP value."""
    A, graph = _reduced(300, seed)
    assert graph.num_pairs > 0
    h = l1_highs(A, 6, graph, L1Options())
    c = l1_cvxpy(A, 6, graph, L1Options())
    assert h.upper_bound == pytest.approx(c.upper_bound, rel=1e-6, abs=1e-7)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_backends_same_l1_outcome_when_well_conditioned(seed: int) -> None:
    """On dense random A (unique LP optima) both backends end on the same Boolean x."""
    inst = random_instance(12, 30, seed)
    graph = ConflictGraph.empty(30)
    h = l1_highs(inst.A, 3, graph, L1Options())
    c = l1_cvxpy(inst.A, 3, graph, L1Options())
    assert h.upper_bound == pytest.approx(c.upper_bound, rel=1e-6)
    assert h.boolean and c.boolean
    assert np.flatnonzero(h.x > 0.5).tolist() == np.flatnonzero(c.x > 0.5).tolist()
    assert h.iterations == c.iterations


def test_naive_recompile_gives_the_same_result() -> None:
    """The naive baseline (fresh cvxpy problem each iteration) matches the DPP model."""
    A, graph = _reduced(200, 4)
    fast = l1_cvxpy(A, 4, graph, L1Options())
    naive = l1_cvxpy(A, 4, graph, L1Options(), recompile_each_iteration=True)
    assert naive.upper_bound == pytest.approx(fast.upper_bound, rel=1e-7)
    assert np.allclose(naive.x, fast.x, atol=1e-5)
    assert naive.lp_solves == fast.lp_solves == fast.iterations


@pytest.mark.parametrize("seed", range(6))
def test_l1_converges_boolean_in_few_iterations(seed: int) -> None:
    """On city-like instances the l1 loop ends Boolean with 1'x = S within 8 solves."""
    A, graph = _reduced(1024, seed, m=60)
    res = l1_highs(A, 12, graph, L1Options())
    assert res.boolean
    assert res.iterations <= 8
    chosen = np.flatnonzero(res.x > 0.5)
    assert chosen.size == 12
    assert graph.is_separated(chosen)


@pytest.mark.parametrize("seed", range(4))
def test_lp_bound_is_at_least_the_optimum(seed: int) -> None:
    """The relaxation bounds the brute-force optimum from above (separation included)."""
    rng = np.random.default_rng(seed)
    A = rng.random((8, 14)) * (rng.random((8, 14)) < 0.6)
    A = A[:, A.any(axis=0)]
    g = rng.uniform(0, 40, size=(A.shape[1], 2))
    graph = conflict_graph(g, 10.0)
    best, _ = brute_force(A, 3, graph.pairs)
    res = l1_highs(A, 3, graph, L1Options())
    assert res.upper_bound >= best - 1e-9


def test_scale_aware_alpha_is_scale_invariant() -> None:
    """Scaling A by c leaves the scale-aware iterates unchanged and scales the bound."""
    A, graph = _reduced(400, 5)
    a = l1_highs(A, 6, graph, L1Options())
    b = l1_highs(0.01 * A, 6, graph, L1Options())
    assert b.upper_bound == pytest.approx(0.01 * a.upper_bound, rel=1e-7)
    assert np.flatnonzero(a.x > 0.5).tolist() == np.flatnonzero(b.x > 0.5).tolist()
    assert b.alpha_effective == pytest.approx(0.01 * a.alpha_effective, rel=1e-7)


def test_literal_alpha_dominates_small_coverage() -> None:
    """The report's alpha = 1 on small coverage values: the weight term wins and the
    heuristic's first weighted step drops far below the LP bound (the documented trap),
    while the scale-aware weight stays close."""
    A, graph = _reduced(512, 0)
    A = 0.02 * A
    lit = l1_highs(A, 6, graph, L1Options(scale_alpha=False, max_iterations=2))
    aware = l1_highs(A, 6, graph, L1Options(max_iterations=2))
    assert lit.alpha_effective == 1.0
    assert aware.alpha_effective == pytest.approx(aware.upper_bound / 6)
    cov_lit = (A @ lit.x).min()
    cov_aware = (A @ aware.x).min()
    assert cov_aware > cov_lit


def test_weights_and_boolean_helpers() -> None:
    """w = alpha / (tau + x) with x clipped; Boolean within tolerance; alpha fallback."""
    x = np.array([0.0, 1.0, 0.5, -1e-12])
    w = weights(x, 2.0, 1e-4)
    assert w.tolist() == pytest.approx([2e4, 2 / (1 + 1e-4), 2 / 0.5001, 2e4])
    assert is_boolean(np.array([0.0, 1.0, 1 - 1e-8]), 1e-6)
    assert not is_boolean(np.array([0.0, 0.5]), 1e-6)
    opts = L1Options()
    assert effective_alpha(opts, 0.0, 4, 0.8) == pytest.approx(0.2)
    assert effective_alpha(L1Options(scale_alpha=False, alpha=3.0), 5.0, 4, 1.0) == 3.0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"alpha": 0.0}, "alpha"),
        ({"tau": -1.0}, "tau"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"boolean_tol": 0.5}, "boolean_tol"),
        ({"time_limit_s": 0.0}, "time_limit_s"),
    ],
)
def test_l1_options_validation(kwargs: dict[str, float], field: str) -> None:
    """Bad heuristic parameters raise PlannerInputError naming the field."""
    with pytest.raises(PlannerInputError) as err:
        L1Options(**kwargs)  # type: ignore[arg-type]
    assert err.value.field == field


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), cliques=st.integers(0, 4))
def test_column_block_matches_scipy_csc(seed: int, cliques: int) -> None:
    """The HiGHS column block is the CSC scipy makes of the dense block, entry for entry."""
    rng = np.random.default_rng(seed)
    m, k = int(rng.integers(1, 12)), int(rng.integers(1, 30))
    A = rng.random((m, k)) * (rng.random((m, k)) < 0.4)
    idx = np.sort(rng.choice(k, size=int(rng.integers(1, k + 1)), replace=False))
    size = min(k, 5)
    rows = [np.sort(rng.choice(k, size=size, replace=False)) for _ in range(cliques)]
    block = np.zeros((m + 1 + len(rows), idx.size))
    block[:m] = -A[:, idx]
    block[m] = 1.0
    for r, clique in enumerate(rows):
        block[m + 1 + r] = np.isin(idx, clique)
    want = csc_matrix(block)
    starts, index, value = column_block(A, idx, rows)
    np.testing.assert_array_equal(starts, want.indptr[:-1])
    np.testing.assert_array_equal(index, want.indices)
    np.testing.assert_array_equal(value, want.data)
