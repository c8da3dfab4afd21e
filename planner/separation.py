"""Minimum separation between chosen guards: conflict pairs and separated greedy picks.

Two candidates *conflict* when they are closer than the minimum separation ``d``
(strictly: ``||g_i - g_j|| < d``; guards exactly ``d`` apart are allowed). A selection
``x in {0,1}^n`` respects the separation when ``x_i + x_j <= 1`` for every conflicting
pair ``(i, j)``; every solver in :mod:`planner` enforces this.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from planner.errors import PlannerInputError

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Slack of the closed-neighbourhood screen of :func:`violated_cliques`, far above the
#: rounding error of a sum of a few dozen values in ``[0, 1]``.
_SCREEN_MARGIN = 1e-12


def conflict_pairs(guards: npt.ArrayLike, min_separation_m: float) -> IntArray:
    """Return every pair of candidates closer than ``min_separation_m``.

    Parameters
    ----------
    guards
        Candidate positions, shape ``(n, 2)``, ENU metres.
    min_separation_m
        Minimum distance ``d >= 0`` between two chosen guards. ``0`` gives no pairs.

    Returns
    -------
    numpy.ndarray
        Shape ``(P, 2)``, ``int64``, rows ``(i, j)`` with ``i < j`` and
        ``||g_i - g_j|| < d``, sorted lexicographically (deterministic).
    """
    g = np.asarray(guards, dtype=np.float64)
    if g.ndim != 2 or g.shape[1] != 2:
        raise PlannerInputError("guards", f"must have shape (n, 2), got {g.shape}")
    if not np.all(np.isfinite(g)):
        raise PlannerInputError("guards", "must be finite")
    if not np.isfinite(min_separation_m) or min_separation_m < 0:
        raise PlannerInputError(
            "min_separation_m", f"must be finite and >= 0, got {min_separation_m}"
        )
    if min_separation_m == 0 or g.shape[0] < 2:
        return np.zeros((0, 2), dtype=np.int64)
    tree = cKDTree(g)
    pairs = tree.query_pairs(r=float(min_separation_m), output_type="ndarray").astype(np.int64)
    if pairs.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    d = np.linalg.norm(g[pairs[:, 0]] - g[pairs[:, 1]], axis=1)
    pairs = pairs[d < min_separation_m]
    pairs = np.sort(pairs, axis=1)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return np.ascontiguousarray(pairs[order])


@dataclass(frozen=True, eq=False)
class ConflictGraph:
    """Symmetric conflict adjacency over ``n`` candidates, as CSR neighbour lists.

    Parameters
    ----------
    n
        Number of candidates.
    pairs
        Conflict pairs, shape ``(P, 2)`` (see :func:`conflict_pairs`).

    Attributes
    ----------
    indptr, indices
        CSR structure: the neighbours of ``i`` are ``indices[indptr[i]:indptr[i + 1]]``.
    """

    n: int
    pairs: IntArray
    indptr: IntArray = field(init=False, repr=False)
    indices: IntArray = field(init=False, repr=False)
    #: ``pairs`` are unique, ``i < j`` and sorted: then they can be read off the CSR.
    _canonical: bool = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.n < 0:
            raise PlannerInputError("n", "must be >= 0")
        p = np.asarray(self.pairs, dtype=np.int64).reshape(-1, 2)
        if p.size and (p.min() < 0 or p.max() >= self.n):
            raise PlannerInputError("pairs", "indices out of range")
        rows = np.concatenate([p[:, 0], p[:, 1]])
        cols = np.concatenate([p[:, 1], p[:, 0]])
        adj = csr_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(self.n, self.n))
        adj.sort_indices()
        object.__setattr__(self, "pairs", p)
        object.__setattr__(self, "indptr", adj.indptr.astype(np.int64))
        object.__setattr__(self, "indices", adj.indices.astype(np.int64))
        object.__setattr__(self, "_canonical", _is_canonical(p))

    @classmethod
    def _from_csr(
        cls, n: int, pairs: IntArray, indptr: IntArray, indices: IntArray, canonical: bool
    ) -> ConflictGraph:
        """A graph from parts already consistent with each other (no checks, no scipy)."""
        graph = object.__new__(cls)
        for name, value in (
            ("n", n),
            ("pairs", pairs),
            ("indptr", indptr),
            ("indices", indices),
            ("_canonical", canonical),
        ):
            object.__setattr__(graph, name, value)
        return graph

    @classmethod
    def empty(cls, n: int) -> ConflictGraph:
        """A graph over ``n`` candidates with no conflicts."""
        return cls(n, np.zeros((0, 2), dtype=np.int64))

    @property
    def num_pairs(self) -> int:
        """Number of conflicting pairs ``P``."""
        return int(self.pairs.shape[0])

    def neighbours(self, i: int) -> IntArray:
        """Candidates conflicting with ``i`` (sorted)."""
        return self.indices[self.indptr[i] : self.indptr[i + 1]]

    def conflict_counts(self, selected: npt.ArrayLike) -> IntArray:
        """For every candidate, how many of ``selected`` it conflicts with; shape ``(n,)``."""
        counts = np.zeros(self.n, dtype=np.int64)
        for j in np.asarray(selected, dtype=np.int64).ravel():
            np.add.at(counts, self.neighbours(int(j)), 1)
        return counts

    def is_separated(self, selected: npt.ArrayLike) -> bool:
        """Whether no two of ``selected`` conflict."""
        sel = np.asarray(selected, dtype=np.int64).ravel()
        if self.num_pairs == 0 or sel.size < 2:
            return True
        mask = np.zeros(self.n, dtype=bool)
        mask[sel] = True
        return not bool(np.any(mask[self.pairs[:, 0]] & mask[self.pairs[:, 1]]))

    def subgraph(self, keep: npt.ArrayLike) -> ConflictGraph:
        """The graph induced on ``keep`` (sorted indices), renumbered ``0..len(keep)-1``.

        The solver takes a few subgraphs a step (allowed candidates, non-zero columns,
        search pools), so the induced CSR is cut from this one -- only the kept rows are
        read -- instead of being rebuilt from the pairs through scipy.
        """
        k = np.asarray(keep, dtype=np.int64).ravel()
        pos = np.full(self.n, -1, dtype=np.int64)
        pos[k] = np.arange(k.size)
        if k.size > 1 and not bool(np.all(k[1:] > k[:-1])):  # not sorted: the slow path
            p = pos[self.pairs]
            p = p[(p[:, 0] >= 0) & (p[:, 1] >= 0)] if p.size else p.reshape(0, 2)
            return ConflictGraph(int(k.size), p)
        rows, cols = self._induced_entries(k, pos)
        indptr = np.zeros(k.size + 1, dtype=np.int64)
        np.cumsum(np.bincount(rows, minlength=k.size), out=indptr[1:])
        if self._canonical:
            # canonical pairs are the CSR's entries above the diagonal, in row-major order
            upper = rows < cols
            pairs = np.ascontiguousarray(np.stack([rows[upper], cols[upper]], axis=1))
        else:
            p = pos[self.pairs]
            pairs = p[(p[:, 0] >= 0) & (p[:, 1] >= 0)] if p.size else p.reshape(0, 2)
        return ConflictGraph._from_csr(int(k.size), pairs, indptr, cols, self._canonical)

    def _induced_entries(self, k: IntArray, pos: IntArray) -> tuple[IntArray, IntArray]:
        """``(rows, cols)`` of the CSR entries between members of ``k`` (sorted), renumbered
        by ``pos``, in row-major order with sorted columns."""
        starts = self.indptr[k]
        lens = self.indptr[k + 1] - starts
        entry = np.repeat(starts - np.cumsum(lens) + lens, lens) + np.arange(int(lens.sum()))
        cols = pos[self.indices[entry]]
        rows = np.repeat(np.arange(k.size, dtype=np.int64), lens)
        inside = cols >= 0
        return rows[inside], cols[inside]


def _is_canonical(pairs: IntArray) -> bool:
    """Whether ``pairs`` (``(P, 2)``) are unique, ``i < j``, and sorted lexicographically."""
    if pairs.shape[0] == 0:
        return True
    i, j = pairs[:, 0], pairs[:, 1]
    rising = (i[1:] > i[:-1]) | ((i[1:] == i[:-1]) & (j[1:] > j[:-1]))
    return bool(np.all(i < j) and np.all(rising))


def conflict_graph(guards: npt.ArrayLike, min_separation_m: float) -> ConflictGraph:
    """The :class:`ConflictGraph` of ``guards`` (``(n, 2)``) at ``min_separation_m``.

    Candidates are usually fixed across the steps of a parade: build this once and pass
    it to :func:`planner.solve.solve` as ``conflicts=`` to skip the k-d tree each step.
    """
    g = np.asarray(guards, dtype=np.float64)
    pairs = conflict_pairs(g, min_separation_m)
    return ConflictGraph(int(g.shape[0]), pairs)


def greedy_separated(
    order: npt.ArrayLike,
    graph: ConflictGraph,
    count: int,
    start: npt.ArrayLike | None = None,
) -> IntArray:
    """Pick candidates in ``order``, skipping any that conflicts with one already picked.

    Parameters
    ----------
    order
        Candidate indices in preference order, shape ``(q,)``.
    graph
        Conflict graph over all ``n`` candidates.
    count
        Stop once this many are picked (``start`` included).
    start
        Already-picked candidates (assumed separated), kept first.

    Returns
    -------
    numpy.ndarray
        The picked indices in pick order, at most ``count`` of them (fewer when ``order``
        runs out of separated candidates).
    """
    blocked = np.zeros(graph.n, dtype=bool)
    picked: list[int] = []
    for j in np.asarray(start if start is not None else [], dtype=np.int64).ravel():
        picked.append(int(j))
        blocked[j] = True
        blocked[graph.neighbours(int(j))] = True
    for i in np.asarray(order, dtype=np.int64).ravel():
        if len(picked) >= count:
            break
        if blocked[i]:
            continue
        picked.append(int(i))
        blocked[i] = True
        blocked[graph.neighbours(int(i))] = True
    return np.asarray(picked, dtype=np.int64)


def min_degree_order(graph: ConflictGraph) -> IntArray:
    """Candidates by increasing conflict degree (ties by index): a good greedy order for
    finding many mutually separated candidates."""
    degree = np.diff(graph.indptr)
    return np.argsort(degree, kind="stable").astype(np.int64)


def _extend_clique(members: list[int], graph: ConflictGraph, score: FloatArray) -> IntArray:
    """Grow a clique to a maximal one, adding common neighbours by decreasing ``score``."""
    common = graph.neighbours(members[0])
    for j in members[1:]:
        common = np.intersect1d(common, graph.neighbours(j), assume_unique=True)
    clique = list(members)
    while common.size:
        best = int(common[np.argmax(score[common])])
        clique.append(best)
        common = np.intersect1d(common, graph.neighbours(best), assume_unique=True)
    return np.sort(np.asarray(clique, dtype=np.int64))


def violated_cliques(x: FloatArray, graph: ConflictGraph, tol: float = 1e-9) -> list[IntArray]:
    """Clique inequalities :math:`\\sum_{i \\in Q} x_i \\le 1` that ``x`` violates.

    Every set of mutually conflicting candidates ``Q`` (a clique of the conflict graph)
    holds at most one guard. The maximal cliques of the graph induced on the support of
    ``x`` are checked (Bron--Kerbosch, ``networkx.find_cliques``; the support is small),
    and each violated one is grown to a maximal clique of the whole graph. When none is
    returned, ``x`` satisfies *every* clique inequality of the graph (any clique meets
    the support in a clique of the induced graph).

    Parameters
    ----------
    x
        Fractional selection, shape ``(n,)``.
    graph
        Conflict graph over the same ``n`` candidates.
    tol
        Violation tolerance.

    Returns
    -------
    list of numpy.ndarray
        Sorted member indices of distinct violated maximal cliques.
    """
    support = np.flatnonzero(x > tol)
    if support.size < 2 or graph.num_pairs == 0:
        return []
    pos = np.full(graph.n, -1, dtype=np.int64)
    pos[support] = np.arange(support.size)
    rows, cols = graph._induced_entries(support, pos)
    if rows.size == 0:
        return []
    # A clique through i lies in i's closed neighbourhood, so when no neighbourhood of the
    # support sums to more than 1 no clique can (most calls: the LP already separates);
    # the margin covers the rounding of sums taken in another order.
    xs = x[support]
    hood = xs + np.bincount(rows, weights=xs[cols], minlength=support.size)
    if float(hood.max()) <= 1.0 + tol - _SCREEN_MARGIN:
        return []
    upper = rows < cols
    sub = nx.Graph()
    sub.add_nodes_from(support.tolist())
    sub.add_edges_from(np.stack([support[rows[upper]], support[cols[upper]]], axis=1).tolist())
    found: dict[tuple[int, ...], IntArray] = {}
    for members in nx.find_cliques(sub):
        if len(members) < 2 or float(x[members].sum()) <= 1.0 + tol:
            continue
        clique = _extend_clique(sorted(int(v) for v in members), graph, x)
        found.setdefault(tuple(clique.tolist()), clique)
    return [found[key] for key in sorted(found)]


def maximal_cliques(graph: ConflictGraph) -> list[IntArray]:
    """All maximal cliques with at least two members (sorted members, sorted list).

    Their inequalities :math:`\\sum_{i \\in Q} x_i \\le 1` imply every pair constraint and
    are the tightest clique formulation of the separation.
    """
    if graph.num_pairs == 0:
        return []
    g = nx.Graph()
    g.add_edges_from(graph.pairs.tolist())
    cliques = [np.sort(np.asarray(c, dtype=np.int64)) for c in nx.find_cliques(g) if len(c) >= 2]
    cliques.sort(key=lambda c: tuple(c.tolist()))
    return cliques
