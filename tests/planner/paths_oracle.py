r"""Test oracle: the all-pairs visibility graph :mod:`planner.paths` used before issue #11.

Kept verbatim (bar the name and the altitude filter) as the reference
:class:`planner.paths.FlightGraph` is checked against: every pair of corners tested densely,
all-pairs Dijkstra into a ``(V, V)`` matrix -- cubic in the corners, so only for small scenes
(a few hundred corners). The original description follows.

Obstacles are the footprints inflated by the clearance (:meth:`planner.scene.Scene.inflated`),
all of them regardless of height -- a drone transits at its altitude but may climb or descend
near a building, so the planner keeps the clearance from every footprint. A straight leg is
**free** when it does not meet the interior of the obstacles and, with a geofence, lies in the
closed geofence; legs along an obstacle's boundary are free.

The graph's nodes are the convex corners of the obstacles' union (outer and inner rings) and
the reflex corners of the geofence that lie in the free region -- the only corners a shortest
path can bend round; its edges are the free legs between them, weighted by
length. All-pairs shortest paths are computed once per graph with networkx (Dijkstra). A query
adds the start and the goal: the shortest path is the best of the direct leg (if free) and
``start -> u -> ... -> v -> goal`` over nodes ``u`` visible from the start and ``v`` from the
goal, evaluated as a (min, +) product in numpy, so many starts and goals cost one vectorized
visibility test. In the plane, with polygonal obstacles, this is the exact shortest path.

A start or goal inside the obstacles (a drone closer than the clearance to a building, or over
a low one) or outside the geofence is first joined by a straight leg to the nearest point of
the free region (pushed 1 mm inside it); that leg is part of the returned path and its length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import networkx as nx
import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient
from shapely.ops import nearest_points

from planner.errors import PlannerInputError
from planner.scene import Scene
from planner.visibility import validate_points

__all__ = ["AllPairsFlightGraph", "PathTable"]

#: How far inside the free region a snapped start or goal is pushed, metres.
SNAP_PUSH_M = 1e-3


def _turns(ring: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """``(k,)`` cross product ``(v - prev) x (next - v)`` at each vertex of a closed ring."""
    d_in = ring - np.roll(ring, 1, axis=0)
    d_out = np.roll(ring, -1, axis=0) - ring
    out: npt.NDArray[np.float64] = d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0]
    return out


def _sgn(v: npt.NDArray[np.float64], tol: float) -> npt.NDArray[np.int8]:
    out: npt.NDArray[np.int8] = (v > tol).astype(np.int8) - (v < -tol).astype(np.int8)
    return out


class AllPairsFlightGraph:
    """Visibility graph of a scene's inflated footprints (and geofence), with path queries.

    Parameters
    ----------
    scene
        Buildings and optional geofence.
    clearance_m
        Footprint inflation in metres (default 5, the candidates' clearance).
    altitude_m
        Only the buildings a vehicle at this altitude does not clear are obstacles.

    Attributes
    ----------
    nodes
        ``(V, 2)`` graph vertices.
    node_dist
        ``(V, V)`` shortest path lengths between nodes (``inf`` if disconnected).
    """

    def __init__(
        self, scene: Scene, clearance_m: float = 5.0, *, altitude_m: float | None = None
    ) -> None:
        self.scene = scene
        self.clearance_m = float(clearance_m)
        self.obstacles = scene.inflated(self.clearance_m, above_m=altitude_m)
        self.fence: Polygon | None = scene.geofence_polygon
        rings: list[npt.NDArray[np.float64]] = []
        for part in shapely.get_parts(self.obstacles):
            if part.is_empty:
                continue
            poly = orient(part, 1.0)  # exterior CCW, holes CW: the obstacle is on the left
            rings.append(np.asarray(poly.exterior.coords)[:-1])
            rings.extend(np.asarray(r.coords)[:-1] for r in poly.interiors)
        edge_a = list(rings)
        # Only corners where the free space is reflex can be on a shortest path: convex corners
        # of the obstacles (left turns) and reflex corners of the geofence (right turns, CCW).
        corners = [r[_turns(r) > 0] for r in rings]
        if self.fence is not None:
            fence_ring = np.asarray(orient(self.fence, 1.0).exterior.coords)[:-1]
            corners.append(fence_ring[_turns(fence_ring) < 0])
        self._edge_a = np.concatenate(edge_a) if edge_a else np.zeros((0, 2))
        self._edge_b = (
            np.concatenate([np.roll(r, -1, axis=0) for r in edge_a]) if edge_a else np.zeros((0, 2))
        )
        x0, y0, x1, y1 = scene.bounds
        scale = max(1.0, abs(x0), abs(y0), abs(x1), abs(y1), *np.abs(self._edge_a).ravel())
        self._tol = 1e-9 * scale * scale
        nodes = np.concatenate(corners) if corners else np.zeros((0, 2))
        nodes = np.unique(nodes, axis=0)
        nodes = nodes[self._free_points(nodes)]
        self.nodes: npt.NDArray[np.float64] = nodes
        V = len(nodes)
        graph: nx.Graph[int] = nx.Graph()
        graph.add_nodes_from(range(V))
        iu, ju = np.triu_indices(V, k=1)
        ok = self.free_legs(nodes[iu], nodes[ju])
        lengths = np.hypot(*(nodes[ju[ok]] - nodes[iu[ok]]).T)
        graph.add_weighted_edges_from(
            zip(iu[ok].tolist(), ju[ok].tolist(), lengths.tolist(), strict=True)
        )
        self.node_dist = np.full((V, V), math.inf)
        self._node_paths: dict[int, dict[int, list[int]]] = {}
        for src, (dist, paths) in nx.all_pairs_dijkstra(graph):
            for dst, d in dist.items():
                self.node_dist[src, dst] = d
            self._node_paths[src] = paths

    def node_route(self, u: int, v: int) -> list[int]:
        """Node indices of the shortest path from node ``u`` to node ``v`` (both included)."""
        return self._node_paths[u][v]

    # -- geometry ----------------------------------------------------------------------------
    def _free_points(self, pts: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        """Points in the closed free region: not inside an obstacle, inside the geofence."""
        ok: npt.NDArray[np.bool_] = ~np.asarray(
            shapely.contains_xy(self.obstacles, pts[:, 0], pts[:, 1]), dtype=bool
        )
        if self.fence is not None:
            ok &= shapely.intersects_xy(self.fence, pts[:, 0], pts[:, 1])
        return ok

    def free_legs(
        self, a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.bool_]:
        """Whether each straight leg ``a[i] -> b[i]`` (``(k, 2)`` each) is free; ``(k,)``.

        A vectorized sign test settles most legs: a proper crossing of an obstacle edge means
        blocked; no contact with any edge means free iff the midpoint is outside. Legs touching
        the boundary without a proper crossing (ending at a node, running along an edge) are
        decided exactly by shapely.
        """
        k = len(a)
        if k == 0:
            return np.zeros(0, dtype=bool)
        zero = np.all(a == b, axis=1)
        ok = np.zeros(k, dtype=bool)
        ok[zero] = self._free_points(a[zero])
        nz = np.flatnonzero(~zero)
        if len(nz) == 0:
            return ok
        an, bn = a[nz], b[nz]
        undecided = np.ones(len(nz), dtype=bool)
        free = np.zeros(len(nz), dtype=bool)
        if len(self._edge_a):
            A, B, tol = self._edge_a, self._edge_b, self._tol
            d = bn - an
            s1 = _sgn(
                d[:, None, 0] * (A[None, :, 1] - an[:, None, 1])
                - d[:, None, 1] * (A[None, :, 0] - an[:, None, 0]),
                tol,
            )
            s2 = _sgn(
                d[:, None, 0] * (B[None, :, 1] - an[:, None, 1])
                - d[:, None, 1] * (B[None, :, 0] - an[:, None, 0]),
                tol,
            )
            e = B - A
            s3 = _sgn(
                e[None, :, 0] * (an[:, None, 1] - A[None, :, 1])
                - e[None, :, 1] * (an[:, None, 0] - A[None, :, 0]),
                tol,
            )
            s4 = _sgn(
                e[None, :, 0] * (bn[:, None, 1] - A[None, :, 1])
                - e[None, :, 1] * (bn[:, None, 0] - A[None, :, 0]),
                tol,
            )
            p12, p34 = s1 * s2, s3 * s4
            proper = ((p12 == -1) & (p34 == -1)).any(axis=1)
            contact = ((p12 <= 0) & (p34 <= 0)).any(axis=1)
            undecided = ~proper & contact
            clear = ~proper & ~contact
            mid = (an[clear] + bn[clear]) / 2
            free[clear] = ~shapely.contains_xy(self.obstacles, mid[:, 0], mid[:, 1])
        if undecided.any():
            lines = shapely.linestrings(np.stack([an[undecided], bn[undecided]], axis=1))
            free[undecided] = ~shapely.relate_pattern(self.obstacles, lines, "T********")
        if self.fence is not None and free.any():
            idx = np.flatnonzero(free)
            lines = shapely.linestrings(np.stack([an[idx], bn[idx]], axis=1))
            free[idx] = shapely.covers(self.fence, lines)
        ok[nz] = free
        return ok

    def snap(
        self, pts: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Move points outside the free region to its nearest point (pushed 1 mm inside).

        Returns
        -------
        snapped : ``(k, 2)``
            The points, moved where needed.
        leg : ``(k,)``
            Length of the straight leg from each point to its snapped point (``0`` if free).
        """
        out = pts.copy()
        bad = np.flatnonzero(~self._free_points(pts))
        if len(bad):
            x0, y0, x1, y1 = shapely.union(self.obstacles, shapely.multipoints(pts)).bounds
            region = (
                self.fence
                if self.fence is not None
                else shapely.box(x0 - 10, y0 - 10, x1 + 10, y1 + 10)
            )
            region = region.difference(self.obstacles)
            for i in bad:
                p = shapely.Point(pts[i])
                q = np.asarray(nearest_points(region, p)[0].coords[0])
                d = q - pts[i]
                norm = float(np.hypot(*d))
                if norm > 0:
                    q = q + d / norm * SNAP_PUSH_M
                if not self._free_points(q[None])[0]:  # pushed the wrong way: go inwards
                    q = np.asarray(nearest_points(region.buffer(-SNAP_PUSH_M), p)[0].coords[0])
                out[i] = q
        return out, np.hypot(*(out - pts).T)

    # -- queries -----------------------------------------------------------------------------
    def _legs_to_nodes(self, pts: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """``(k, V)`` leg lengths from each point to each node, ``inf`` where not free."""
        k, V = len(pts), len(self.nodes)
        out = np.full((k, V), math.inf)
        if k == 0 or V == 0:
            return out
        ii, vv = np.repeat(np.arange(k), V), np.tile(np.arange(V), k)
        ok = self.free_legs(pts[ii], self.nodes[vv])
        out[ii[ok], vv[ok]] = np.hypot(*(self.nodes[vv[ok]] - pts[ii[ok]]).T)
        return out

    def table(self, starts: npt.ArrayLike, goals: npt.ArrayLike) -> PathTable:
        """Shortest free paths from every start to every goal.

        Parameters
        ----------
        starts
            ``(S, 2)`` current positions.
        goals
            ``(T, 2)`` targets.

        Returns
        -------
        PathTable
            ``lengths`` ``(S, T)`` and :meth:`PathTable.path` for the waypoints.
        """
        s = validate_points(starts, "starts")
        g = validate_points(goals, "goals")
        s2, s_leg = self.snap(s)
        g2, g_leg = self.snap(g)
        S, T = len(s2), len(g2)
        ii, jj = np.repeat(np.arange(S), T), np.tile(np.arange(T), S)
        direct = np.full((S, T), math.inf)
        ok = self.free_legs(s2[ii], g2[jj])
        direct[ii[ok], jj[ok]] = np.hypot(*(g2[jj[ok]] - s2[ii[ok]]).T)
        best_u = np.full((S, T), -1, dtype=np.intp)
        best_v = np.full((S, T), -1, dtype=np.intp)
        total = direct
        if len(self.nodes) and S and T:
            ds = self._legs_to_nodes(s2)  # (S, V)
            dg = self._legs_to_nodes(g2)  # (T, V)
            via_u = ds[:, :, None] + self.node_dist[None, :, :]  # (S, u, v)
            u_star = np.argmin(via_u, axis=1)  # (S, v)
            to_v = np.take_along_axis(via_u, u_star[:, None, :], axis=1)[:, 0, :]  # (S, v)
            via = to_v[:, None, :] + dg[None, :, :]  # (S, T, v)
            v_star = np.argmin(via, axis=2)
            via_len = np.take_along_axis(via, v_star[:, :, None], axis=2)[:, :, 0]
            use = via_len < direct
            total = np.where(use, via_len, direct)
            best_v = np.where(use, v_star, -1)
            best_u = np.where(use, np.take_along_axis(u_star, v_star, axis=1), -1)
        lengths = total + s_leg[:, None] + g_leg[None, :]
        return PathTable(self, s, g, s2, g2, lengths, best_u, best_v)

    def distances(self, starts: npt.ArrayLike, goals: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Shortest free flight lengths ``(S, T)`` in metres (``inf`` if unreachable)."""
        return self.table(starts, goals).lengths

    def paths(
        self, starts: npt.ArrayLike, goals: npt.ArrayLike
    ) -> tuple[list[npt.NDArray[np.float64]], npt.NDArray[np.float64]]:
        """Shortest free path of each pair ``starts[i] -> goals[i]``.

        Parameters
        ----------
        starts, goals
            ``(k, 2)`` paired endpoints.

        Returns
        -------
        paths : list of ``(w_i, 2)`` arrays
            See :meth:`PathTable.path`.
        lengths : ``(k,)``
            Path lengths in metres (``inf`` when unreachable).

        Raises
        ------
        PlannerInputError
            ``starts`` and ``goals`` of different lengths.
        """
        s = validate_points(starts, "starts")
        g = validate_points(goals, "goals")
        if len(s) != len(g):
            raise PlannerInputError("goals", f"needs one goal per start ({len(s)}), got {len(g)}")
        tab = self.table(s, g)
        idx = np.arange(len(s))
        return [tab.path(i, i) for i in range(len(s))], tab.lengths[idx, idx]


@dataclass(frozen=True)
class PathTable:
    """Shortest free paths from ``S`` starts to ``T`` goals (:meth:`AllPairsFlightGraph.table`).

    Attributes
    ----------
    lengths
        ``(S, T)`` path lengths in metres, ``inf`` when unreachable.
    """

    graph: AllPairsFlightGraph
    starts: npt.NDArray[np.float64]
    goals: npt.NDArray[np.float64]
    snapped_starts: npt.NDArray[np.float64]
    snapped_goals: npt.NDArray[np.float64]
    lengths: npt.NDArray[np.float64]
    via_first: npt.NDArray[np.intp]
    via_last: npt.NDArray[np.intp]

    def path(self, i: int, j: int) -> npt.NDArray[np.float64]:
        """``(w, 2)`` waypoints from start ``i`` to goal ``j``, both included.

        A start or goal snapped into the free region contributes its snapped point too. When
        the goal is unreachable the path is just the two endpoints (and ``lengths[i, j]`` is
        ``inf``).
        """
        way = [self.starts[i]]
        if not np.array_equal(self.snapped_starts[i], self.starts[i]):
            way.append(self.snapped_starts[i])
        u, v = int(self.via_first[i, j]), int(self.via_last[i, j])
        if math.isfinite(self.lengths[i, j]) and u >= 0:
            way.extend(self.graph.nodes[self.graph.node_route(u, v)])
        if not np.array_equal(self.snapped_goals[j], self.goals[j]):
            way.append(self.snapped_goals[j])
        way.append(self.goals[j])
        return np.array(way)
