r"""Assign drones to new guard positions over collision-free paths.

Given the flight lengths :math:`C_{dg}` (shortest free paths, :mod:`planner.paths`) from the
:math:`S` drones to :math:`T \ge S` guards, the default ``"bottleneck"`` method chooses an
injective assignment :math:`\sigma` that is lexicographically optimal:

1. minimize the longest flight :math:`\max_d C_{d\sigma(d)}` (the time until the new formation
   is complete): the smallest threshold :math:`\theta` among the entries of :math:`C` for which
   the bipartite graph :math:`\{(d, g): C_{dg} \le \theta\}` has a matching covering every drone
   (binary search over the sorted entries, Hopcroft--Karp matching);
2. then, among the assignments using only pairs with :math:`C_{dg} \le \theta^\ast`, minimize
   the total distance :math:`\sum_d C_{d\sigma(d)}` (``scipy.optimize.linear_sum_assignment``
   with the other pairs forbidden).

``"nearest"`` is the report's rule: repeatedly give the globally closest unassigned
(drone, guard) pair to each other (ties to the lower drone, then guard, index).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from planner.errors import InfeasibleError, PlannerInputError
from planner.paths import FlightGraph
from planner.scene import Scene
from planner.visibility import validate_points

__all__ = [
    "Assignment",
    "AssignmentMethod",
    "assign_drones",
    "bottleneck_assignment",
    "nearest_assignment",
]

AssignmentMethod = Literal["bottleneck", "nearest"]


@dataclass(frozen=True)
class Assignment:
    """Which guard each drone flies to, and how.

    Attributes
    ----------
    targets
        ``(S,)`` guard index of each drone (distinct).
    lengths_m
        ``(S,)`` flight length of each drone in metres.
    paths
        ``S`` waypoint arrays ``(w_d, 2)``, from the drone's position to its guard.
    """

    targets: npt.NDArray[np.intp]
    lengths_m: npt.NDArray[np.float64]
    paths: tuple[npt.NDArray[np.float64], ...]

    @property
    def makespan_m(self) -> float:
        """Longest flight, metres (0 with no drones)."""
        return float(self.lengths_m.max()) if len(self.lengths_m) else 0.0

    @property
    def total_m(self) -> float:
        """Sum of the flight lengths, metres."""
        return float(self.lengths_m.sum())


def _check_cost(cost: npt.ArrayLike) -> npt.NDArray[np.float64]:
    c = np.asarray(cost, dtype=np.float64)
    if c.ndim != 2:
        raise PlannerInputError("cost", f"must be a 2D (drones, guards) matrix, got {c.shape}")
    if c.shape[0] > c.shape[1]:
        raise PlannerInputError("cost", f"more drones ({c.shape[0]}) than guards ({c.shape[1]})")
    if np.isnan(c).any() or (c < 0).any():
        raise PlannerInputError("cost", "must be >= 0 (inf for unreachable), no NaN")
    return c


def _covers_rows(allowed: npt.NDArray[np.bool_]) -> bool:
    match = maximum_bipartite_matching(csr_matrix(allowed), perm_type="column")
    return bool(np.all(match >= 0))


def bottleneck_assignment(cost: npt.ArrayLike) -> npt.NDArray[np.intp]:
    """Minimize the largest cost, then the total cost among the pairs within it.

    Parameters
    ----------
    cost
        ``(S, T)`` non-negative costs, ``S <= T``; ``inf`` marks a forbidden pair.

    Returns
    -------
    ``(S,)`` column assigned to each row (distinct).

    Raises
    ------
    InfeasibleError
        No assignment with finite costs exists.
    """
    c = _check_cost(cost)
    S = c.shape[0]
    if S == 0:
        return np.zeros(0, dtype=np.intp)
    values = np.unique(c[np.isfinite(c)])
    if len(values) == 0 or not _covers_rows(c <= values[-1]):
        raise InfeasibleError("no assignment of every drone over finite paths")
    lo, hi = 0, len(values) - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if _covers_rows(c <= values[mid]):
            hi = mid
        else:
            lo = mid + 1
    limited = np.where(c <= values[lo], c, math.inf)
    rows, cols = linear_sum_assignment(limited)
    out = np.empty(S, dtype=np.intp)
    out[rows] = cols
    return out


def nearest_assignment(cost: npt.ArrayLike) -> npt.NDArray[np.intp]:
    """The report's nearest-neighbour rule: globally closest free pair first.

    Parameters
    ----------
    cost
        ``(S, T)`` non-negative costs, ``S <= T``; ``inf`` marks a forbidden pair.

    Returns
    -------
    ``(S,)`` column assigned to each row.

    Raises
    ------
    InfeasibleError
        The greedy rule reaches a drone with only forbidden guards left.
    """
    c = _check_cost(cost).copy()
    S = c.shape[0]
    out = np.full(S, -1, dtype=np.intp)
    for _ in range(S):
        flat = int(np.argmin(c))  # row-major: ties go to the lower row, then column
        r, g = divmod(flat, c.shape[1])
        if not math.isfinite(c[r, g]):
            raise InfeasibleError("nearest-neighbour rule left a drone without a reachable guard")
        out[r] = g
        c[r, :] = math.inf
        c[:, g] = math.inf
    return out


def assign_drones(
    drones: npt.ArrayLike,
    guards: npt.ArrayLike,
    *,
    graph: FlightGraph | None = None,
    scene: Scene | None = None,
    clearance_m: float = 5.0,
    method: AssignmentMethod = "bottleneck",
) -> Assignment:
    """Assign ``S`` drones to ``T >= S`` guards and return each drone's path.

    Parameters
    ----------
    drones
        ``(S, 2)`` current ENU positions.
    guards
        ``(T, 2)`` new guard positions (usually ``T == S``: the selected candidates).
    graph
        A :class:`~planner.paths.FlightGraph` to reuse (build it once per scene).
    scene
        Used to build a graph (with ``clearance_m``) when ``graph`` is not given. With neither,
        flights are straight lines.
    clearance_m
        Footprint inflation for a graph built here.
    method
        ``"bottleneck"`` (default: longest flight, then total) or ``"nearest"`` (the report's).

    Returns
    -------
    Assignment

    Raises
    ------
    PlannerInputError
        Bad positions, ``S > T``, unknown ``method``.
    InfeasibleError
        Some drone cannot reach any remaining guard.
    """
    d = validate_points(drones, "drones")
    g = validate_points(guards, "guards")
    if len(d) > len(g):
        raise PlannerInputError("guards", f"fewer guards ({len(g)}) than drones ({len(d)})")
    if method not in ("bottleneck", "nearest"):
        raise PlannerInputError("method", f"must be 'bottleneck' or 'nearest', got {method!r}")
    if graph is None and scene is not None:
        graph = FlightGraph(scene, clearance_m)
    if graph is None:
        cost = np.hypot(d[:, None, 0] - g[None, :, 0], d[:, None, 1] - g[None, :, 1])
        table = None
    else:
        table = graph.table(d, g)
        cost = table.lengths
    pick = bottleneck_assignment(cost) if method == "bottleneck" else nearest_assignment(cost)
    rows = np.arange(len(d))
    if table is None:
        paths = tuple(np.array([d[i], g[pick[i]]]) for i in rows)
    else:
        paths = tuple(table.path(int(i), int(pick[i])) for i in rows)
    return Assignment(targets=pick, lengths_m=cost[rows, pick], paths=paths)
