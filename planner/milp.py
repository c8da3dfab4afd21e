r"""Exact reference: the selection problem as a HiGHS MILP, with a time limit.

.. math::

    \max_{t,\,x}\ t \quad\text{s.t.}\quad t\,\mathbf 1 \le A x,\ \
    \mathbf 1^T x \le S,\ \ \textstyle\sum_{i\in Q} x_i \le 1\ (Q \in \mathcal Q),\ \
    x \in \{0,1\}^k,

over the ``k`` non-zero columns, with :math:`\mathcal Q` all maximal cliques of the
conflict graph (the tightest clique formulation; HiGHS adds its own cuts on top).
``1'x <= S`` rather than ``= S`` keeps the model exact after dropping zero columns: the
missing guards are filled in with separated zero columns, which change no coverage.
The solve is started from a heuristic selection (``setSolution``) and reports the
incumbent, the proven dual bound, the relative gap and whether optimality was proven.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import highspy
import numpy as np
import numpy.typing as npt

from planner.errors import SolverError
from planner.l1_highs import new_highs
from planner.separation import ConflictGraph, maximal_cliques

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
Int32Array = npt.NDArray[np.int32]


@dataclass(frozen=True, eq=False)
class MilpResult:
    """Outcome of :func:`milp_highs`.

    Attributes
    ----------
    selected
        Sorted column indices of the incumbent (``<= S`` of them).
    objective
        Its min coverage ``t``.
    bound
        Proven upper bound on the optimum (HiGHS dual bound).
    gap
        Relative gap ``(bound - objective) / max(objective, 1e-12)``; 0 when proven.
    status
        HiGHS model status string (``"Optimal"``, ``"Time limit reached"``, ...).
    proven_optimal
        Whether HiGHS proved optimality (within ``mip_rel_gap``).
    seconds
        Wall-clock time.
    """

    selected: IntArray
    objective: float
    bound: float
    gap: float
    status: str
    proven_optimal: bool
    seconds: float


def _clique_rows(cliques: list[IntArray]) -> tuple[Int32Array, Int32Array]:
    sizes = np.asarray([c.size for c in cliques], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int32)
    index = np.concatenate(cliques).astype(np.int32) if cliques else np.zeros(0, np.int32)
    return starts, index


def milp_highs(
    A: FloatArray,
    robots: int,
    graph: ConflictGraph,
    time_limit_s: float,
    start: npt.ArrayLike | None = None,
    mip_rel_gap: float = 1e-6,
    threads: int = 1,
) -> MilpResult:
    """Solve the selection MILP with HiGHS.

    Parameters
    ----------
    A
        Coverage, shape ``(m, k)``.
    robots
        ``S``.
    graph
        Conflicts over the ``k`` columns.
    time_limit_s
        HiGHS ``time_limit``.
    start
        A feasible selection (separated, ``<= S`` columns) given to HiGHS as the first
        incumbent.
    mip_rel_gap
        Relative gap at which HiGHS declares optimality.
    threads
        HiGHS threads.

    Returns
    -------
    MilpResult
        Incumbent, bound, gap, status.

    Raises
    ------
    SolverError
        HiGHS found no feasible selection (cannot happen with a ``start``).
    """
    t0 = time.perf_counter()
    m, k = A.shape
    inf = highspy.kHighsInf
    h = new_highs(time_limit_s, threads)
    h.setOptionValue("mip_rel_gap", float(mip_rel_gap))
    h.setOptionValue("mip_abs_gap", 1e-9)
    h.setOptionValue("random_seed", 0)
    # columns: x_0..x_{k-1}, then t
    h.addCols(
        k,
        np.zeros(k),
        np.zeros(k),
        np.ones(k),
        0,
        np.zeros(k, dtype=np.int32),
        np.zeros(0, dtype=np.int32),
        np.zeros(0),
    )
    h.addCols(
        1,
        np.array([-1.0]),
        np.array([-inf]),
        np.array([inf]),
        0,
        np.zeros(1, dtype=np.int32),
        np.zeros(0, dtype=np.int32),
        np.zeros(0),
    )
    h.changeColsIntegrality(
        k, np.arange(k, dtype=np.int32), np.full(k, highspy.HighsVarType.kInteger)
    )
    # point rows t - a_p' x <= 0, row-wise
    counts = np.count_nonzero(A, axis=1) + 1
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
    index = np.empty(int(counts.sum()), dtype=np.int32)
    value = np.empty(int(counts.sum()))
    for p in range(m):
        cols = np.flatnonzero(A[p])
        s0 = starts[p]
        index[s0 : s0 + cols.size] = cols
        value[s0 : s0 + cols.size] = -A[p, cols]
        index[s0 + cols.size] = k
        value[s0 + cols.size] = 1.0
    h.addRows(m, np.full(m, -inf), np.zeros(m), int(index.size), starts, index, value)
    h.addRows(
        1,
        np.array([-inf]),
        np.array([float(robots)]),
        k,
        np.zeros(1, dtype=np.int32),
        np.arange(k, dtype=np.int32),
        np.ones(k),
    )
    cliques = maximal_cliques(graph)
    if cliques:
        cs, ci = _clique_rows(cliques)
        q = len(cliques)
        h.addRows(q, np.full(q, -inf), np.ones(q), int(ci.size), cs, ci, np.ones(ci.size))
    if start is not None:
        s = np.asarray(start, dtype=np.int64)
        sol = np.zeros(k + 1)
        sol[s] = 1.0
        sol[k] = float(A[:, s].sum(axis=1).min()) if s.size else 0.0
        h.setSolution(k + 1, np.arange(k + 1, dtype=np.int32), sol)
    h.run()
    status = h.getModelStatus()
    info = h.getInfo()
    col = np.asarray(h.getSolution().col_value, dtype=np.float64)
    if col.size != k + 1 or info.primal_solution_status == 0:
        raise SolverError(f"HiGHS MILP found no solution: {h.modelStatusToString(status)}")
    selected = np.sort(np.flatnonzero(col[:k] > 0.5)).astype(np.int64)
    objective = float(A[:, selected].sum(axis=1).min()) if selected.size else 0.0
    bound = max(-float(info.mip_dual_bound), objective)
    proven = status == highspy.HighsModelStatus.kOptimal
    gap = 0.0 if proven else (bound - objective) / max(abs(objective), 1e-12)
    return MilpResult(
        selected=selected,
        objective=objective,
        bound=bound,
        gap=gap,
        status=h.modelStatusToString(status),
        proven_optimal=bool(proven),
        seconds=time.perf_counter() - t0,
    )


def max_separated_set(
    graph: ConflictGraph, target: int, time_limit_s: float
) -> tuple[IntArray, bool]:
    """A largest set of mutually separated candidates (maximum independent set) by a
    HiGHS MILP with a time limit; only needed when the greedy pick finds fewer than
    ``target`` (it decides whether the separation is feasible at all).

    Returns
    -------
    numpy.ndarray
        Sorted indices of the best set found (empty if none).
    bool
        Whether HiGHS proved it maximum (then fewer than ``target`` means none exists).
    """
    k = graph.n
    inf = highspy.kHighsInf
    h = new_highs(time_limit_s)
    h.addCols(
        k,
        -np.ones(k),
        np.zeros(k),
        np.ones(k),
        0,
        np.zeros(k, dtype=np.int32),
        np.zeros(0, dtype=np.int32),
        np.zeros(0),
    )
    h.changeColsIntegrality(
        k, np.arange(k, dtype=np.int32), np.full(k, highspy.HighsVarType.kInteger)
    )
    cliques = maximal_cliques(graph)
    if cliques:
        cs, ci = _clique_rows(cliques)
        q = len(cliques)
        h.addRows(q, np.full(q, -inf), np.ones(q), int(ci.size), cs, ci, np.ones(ci.size))
    h.run()
    proven = h.getModelStatus() == highspy.HighsModelStatus.kOptimal
    col = np.asarray(h.getSolution().col_value, dtype=np.float64)
    if col.size != k:
        return np.zeros(0, dtype=np.int64), bool(proven)
    return np.sort(np.flatnonzero(col > 0.5)).astype(np.int64), bool(proven)
