r"""Fast backend: the LP relaxation and the l1 iterations on one hot-started HiGHS model.

The model (minimisation form) has a column ``t`` and columns ``x_j`` for a working
subset ``J`` of the ``k`` candidates, and rows

.. math::

    t - a_p^T x \le 0 \quad (p = 1..m), \qquad
    0 \le \mathbf 1^T x \le S \ \ (\text{LP}) \ \text{or}\ = S \ (\text{l1}), \qquad
    \textstyle\sum_{i \in Q} x_i \le 1 \ \ (Q \in \mathcal Q_{\text{lazy}}),

objective ``-t + w'x`` (``w = 0`` for the LP). Three things keep it fast:

* **hot start** -- between l1 iterations only the costs change (``changeColsCost``),
  the previous optimal basis stays primal feasible and the primal simplex restarts from
  it with a handful of pivots;
* **column generation** -- ``J`` starts as the best few candidates of every route point
  (plus a separated feasible set); after each solve the reduced costs
  :math:`d_j = w_j - a_j^T y` of the candidates outside ``J`` are priced with the row
  duals ``y`` in one matrix-vector product and the negative ones enter (``addCols``).
  Candidates with :math:`x_j = 0` carry a weight :math:`\alpha/\tau` in the l1
  iterations and almost never enter, so the iterations stay on a small model;
* **lazy separation** -- clique inequalities violated by the current solution
  (:func:`planner.separation.violated_cliques`) are appended as rows (the basis stays
  dual feasible; the dual simplex re-solves).

The loop stops when no column prices out and no clique is violated, so each solve is the
exact optimum over all ``k`` candidates and all clique inequalities (tighter than the pair
form ``x_i + x_j <= 1``, which admits half-integral triangles).
"""

from __future__ import annotations

import time
import warnings

import highspy
import numpy as np
import numpy.typing as npt

from planner.errors import PlannerWarning, SolverError
from planner.l1 import L1Options, L1Result, effective_alpha, reweight
from planner.separation import ConflictGraph, violated_cliques

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_PRIMAL_SIMPLEX = 4
_DUAL_SIMPLEX = 1
_VIOLATION_TOL = 1e-9
_PRICING_TOL = 1e-9
_TOP_PER_POINT = 3
_MAX_ENTERING = 256


def new_highs(time_limit_s: float, threads: int = 1) -> highspy.Highs:
    """A silent HiGHS instance with a time limit."""
    h = highspy.Highs()  # type: ignore[no-untyped-call]
    h.setOptionValue("output_flag", False)
    h.setOptionValue("time_limit", float(time_limit_s))
    h.setOptionValue("threads", int(threads))
    return h


def initial_columns(A: FloatArray, per_point: int = _TOP_PER_POINT) -> IntArray:
    """The ``per_point`` best candidates of every route point, shape ``(<= m per_point,)``."""
    k = A.shape[1]
    c = min(per_point, k)
    if c == k:
        return np.arange(k, dtype=np.int64)
    top = np.argpartition(-A, c - 1, axis=1)[:, :c]
    return np.unique(top).astype(np.int64)


def column_block(
    A: FloatArray, idx: IntArray, cliques: list[IntArray]
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], FloatArray]:
    """CSC ``(starts, index, value)`` of the model columns of candidates ``idx``.

    Column ``j``: ``-A[:, j]`` in the point rows ``0..m-1``, ``1`` in the sum row ``m``,
    ``1`` in clique row ``m + 1 + r`` when ``j`` is in ``cliques[r]``; rows ascending, zeros
    left out -- the structure of ``csc_matrix`` on the dense block, built without it (the
    dense block is ``(m + 1 + cliques) x q``, mostly zeros, on every column-generation round).
    """
    m = A.shape[0]
    q = int(idx.size)
    cols, rows = np.nonzero(A[:, idx].T)  # column-major: by column, rows ascending
    vals = -A[rows, idx[cols]]
    parts_c = [cols, np.arange(q)]
    parts_r = [rows, np.full(q, m)]
    for r, clique in enumerate(cliques):
        hit = np.flatnonzero(np.isin(idx, clique, assume_unique=True))
        parts_c.append(hit)
        parts_r.append(np.full(hit.size, m + 1 + r))
    all_c = np.concatenate(parts_c)
    all_r = np.concatenate(parts_r)
    all_v = np.concatenate([vals, np.ones(all_c.size - vals.size)])
    order = np.lexsort((all_r, all_c))
    counts = np.bincount(all_c, minlength=q)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
    return starts, all_r[order].astype(np.int32), np.ascontiguousarray(all_v[order])


class HighsLP:
    """The relaxation as a HiGHS model with column generation and lazy clique rows.

    Parameters
    ----------
    A
        Coverage, shape ``(m, k)``.
    robots
        ``S``.
    graph
        Conflicts over the ``k`` columns.
    time_limit_s
        HiGHS ``time_limit`` per run.
    start_columns
        Candidates in the first model (with :func:`initial_columns`); include a
        separated set of ``S`` so that ``1'x = S`` is feasible from the start.
    """

    def __init__(
        self,
        A: FloatArray,
        robots: int,
        graph: ConflictGraph,
        time_limit_s: float,
        start_columns: IntArray | None = None,
    ) -> None:
        m, k = A.shape
        self.A = A
        self.m, self.k, self.robots, self.graph = m, k, robots, graph
        self.solves = 0
        self.rows_added = 0
        self.cost = np.zeros(k)
        self.cols = np.zeros(0, dtype=np.int64)
        self.pos = np.full(k, -1, dtype=np.int64)
        self.cliques: list[IntArray] = []
        self._clique_keys: set[tuple[int, ...]] = set()
        self._row_dual = np.zeros(m + 1)
        h = new_highs(time_limit_s)
        h.setOptionValue("presolve", "off")
        inf = highspy.kHighsInf
        h.addRows(
            m + 1,
            np.full(m + 1, -inf),
            np.concatenate([np.zeros(m), [float(robots)]]),
            0,
            np.zeros(m + 1, dtype=np.int32),
            np.zeros(0, dtype=np.int32),
            np.zeros(0),
        )
        h.changeRowBounds(m, 0.0, float(robots))
        h.addCols(
            1,
            np.array([-1.0]),
            np.array([-inf]),
            np.array([inf]),
            m,
            np.zeros(1, dtype=np.int32),
            np.arange(m, dtype=np.int32),
            np.ones(m),
        )
        self.h = h
        first = initial_columns(A)
        if start_columns is not None:
            first = np.union1d(first, np.asarray(start_columns, dtype=np.int64))
        self.add_columns(first)

    # -- model edits -------------------------------------------------------------------
    def add_columns(self, idx: IntArray) -> None:
        """Append candidates ``idx`` (global, not yet in the model) as columns."""
        idx = np.asarray(idx, dtype=np.int64)
        if idx.size == 0:
            return
        q = int(idx.size)
        starts, index, value = column_block(self.A, idx, self.cliques)
        self.h.addCols(
            q, self.cost[idx], np.zeros(q), np.ones(q), int(index.size), starts, index, value
        )
        self.pos[idx] = self.cols.size + np.arange(q)
        self.cols = np.concatenate([self.cols, idx])

    def add_cliques(self, cliques: list[IntArray]) -> None:
        """Append clique rows ``sum_{i in Q} x_i <= 1`` (entries for columns in the model)."""
        if not cliques:
            return
        inf = highspy.kHighsInf
        index_list = []
        sizes = []
        for c in cliques:
            p = self.pos[c]
            p = p[p >= 0] + 1
            index_list.append(p)
            sizes.append(p.size)
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int32)
        index = np.concatenate(index_list).astype(np.int32)
        q = len(cliques)
        self.h.addRows(
            q, np.full(q, -inf), np.ones(q), int(index.size), starts, index, np.ones(index.size)
        )
        self.cliques.extend(cliques)
        self._clique_keys.update(tuple(c.tolist()) for c in cliques)
        self.rows_added += q

    def set_equality(self, equality: bool) -> None:
        """``1'x = S`` (``True``) or ``0 <= 1'x <= S``."""
        lower = float(self.robots) if equality else 0.0
        self.h.changeRowBounds(self.m, lower, float(self.robots))

    def set_weights(self, w: FloatArray) -> None:
        """Costs ``w`` (shape ``(k,)``) on ``x``; ``t`` keeps ``-1``."""
        self.cost = np.ascontiguousarray(w, dtype=np.float64)
        q = self.cols.size
        self.h.changeColsCost(q, np.arange(1, q + 1, dtype=np.int32), self.cost[self.cols])

    # -- solving ----------------------------------------------------------------------
    def _run(self, strategy: int) -> tuple[FloatArray, float]:
        h = self.h
        h.setOptionValue("simplex_strategy", strategy)
        h.run()
        self.solves += 1
        status = h.getModelStatus()
        if status != highspy.HighsModelStatus.kOptimal:
            if status == highspy.HighsModelStatus.kTimeLimit:
                warnings.warn("HiGHS LP hit its time limit", PlannerWarning, stacklevel=3)
            else:
                raise SolverError(f"HiGHS LP status {h.modelStatusToString(status)}")
        sol = h.getSolution()
        col = np.asarray(sol.col_value, dtype=np.float64)
        self._row_dual = np.asarray(sol.row_dual, dtype=np.float64)
        x = np.zeros(self.k)
        x[self.cols] = col[1:]
        return np.clip(x, 0.0, 1.0), float(col[0])

    def _price(self) -> IntArray:
        """Candidates outside the model with negative reduced cost (most negative first)."""
        y = self._row_dual
        m = self.m
        # column of x_j: -A[:, j] in the point rows, 1 in the sum row, 1 in its cliques
        dual_load = -(y[:m] @ self.A) + y[m]
        for r, clique in enumerate(self.cliques):
            yr = y[m + 1 + r]
            if yr != 0.0:
                dual_load[clique] += yr
        reduced = self.cost - dual_load
        reduced[self.cols] = np.inf
        enter = np.flatnonzero(reduced < -_PRICING_TOL * max(1.0, float(np.abs(y).max())))
        if enter.size > _MAX_ENTERING:
            enter = enter[np.argsort(reduced[enter], kind="stable")[:_MAX_ENTERING]]
        return np.sort(enter).astype(np.int64)

    def solve(self, strategy: int = _PRIMAL_SIMPLEX) -> tuple[FloatArray, float]:
        """Solve exactly over all candidates and all clique rows; return ``(x, t)``.

        ``x`` has shape ``(k,)`` (zero outside the working set).
        """
        x, t = self._run(strategy)
        while True:
            cliques = []
            if self.graph.num_pairs:
                cliques = [
                    c
                    for c in violated_cliques(x, self.graph, _VIOLATION_TOL)
                    if tuple(c.tolist()) not in self._clique_keys
                ]
            if cliques:
                self.add_cliques(cliques)
                x, t = self._run(_DUAL_SIMPLEX)
                continue
            enter = self._price()
            if enter.size:
                self.add_columns(enter)
                x, t = self._run(_PRIMAL_SIMPLEX)
                continue
            return x, t


def l1_highs(
    A: FloatArray,
    robots: int,
    graph: ConflictGraph,
    options: L1Options,
    *,
    equality: bool = True,
    start_columns: IntArray | None = None,
) -> L1Result:
    """LP relaxation, then iterated weighted l1, on one hot-started HiGHS model.

    Parameters
    ----------
    A
        Coverage, shape ``(m, k)``, no zero column.
    robots
        ``S <= k``.
    graph
        Conflicts over the ``k`` columns.
    options
        Heuristic parameters (see :mod:`planner.l1` for the weighting rule).
    equality
        ``1'x = S`` in the weighted iterations (else ``<= S``); the LP bound always uses
        ``<= S``.
    start_columns
        Candidates to have in the first model (a separated set of ``S`` keeps ``1'x = S``
        feasible on the working set).

    Returns
    -------
    L1Result
        Iterates over the ``k`` columns, bound, iteration count.

    Notes
    -----
    With ``scale_alpha`` a stalled non-Boolean iterate (``x`` unchanged) multiplies
    :math:`\\alpha_{\\mathrm{eff}}` by 4 and goes on (a continuation on the weight); with
    the literal :math:`\\alpha` the loop stops there, as the report's would.
    """
    start = time.perf_counter()
    model = HighsLP(A, robots, graph, options.time_limit_s, start_columns)
    x_lp, t_lp = model.solve(_DUAL_SIMPLEX)
    alpha_eff = effective_alpha(options, t_lp, robots, float(A.max(initial=0.0)))
    weighted = False

    def solve_weighted(w: FloatArray) -> FloatArray:
        nonlocal weighted
        if not weighted:  # the weighted iterations take 1'x = S (or <= S) from here on
            model.set_equality(equality)
            weighted = True
        model.set_weights(w)
        return model.solve(_PRIMAL_SIMPLEX)[0]

    x, iterations, boolean, alpha_eff = reweight(
        solve_weighted, x_lp, alpha_eff, options, options.boolean_tol
    )
    return L1Result(
        x=x,
        x_lp=x_lp,
        upper_bound=t_lp,
        iterations=iterations,
        boolean=boolean,
        alpha_effective=alpha_eff,
        lp_solves=model.solves,
        separation_rows=model.rows_added,
        seconds=time.perf_counter() - start,
    )
