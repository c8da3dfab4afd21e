r"""Swap local search on a lexicographic max-min objective, and a greedy constructor.

For a selection ``X`` (``S`` columns of ``A``, shape ``(m, k)``) the coverage is
``c = A[:, X].sum(1)`` (shape ``(m,)``) and the objective is the pair, compared
lexicographically,

.. math::

    f(X) = \Bigl(\min_p c_p,\ \ \tfrac1q \textstyle\sum_{\text{q lowest}} c_p\Bigr),
    \qquad q = \max(1, \lceil \text{low\_fraction} \cdot m \rceil):

the minimum first, then the mean of the lowest few percent of points. A pure max-min
swap stalls on plateaus (many swaps leave the minimum unchanged although they lift the
points just above it); the second term breaks those ties towards solutions from which
the minimum can rise later.

A 1-swap replaces one chosen guard ``j`` by an unchosen candidate ``i`` that conflicts
with none of the other chosen guards. For each ``j`` all replacements are evaluated at
once: upper bounds of both parts of ``f`` -- the minimum over the ``nl`` lowest points
of ``base = c - A[:, j]``, the mean over its ``q`` lowest (any ``q`` points bound the
mean of the ``q`` lowest from above) -- discard every candidate that cannot beat the
best swap found so far, and the exact coverage ``base + A[:, i]`` is computed only for
the rest. The best improving move over all ``j`` is applied;
the search stops when none improves ``f`` by more than ``tol``. It never returns a
selection worse than its start.

1-swap local optima of a max-min objective are often a few percent below the optimum
(the bottleneck point can only rise if two or three guards move together).
:func:`tabu_search` escapes them: over a pool of promising candidates (the best few of
every route point, the largest column sums, the LP support) it applies the best
admissible swap even when it is worse, forbids undoing recent swaps for a few
iterations, and keeps the best selection seen. ``solve`` runs the tabu search, then
:func:`swap_search` over all candidates, then :func:`pair_swap_search`: the tabu and 1-swap
optima it ends in are often improvable only by moving two guards at once (on the report's
parade, 2-swaps lift the worst steps from about 0.96 to above 0.99 of the MILP optimum).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner.errors import PlannerInputError
from planner.separation import ConflictGraph

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class LocalSearchOptions:
    """Parameters of :func:`swap_search`.

    Parameters
    ----------
    low_fraction
        Share of the route points in the tie-breaking mean (``q = ceil(low_fraction m)``).
    max_moves
        Cap on applied swaps.
    tol
        An improvement must exceed this (absolute, in coverage units).
    """

    low_fraction: float = 0.1
    max_moves: int = 500
    tol: float = 1e-9

    def __post_init__(self) -> None:
        if not (0 < self.low_fraction <= 1):
            raise PlannerInputError("low_fraction", f"must be in (0, 1], got {self.low_fraction}")
        if self.max_moves < 0:
            raise PlannerInputError("max_moves", f"must be >= 0, got {self.max_moves}")
        if not (self.tol >= 0):
            raise PlannerInputError("tol", f"must be >= 0, got {self.tol}")


@dataclass(frozen=True, eq=False)
class LocalSearchResult:
    """Outcome of :func:`swap_search`.

    Attributes
    ----------
    selected
        Sorted column indices, shape ``(S,)``.
    min_coverage, mean_low
        The two parts of the objective at ``selected``.
    moves
        Swaps applied.
    seconds
        Wall-clock time.
    """

    selected: IntArray
    min_coverage: float
    mean_low: float
    moves: int
    seconds: float


def low_count(m: int, low_fraction: float) -> int:
    """``q = max(1, ceil(low_fraction * m))`` (at most ``m``)."""
    return min(m, max(1, math.ceil(low_fraction * m - 1e-12)))


def objective(coverage: FloatArray, q: int) -> tuple[float, float]:
    """``(min c, mean of the q lowest c)`` for one coverage vector of shape ``(m,)``."""
    low = np.partition(coverage, q - 1)[:q] if q < coverage.size else coverage
    return float(coverage.min()), float(low.mean())


def _better(a: tuple[float, float], b: tuple[float, float], tol: float) -> bool:
    return a[0] > b[0] + tol or (a[0] >= b[0] - tol and a[1] > b[1] + tol)


def _best_of(new: FloatArray, q: int, tol: float) -> tuple[int, tuple[float, float]]:
    """Best row of ``new`` (``(r, m)``: one coverage vector per row) under ``f``."""
    mins = new.min(axis=1)
    top = float(mins.max())
    tied = np.flatnonzero(mins >= top - tol)
    if q >= new.shape[1]:
        lows = new[tied].mean(axis=1)
    elif q == 1:
        lows = mins[tied]
    else:
        lows = np.partition(new[tied], q - 1, axis=1)[:, :q].mean(axis=1)
    b = int(np.argmax(lows))
    row = int(tied[b])
    return row, (float(mins[row]), float(lows[b]))


def swap_search(
    A: FloatArray,
    selected: npt.ArrayLike,
    graph: ConflictGraph,
    options: LocalSearchOptions | None = None,
    candidates: IntArray | None = None,
) -> LocalSearchResult:
    """Best-improvement 1-swap search from ``selected`` (which must be separated).

    Parameters
    ----------
    A
        Coverage, shape ``(m, k)``.
    selected
        Start, ``S`` distinct separated column indices.
    graph
        Conflicts over the ``k`` columns.
    options
        Search parameters (defaults when ``None``).
    candidates
        Columns allowed to swap in (default: all ``k``).

    Returns
    -------
    LocalSearchResult
        A separated selection with ``f`` at least that of the start.
    """
    opts = options if options is not None else LocalSearchOptions()
    start = time.perf_counter()
    m, k = A.shape
    q = low_count(m, opts.low_fraction)
    tol = opts.tol
    sel = np.asarray(selected, dtype=np.int64).copy()
    chosen = np.zeros(k, dtype=bool)
    chosen[sel] = True
    allowed_in = np.zeros(k, dtype=bool)
    if candidates is None:
        allowed_in[:] = True
    else:
        allowed_in[np.asarray(candidates, dtype=np.int64)] = True
    counts = graph.conflict_counts(sel)
    c = A[:, sel].sum(axis=1)
    current = objective(c, q)
    nl = min(m, max(2 * q, 12))
    moves = 0
    while moves < opts.max_moves:
        best = current
        move: tuple[int, int] | None = None
        for s in range(sel.size):
            j = int(sel[s])
            base = c - A[:, j]
            cnt = counts.copy()
            cnt[graph.neighbours(j)] -= 1
            free = (cnt == 0) & ~chosen & allowed_in
            # upper bounds of the key for every candidate at once: the minimum over the nl
            # lowest points of base, the mean over its q lowest (any q points bound the
            # mean of the q lowest from above)
            low = np.argpartition(base, nl - 1)[:nl] if nl < m else np.arange(m)
            ub_min = (base[low][:, None] + A[low]).min(axis=0)  # (k,)
            qlow = low[np.argsort(base[low], kind="stable")[:q]]
            ub_low = base[qlow].mean() + A[qlow].mean(axis=0)
            promising = free & (
                (ub_min > best[0] + tol) | ((ub_min >= best[0] - tol) & (ub_low > best[1] + tol))
            )
            cand = np.flatnonzero(promising)
            if cand.size == 0:
                continue
            new = (base[:, None] + A[:, cand]).T  # (r, m) exact coverage after the swap
            col, key = _best_of(new, q, tol)
            if _better(key, best, tol):
                best = key
                move = (s, int(cand[col]))
        if move is None:
            break
        s, i = move
        j = int(sel[s])
        c = c - A[:, j] + A[:, i]
        counts[graph.neighbours(j)] -= 1
        counts[graph.neighbours(i)] += 1
        chosen[j] = False
        chosen[i] = True
        sel[s] = i
        current = objective(c, q)
        moves += 1
    out = np.sort(sel)
    return LocalSearchResult(
        selected=out,
        min_coverage=current[0],
        mean_low=current[1],
        moves=moves,
        seconds=time.perf_counter() - start,
    )


def greedy_fill(
    A: FloatArray,
    selected: npt.ArrayLike,
    graph: ConflictGraph,
    robots: int,
    low_fraction: float = 0.1,
    tol: float = 1e-9,
) -> IntArray:
    """Add guards one at a time, each the separated candidate that maximizes ``f``.

    Parameters
    ----------
    A
        Coverage, shape ``(m, k)``.
    selected
        Already chosen (separated) columns, possibly empty.
    graph
        Conflicts over the ``k`` columns.
    robots
        Target size ``S``.
    low_fraction, tol
        As in :class:`LocalSearchOptions`.

    Returns
    -------
    numpy.ndarray
        Chosen columns in pick order (the start first); fewer than ``S`` only when no
        separated candidate is left.
    """
    m, k = A.shape
    q = low_count(m, low_fraction)
    sel = [int(v) for v in np.asarray(selected, dtype=np.int64).ravel()]
    blocked = np.zeros(k, dtype=bool)
    for j in sel:
        blocked[j] = True
        blocked[graph.neighbours(j)] = True
    AT = np.ascontiguousarray(A.T)
    c = AT[sel].sum(axis=0) if sel else np.zeros(m)
    while len(sel) < robots:
        cand = np.flatnonzero(~blocked)
        if cand.size == 0:
            break
        col, _ = _best_of(AT[cand] + c, q, tol)
        i = int(cand[col])
        sel.append(i)
        c = c + AT[i]
        blocked[i] = True
        blocked[graph.neighbours(i)] = True
    return np.asarray(sel, dtype=np.int64)


@dataclass(frozen=True)
class TabuOptions:
    """Parameters of :func:`tabu_search`.

    Parameters
    ----------
    iterations
        Cap on swaps made (the best admissible one each time, improving or not);
        ``None`` means ``clip(1200 // S, 60, 300)`` -- one iteration costs about ``S P``
        evaluations, so small teams get more of them for the same time.
    patience
        Stop after this many swaps without a new best; ``None`` means half the cap.
    tenure_in
        A guard removed at iteration ``l`` may not come back before ``l + tenure_in``.
    tenure_out
        A guard added at iteration ``l`` may not leave before ``l + tenure_out``; ``None``
        means ``max(1, S // 3)``.
    per_point, top_colsum
        The pool: the ``per_point`` best candidates of every route point, the
        ``top_colsum`` candidates of largest column sum, the LP support and the start.
    low_rows
        Route points used for the upper bound that orders the exact evaluations.
    low_fraction, tol
        As in :class:`LocalSearchOptions`.
    """

    iterations: int | None = None
    patience: int | None = None
    tenure_in: int = 10
    tenure_out: int | None = None
    per_point: int = 3
    top_colsum: int = 32
    low_rows: int = 8
    low_fraction: float = 0.1
    tol: float = 1e-9

    def __post_init__(self) -> None:
        if self.iterations is not None and self.iterations < 0:
            raise PlannerInputError("iterations", f"must be >= 0, got {self.iterations}")
        if self.patience is not None and self.patience < 1:
            raise PlannerInputError("patience", f"must be >= 1, got {self.patience}")

        if self.tenure_in < 0:
            raise PlannerInputError("tenure_in", f"must be >= 0, got {self.tenure_in}")
        if self.tenure_out is not None and self.tenure_out < 0:
            raise PlannerInputError("tenure_out", f"must be >= 0, got {self.tenure_out}")
        if self.per_point < 0 or self.top_colsum < 0:
            raise PlannerInputError("per_point", "per_point and top_colsum must be >= 0")
        if self.low_rows < 1:
            raise PlannerInputError("low_rows", f"must be >= 1, got {self.low_rows}")
        if not (0 < self.low_fraction <= 1):
            raise PlannerInputError("low_fraction", f"must be in (0, 1], got {self.low_fraction}")

    def budget(self, robots: int) -> tuple[int, int]:
        """``(iterations, patience)`` for a team of ``robots``."""
        cap = self.iterations
        if cap is None:
            cap = int(np.clip(1200 // max(robots, 1), 60, 300))
        patience = self.patience if self.patience is not None else max(1, cap // 2)
        return cap, patience


def tabu_pool(A: FloatArray, options: TabuOptions, extra: npt.ArrayLike | None = None) -> IntArray:
    """The candidate pool of :func:`tabu_search` (sorted column indices over ``k``)."""
    k = A.shape[1]
    parts = [np.asarray(extra if extra is not None else [], dtype=np.int64)]
    c = min(options.per_point, k)
    if c > 0:
        parts.append(np.argpartition(-A, c - 1, axis=1)[:, :c].ravel().astype(np.int64))
    t = min(options.top_colsum, k)
    if t > 0:
        parts.append(np.argpartition(-A.sum(axis=0), t - 1)[:t].astype(np.int64))
    return np.unique(np.concatenate(parts))


def tabu_search(
    A: FloatArray,
    start: npt.ArrayLike,
    graph: ConflictGraph,
    pool: npt.ArrayLike,
    options: TabuOptions | None = None,
) -> LocalSearchResult:
    r"""Tabu search with 1-swaps over a candidate pool, on the lexicographic objective.

    Each iteration applies the best admissible swap -- improving or not -- where a swap
    is admissible when it keeps the separation and is not tabu (the guard going in left
    less than ``tenure_in`` iterations ago, or the guard going out came in less than
    ``tenure_out`` ago), unless it beats the best minimum found (aspiration). The best
    selection seen is returned, so the result is never worse than ``start``.

    The ``S x P`` swap values are not all computed over the ``m`` points: an upper
    bound :math:`\min_{p \in L} (c_p - a_{jp} + a_{ip})` over the ``low_rows`` lowest
    points ``L`` orders the swaps, and exact values are computed best-bound first until
    no unevaluated bound can reach the best exact minimum (exact result, a few dozen
    full evaluations per iteration).

    Parameters
    ----------
    A
        Coverage, shape ``(m, k)``.
    start
        Separated selection of ``S`` columns.
    graph
        Conflicts over the ``k`` columns.
    pool
        Candidate columns (``start`` is added).
    options
        Parameters (defaults when ``None``).

    Returns
    -------
    LocalSearchResult
        The best selection visited (column indices over ``k``).
    """
    opts = options if options is not None else TabuOptions()
    t0 = time.perf_counter()
    m = A.shape[0]
    q = low_count(m, opts.low_fraction)
    tol = opts.tol
    st = np.asarray(start, dtype=np.int64)
    pool_idx = np.union1d(np.asarray(pool, dtype=np.int64), st)
    P = pool_idx.size
    S = st.size
    AT = np.ascontiguousarray(A[:, pool_idx].T)  # (P, m)
    sub = graph.subgraph(pool_idx)
    adj = np.zeros((P, P), dtype=np.int64)
    if sub.num_pairs:
        adj[sub.pairs[:, 0], sub.pairs[:, 1]] = 1
        adj[sub.pairs[:, 1], sub.pairs[:, 0]] = 1
    sel = np.searchsorted(pool_idx, st)
    in_sel = np.zeros(P, dtype=bool)
    in_sel[sel] = True
    c = AT[sel].sum(axis=0)
    best = objective(c, q)
    best_sel = sel.copy()
    tenure_out = opts.tenure_out if opts.tenure_out is not None else max(1, S // 3)
    removed_at = np.full(P, -(10**9), dtype=np.int64)
    added_at = np.full(P, -(10**9), dtype=np.int64)
    nl = min(opts.low_rows, m)
    moves = 0
    Ap = np.ascontiguousarray(AT.T)  # (m, P): reductions over points run on axis 0
    adj_sel = adj[sel]  # (S, P) conflicts of each chosen guard
    cnt = adj_sel.sum(axis=0)  # (P,) chosen guards each candidate conflicts with
    rows_all = np.arange(m)
    last_best = 0
    cap, patience = opts.budget(S)
    for it in range(cap):
        if it - last_best >= patience:
            break
        ok = ((cnt[None, :] - adj_sel) == 0) & ~in_sel[None, :]
        low = np.argpartition(c, nl - 1)[:nl] if nl < m else rows_all
        base = c[:, None] - Ap[:, sel]  # (m, S)
        ub = (base[low][:, :, None] + Ap[low][:, None, :]).min(axis=0)  # (S, P) >= exact
        tabu = ((it - removed_at)[None, :] < opts.tenure_in) | (
            (it - added_at[sel])[:, None] < tenure_out
        )
        admissible = ok & (~tabu | (ub > best[0] + tol))
        flat = np.flatnonzero(admissible.ravel())
        if flat.size == 0:
            break
        ubf = ub.ravel()[flat]
        if flat.size > 64:
            head = np.argpartition(-ubf, 63)[:64]
            rest = np.ones(flat.size, dtype=bool)
            rest[head] = False
            rest_max = float(ubf[rest].max())
        else:
            head = np.arange(flat.size)
            rest_max = -np.inf
        cand = flat[head]
        js, is_ = np.divmod(cand, P)
        vals = (base[:, js] + Ap[:, is_]).min(axis=0)
        # a tabu swap is admissible only by aspiration on its exact value
        keep = ~tabu[js, is_] | (vals > best[0] + tol)
        top = float(vals[keep].max()) if keep.any() else -np.inf
        if rest_max >= top - tol:  # rare: the bound does not settle it, evaluate all
            js, is_ = np.divmod(flat, P)
            vals = (base[:, js] + Ap[:, is_]).min(axis=0)
            keep = ~tabu[js, is_] | (vals > best[0] + tol)
            if not keep.any():
                break
            top = float(vals[keep].max())
        tied = keep & (vals >= top - tol)
        js, is_ = js[tied], is_[tied]
        _, lows = _keys((base[:, js] + Ap[:, is_]).T, q)
        b = int(np.argmax(lows))
        j, i = int(js[b]), int(is_[b])
        out = int(sel[j])
        c = c - AT[out] + AT[i]
        cnt += adj[i] - adj[out]
        adj_sel[j] = adj[i]
        in_sel[out] = False
        in_sel[i] = True
        sel[j] = i
        removed_at[out] = it
        added_at[i] = it
        moves += 1
        cur = (top, float(lows[b]))
        if _better(cur, best, tol):
            best = cur
            best_sel = sel.copy()
            last_best = it + 1
    return LocalSearchResult(
        selected=np.sort(pool_idx[best_sel]),
        min_coverage=best[0],
        mean_low=best[1],
        moves=moves,
        seconds=time.perf_counter() - t0,
    )


def _keys(new: FloatArray, q: int) -> tuple[FloatArray, FloatArray]:
    """``(min, low mean)`` along the last axis of ``new`` (``(..., m)``)."""
    mins = new.min(axis=-1)
    if q >= new.shape[-1]:
        return mins, new.mean(axis=-1)
    if q == 1:
        return mins, mins
    return mins, np.partition(new, q - 1, axis=-1)[..., :q].mean(axis=-1)


@dataclass(frozen=True)
class PairSwapOptions:
    """Parameters of :func:`pair_swap_search`.

    Parameters
    ----------
    first_in
        The first guard going in is one of the ``first_in`` pool candidates that cover
        the current bottleneck point best (the minimum cannot rise otherwise).
    rounds
        Cap on applied 2-swaps.
    max_pairs
        Pairs of chosen guards tried per 2-swap, best bound first (all ``S(S-1)/2`` up
        to ``S = 12``; caps the cost of large teams, whose 1-swap optima are rarely stuck).
    tol
        An improvement of the minimum must exceed this.
    """

    first_in: int = 16
    rounds: int = 8
    max_pairs: int = 66
    tol: float = 1e-9

    def __post_init__(self) -> None:
        if self.first_in < 1:
            raise PlannerInputError("first_in", f"must be >= 1, got {self.first_in}")
        if self.rounds < 0:
            raise PlannerInputError("rounds", f"must be >= 0, got {self.rounds}")
        if self.max_pairs < 1:
            raise PlannerInputError("max_pairs", f"must be >= 1, got {self.max_pairs}")


def pair_swap_search(
    A: FloatArray,
    selected: npt.ArrayLike,
    graph: ConflictGraph,
    pool: npt.ArrayLike,
    options: PairSwapOptions | None = None,
) -> LocalSearchResult:
    r"""Best-improvement 2-swaps on the minimum, restricted to the bottleneck point.

    1-swap and tabu local optima of a max-min objective are often 2-swap improvable: two
    guards must move together to lift the lowest point without dropping another one.
    For every pair of chosen guards ``(a, b)`` and every pair of pool candidates
    ``(i1, i2)`` -- ``i1`` among the ``first_in`` that cover the lowest point ``p*`` best
    (any improving move raises ``p*``, so some guard going in must cover it; a pair
    whose better ``p*`` guard is not among them is missed, hence "restricted") -- that
    keeps the separation, the exact new minimum is computed; the best move that raises
    the minimum by more than ``tol`` is applied. Only strict improvements of the minimum
    are accepted, so the result is never worse than the start (use :func:`swap_search`
    afterwards for the tie-breaking term).

    Parameters
    ----------
    A
        Coverage, shape ``(m, k)``.
    selected
        Separated start, ``S`` columns (``S >= 2`` for any move).
    graph
        Conflicts over the ``k`` columns.
    pool
        Candidate columns allowed to go in.
    options
        Parameters (defaults when ``None``).

    Returns
    -------
    LocalSearchResult
        Sorted selection over the ``k`` columns, its objective, the 2-swaps applied.
    """
    opts = options if options is not None else PairSwapOptions()
    t0 = time.perf_counter()
    m = A.shape[0]
    q = low_count(m, 0.1)
    sel = np.sort(np.asarray(selected, dtype=np.int64))
    pool_idx = np.setdiff1d(np.asarray(pool, dtype=np.int64), sel)
    P = pool_idx.size
    S = sel.size
    moves = 0
    if S >= 2 and P >= 2:
        AT = np.ascontiguousarray(A[:, pool_idx].T)  # (P, m)
        sub = graph.subgraph(pool_idx)
        adj = np.zeros((P, P), dtype=bool)
        if sub.num_pairs:
            adj[sub.pairs[:, 0], sub.pairs[:, 1]] = True
            adj[sub.pairs[:, 1], sub.pairs[:, 0]] = True
        np.fill_diagonal(adj, True)  # the same candidate twice is not a pair
        # conflicts of each chosen guard with each pool candidate, (S, P)
        conf = np.zeros((S, P), dtype=np.int64)
        pos = {int(v): r for r, v in enumerate(sel)}
        cnt = graph.conflict_counts(sel)
        for j in sel:
            nb = graph.neighbours(int(j))
            hit = np.searchsorted(pool_idx, nb)
            ok = (hit < P) & (pool_idx[np.minimum(hit, P - 1)] == nb)
            conf[pos[int(j)], hit[ok]] = 1
        cnt_pool = cnt[pool_idx]
        c = A[:, sel].sum(axis=1)
        while moves < opts.rounds:
            move = _best_pair_move(A, AT, c, sel, cnt_pool, conf, adj, opts)
            if move is None:
                break
            a, b, i1, i2 = move
            for r, i in ((a, i1), (b, i2)):
                j = int(sel[r])
                c = c - A[:, j] + AT[i]
                cnt_pool -= conf[r]
                conf[r] = adj[i]  # its conflicts, itself included (not free while chosen)
                cnt_pool += conf[r]
                sel[r] = pool_idx[i]
            moves += 1
    out = np.sort(sel)
    mn, low_mean = objective(A[:, out].sum(axis=1), q)
    return LocalSearchResult(
        selected=out,
        min_coverage=mn,
        mean_low=low_mean,
        moves=moves,
        seconds=time.perf_counter() - t0,
    )


def _best_pair_move(
    A: FloatArray,
    AT: FloatArray,
    c: FloatArray,
    sel: IntArray,
    cnt_pool: IntArray,
    conf: IntArray,
    adj: BoolArray,
    opts: PairSwapOptions,
) -> tuple[int, int, int, int] | None:
    """The best 2-swap of one :func:`pair_swap_search` round, or ``None``.

    Every pair of chosen guards ``(a, b)`` (best bound first, at most ``max_pairs``) is
    bounded at once rather than one pair at a time: the per-pair work is a few dozen tiny
    array operations, so one batched pass over all pairs is several times faster. The
    answer is the one of the pair-by-pair scan -- pairs in bound order, the first strictly
    better move (by more than ``tol``) of each, the last such record kept -- which is
    replayed on the batched values.

    Parameters
    ----------
    A
        Coverage, shape ``(m, k)``.
    AT
        ``(P, m)`` the pool's columns of ``A``, row by row.
    c
        ``(m,)`` coverage of ``sel``.
    sel
        ``(S,)`` chosen columns over ``k``.
    cnt_pool
        ``(P,)`` chosen guards each pool candidate conflicts with (a chosen one counts
        itself).
    conf
        ``(S, P)`` conflicts of each chosen guard with the pool (itself included).
    adj
        ``(P, P)`` pool conflicts, diagonal set.
    opts
        Search parameters.

    Returns
    -------
    ``(a, b, i1, i2)`` or ``None``
        Replace ``sel[a]`` by pool candidate ``i1`` and ``sel[b]`` by ``i2``.
    """
    m = A.shape[0]
    S = sel.size
    tol = opts.tol
    best = float(c.min())
    pstar = int(np.argmin(c))
    nl = min(m, 8)
    low = np.argpartition(c, nl - 1)[:nl] if nl < m else np.arange(m)
    AT_low = np.ascontiguousarray(AT[:, low])  # (P, nl)
    # a bound for every out pair at once: each point gains at most the sum of the two
    # largest pool values there
    two_top = -np.partition(-AT_low, 1, axis=0)[:2].sum(axis=0)  # (nl,)
    A_sel = A[np.ix_(low, sel)].T  # (S, nl)
    pair_ub = (c[low] + two_top - A_sel[:, None, :] - A_sel[None, :, :]).min(axis=2)
    ia, ib = np.triu_indices(S, 1)
    bounds = pair_ub[ia, ib]
    order = np.argsort(-bounds, kind="stable")[: opts.max_pairs]
    # bounds are sorted, so the pairs that can beat the minimum are a prefix
    live = order[bounds[order] > best + tol]
    T = live.size
    if T == 0:
        return None
    a_l, b_l = ia[live], ib[live]
    # pool candidates free to go in once a and b are out, (T, P)
    free = (cnt_pool[None, :] - conf[a_l] - conf[b_l]) == 0
    # i1: the first_in free candidates that cover the bottleneck point best (stable order)
    by_p = np.argsort(-AT[:, pstar], kind="stable")
    free_sorted = free[:, by_p]
    rank = np.cumsum(free_sorted, axis=1)
    tt, cc = np.nonzero(free_sorted & (rank <= opts.first_in))
    K = min(opts.first_in, AT.shape[0])
    first = np.zeros((T, K), dtype=np.intp)
    has = np.zeros((T, K), dtype=bool)
    first[tt, rank[tt, cc] - 1] = by_p[cc]
    has[tt, rank[tt, cc] - 1] = True
    base = c[None, :] - A[:, sel[a_l]].T - A[:, sel[b_l]].T  # (T, m)
    part = base[:, low][:, None, :] + AT_low[first]  # (T, K, nl)
    # upper bound of the new minimum over the nl lowest points, (T, K, P), a running
    # minimum over the points (exact, so the same values as a min over the last axis)
    ub = part[:, :, None, 0] + AT_low[None, None, :, 0]
    for r in range(1, nl):
        np.minimum(ub, part[:, :, None, r] + AT_low[None, None, :, r], out=ub)
    ub[~(has[:, :, None] & free[:, None, :]) | adj[first]] = -np.inf
    tt, r1s, i2s = np.nonzero(ub > best + tol)
    if tt.size == 0:
        return None
    i1s = first[tt, r1s]
    vals = (base[tt] + AT[i1s] + AT[i2s]).min(axis=1)
    # replay the pair-by-pair scan: per pair its first best move, records kept in order
    cuts = np.flatnonzero(np.diff(tt)) + 1
    heads = np.concatenate(([0], cuts))
    tops = heads + np.array([int(np.argmax(v)) for v in np.split(vals, cuts)], dtype=np.intp)
    move: tuple[int, int, int, int] | None = None
    for h in tops.tolist():
        t = int(tt[h])
        if bounds[live[t]] <= best + tol:
            break
        if vals[h] > best + tol:
            best = float(vals[h])
            move = (int(a_l[t]), int(b_l[t]), int(i1s[h]), int(i2s[h]))
    return move
