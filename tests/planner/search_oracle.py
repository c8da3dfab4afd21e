"""Slow, straightforward references of the local searches (tests only).

:func:`pair_swap_reference` is the pair-by-pair version of
:func:`planner.local_search.pair_swap_search`, which bounds all pairs of chosen guards in one
batch; the two must make the same moves.
"""

from __future__ import annotations

import time

import numpy as np
import numpy.typing as npt

from planner.local_search import (
    LocalSearchResult,
    PairSwapOptions,
    low_count,
    objective,
)
from planner.separation import ConflictGraph

FloatArray = npt.NDArray[np.float64]


def pair_swap_reference(
    A: FloatArray,
    selected: npt.ArrayLike,
    graph: ConflictGraph,
    pool: npt.ArrayLike,
    options: PairSwapOptions | None = None,
) -> LocalSearchResult:
    """The pair-by-pair 2-swap scan that :func:`planner.local_search.pair_swap_search`
    batches: the same moves, one pair of chosen guards at a time."""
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
        nl = min(m, 8)
        while moves < opts.rounds:
            best = float(c.min())
            pstar = int(np.argmin(c))
            low = np.argpartition(c, nl - 1)[:nl] if nl < m else np.arange(m)
            AT_low = np.ascontiguousarray(AT[:, low])  # (P, nl)
            move: tuple[int, int, int, int] | None = None
            # a bound for every out pair at once: each point gains at most the sum of the two
            # largest pool values there; pairs are scanned best bound first
            two_top = -np.partition(-AT_low, 1, axis=0)[:2].sum(axis=0)  # (nl,)
            A_sel = A[np.ix_(low, sel)].T  # (S, nl)
            pair_ub = (c[low] + two_top - A_sel[:, None, :] - A_sel[None, :, :]).min(axis=2)
            ia, ib = np.triu_indices(S, 1)
            bounds = pair_ub[ia, ib]
            for t in np.argsort(-bounds, kind="stable")[: opts.max_pairs]:
                if bounds[t] <= best + opts.tol:
                    break
                a, b = int(ia[t]), int(ib[t])
                f = np.flatnonzero((cnt_pool - conf[a] - conf[b]) == 0)
                if f.size < 2:
                    continue
                first = f[np.argsort(-AT[f, pstar], kind="stable")[: opts.first_in]]
                base = c - A[:, sel[a]] - A[:, sel[b]]
                # upper bound of the new minimum over the nl lowest points, (K, F)
                part = base[low][None, :] + AT_low[first]
                ub = (part[:, None, :] + AT_low[f][None, :, :]).min(axis=2)
                ub[adj[np.ix_(first, f)]] = -np.inf
                r1s, r2s = np.nonzero(ub > best + opts.tol)
                if r1s.size == 0:
                    continue
                i1s, i2s = first[r1s], f[r2s]
                vals = (base[None, :] + AT[i1s] + AT[i2s]).min(axis=1)
                top = int(np.argmax(vals))
                if vals[top] > best + opts.tol:
                    best = float(vals[top])
                    move = (a, b, int(i1s[top]), int(i2s[top]))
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
