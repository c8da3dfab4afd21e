"""Straightforward references of the conflict graph's fast paths (tests only).

:func:`subgraph_reference` rebuilds the induced graph from its pairs (the CSR through scipy);
:func:`violated_cliques_reference` builds the support graph pair by pair and runs
Bron--Kerbosch on it every time, with no screening.
"""

from __future__ import annotations

import networkx as nx
import numpy as np
import numpy.typing as npt

from planner.separation import ConflictGraph, _extend_clique

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def subgraph_reference(graph: ConflictGraph, keep: npt.ArrayLike) -> ConflictGraph:
    """The graph induced on ``keep``, renumbered, built from the kept pairs."""
    k = np.asarray(keep, dtype=np.int64)
    pos = np.full(graph.n, -1, dtype=np.int64)
    pos[k] = np.arange(k.size)
    p = pos[graph.pairs]
    p = p[(p[:, 0] >= 0) & (p[:, 1] >= 0)] if p.size else p.reshape(0, 2)
    return ConflictGraph(int(k.size), p)


def violated_cliques_reference(
    x: FloatArray, graph: ConflictGraph, tol: float = 1e-9
) -> list[IntArray]:
    """Violated maximal cliques of the support graph, grown in the whole graph."""
    support = np.flatnonzero(x > tol)
    if support.size < 2 or graph.num_pairs == 0:
        return []
    in_support = np.zeros(graph.n, dtype=bool)
    in_support[support] = True
    sub = nx.Graph()
    sub.add_nodes_from(support.tolist())
    for i in support:
        nb = graph.neighbours(int(i))
        nb = nb[in_support[nb] & (nb > i)]
        sub.add_edges_from((int(i), int(j)) for j in nb)
    if sub.number_of_edges() == 0:
        return []
    found: dict[tuple[int, ...], IntArray] = {}
    for members in nx.find_cliques(sub):
        if len(members) < 2 or float(x[members].sum()) <= 1.0 + tol:
            continue
        clique = _extend_clique(sorted(int(v) for v in members), graph, x)
        found.setdefault(tuple(clique.tolist()), clique)
    return [found[key] for key in sorted(found)]
