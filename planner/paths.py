r"""Collision-free flight paths around the inflated footprints: a reduced visibility graph.

Obstacles are the footprints inflated by the clearance (:meth:`planner.scene.Scene.inflated`):
every building, or with ``altitude_m`` only those a vehicle at that altitude does not clear by
the clearance (unknown heights always count). A straight leg is **free** when it does not meet
the interior of the obstacles and, with a geofence, lies in the closed geofence; legs along an
obstacle's boundary, or grazing a corner, are free.

A shortest path among polygons bends only at convex corners of the obstacles (and reflex
corners of the fence), and each of its legs is *tangent* there: the corner's two neighbours
are on one side of the leg's line. So the graph's nodes are those corners and its edges the
free legs tangent at both ends (*bitangents*) -- the reduced visibility graph, with exactly the
shortest path lengths of the full one but far fewer edges.

The free region is triangulated once (:func:`planner.pathgraph.triangulate`); what a node sees
is found by triangular expansion (:func:`planner.pathgraph.expand`), started only in the
directions tangent at the node, so the build never tests all pairs of corners. Every triangle
a node's expansion enters is indexed with the node's window: a query point then finds the
nodes it sees (tangent there) by one wedge test against the entries of its triangle.

A query ``table(starts, goals)`` joins each start to the nodes it sees, each goal likewise, and
takes the best of the direct leg (when free) and ``start -> u -> ... -> v -> goal``; the
distances from a goal to every node come from one Dijkstra (scipy, sparse) over the graph. A
goal's node connections, its own expansion (which decides the direct legs) and its Dijkstra
tree are cached by its coordinates (least recently used first out, bounded in bytes), since
goals are usually drawn from one fixed candidate set. The lengths are the exact shortest free
path lengths in the plane.

A start or goal inside the obstacles (a drone closer than the clearance to a building, or over
a low one) or outside the geofence is first joined by a straight leg to the nearest point of
the free region (pushed 1 mm inside it); that leg is part of the returned path and its length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import Polygon
from shapely.ops import nearest_points

from planner.errors import PlannerInputError
from planner.pathgraph import (
    BoundedCache,
    Corners,
    LegTester,
    Mesh,
    cross,
    expand,
    in_wedge,
    spans,
    triangulate,
)
from planner.scene import Scene
from planner.visibility import validate_points

__all__ = ["FlightGraph", "PathTable"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: How far inside the free region a snapped start or goal is pushed, metres.
SNAP_PUSH_M = 1e-3
#: Default memory for cached goals (connections, expansion, Dijkstra tree), bytes.
CACHE_BYTES = 64 * 2**20
#: Without a geofence the triangulated domain is the obstacles' box grown by this fraction of
#: its size (and at least ``DOMAIN_MARGIN_M``): shortest paths between points inside it never
#: leave it. Points outside it are joined to the graph leg by leg (exact, slower).
DOMAIN_GROW = 0.5
DOMAIN_MARGIN_M = 500.0


@dataclass
class _Goal:
    """What is cached of a point used as a goal (all arrays read-only)."""

    conn_node: IntArray  # (c,) nodes the point sees, tangent there
    conn_len: FloatArray  # (c,) leg lengths to them
    ent_tri: IntArray  # (e,) triangles its expansion entered, sorted
    ent_r: IntArray  # (e,) window rays (ray point ids)
    ent_l: IntArray
    located: bool  # inside the triangulated domain (else direct legs are tested one by one)
    dist: FloatArray  # (V,) shortest path length from the point to every node
    pred: npt.NDArray[np.int32]  # (V,) previous node on that path, -1 next to the point

    @property
    def nbytes(self) -> int:
        arrays = (self.conn_node, self.conn_len, self.ent_tri, self.ent_r, self.ent_l)
        return sum(a.nbytes for a in arrays) + self.dist.nbytes + self.pred.nbytes + 200


class FlightGraph:
    """Reduced visibility graph of a scene's inflated footprints (and geofence), with queries.

    Parameters
    ----------
    scene
        Buildings and optional geofence.
    clearance_m
        Footprint inflation in metres (default 5, the candidates' clearance).
    altitude_m
        If given, the flights' altitude: only the buildings a vehicle there does not clear by
        ``clearance_m`` are obstacles (:meth:`planner.scene.Scene.inflated` ``above_m``;
        unknown heights always are). ``None`` (default): every building.
    cache_bytes
        Memory for the per-goal cache (see the module docstring).

    Attributes
    ----------
    nodes
        ``(V, 2)`` graph vertices: the corners a shortest path can bend round.
    edges
        ``(E, 2)`` node pairs ``i < j`` joined by a free bitangent leg.
    obstacles
        The inflated footprints (prepared shapely geometry).
    """

    def __init__(
        self,
        scene: Scene,
        clearance_m: float = 5.0,
        *,
        altitude_m: float | None = None,
        cache_bytes: int = CACHE_BYTES,
    ) -> None:
        self.scene = scene
        self.clearance_m = float(clearance_m)
        self.altitude_m = None if altitude_m is None else float(altitude_m)
        self.obstacles = scene.inflated(self.clearance_m, above_m=self.altitude_m)
        self.fence: Polygon | None = scene.geofence_polygon
        self._legs = LegTester(self.obstacles, self.fence)
        self._cache: BoundedCache[_Goal] = BoundedCache(cache_bytes)
        self._corners = Corners.of(self.obstacles, self.fence, self._legs.free_points)
        self.nodes: FloatArray = self._corners.nodes
        self._triangulate()
        self._build_graph()

    # -- build -------------------------------------------------------------------------------
    def _triangulate(self) -> None:
        if self.fence is not None:
            domain = self.fence
        else:
            x0, y0, x1, y1 = self.scene.bounds
            if not self.obstacles.is_empty:
                b = self.obstacles.bounds
                x0, y0, x1, y1 = min(x0, b[0]), min(y0, b[1]), max(x1, b[2]), max(y1, b[3])
            grow = max(DOMAIN_MARGIN_M, DOMAIN_GROW * max(x1 - x0, y1 - y0))
            domain = shapely.box(x0 - grow, y0 - grow, x1 + grow, y1 + grow)
        self._region = domain.difference(self.obstacles)
        self._mesh: Mesh = triangulate(self._region)
        nv = len(self._mesh.xy)
        # ray points: mesh vertices, then per node c1, c2 and their mirror images (2p - c):
        # the tangent directions at a node are [c2, -c1] and [-c2, c1] (counter-clockwise)
        p = self.nodes
        c1, c2 = self._corners.first_neighbours()
        extra = np.stack([c1, c2, 2 * p - c1, 2 * p - c2], axis=1).reshape(-1, 2)
        self._ray = np.concatenate([self._mesh.xy, extra])
        self._ray_base = nv
        # every node is a region vertex (the overlay keeps the corners exactly); one that were
        # not would still find its edges from its own expansion, as a located point
        vid = {tuple(v): i for i, v in enumerate(self._mesh.xy.tolist())}
        self._vnode = np.full(nv, -1, dtype=np.int64)
        for i, v in enumerate(p.tolist()):
            j = vid.get(tuple(v))
            if j is not None:
                self._vnode[j] = i

    def _portals(
        self, pts: FloatArray
    ) -> tuple[IntArray, IntArray, IntArray, IntArray, IntArray, IntArray, IntArray]:
        """The start of an expansion from each point: every located triangle's edges not
        ending at the point, as ``(src, tri, edge, r, l)`` windows; and the located
        ``(src, tri)`` pairs."""
        mesh = self._mesh
        pi, ti = mesh.locate(pts)
        src, tri, edge, r, ell = [], [], [], [], []
        for k in range(3):
            a, b = mesh.tri[ti, k], mesh.tri[ti, (k + 1) % 3]
            p = pts[pi]
            ok = ~(np.all(mesh.xy[a] == p, axis=1) | np.all(mesh.xy[b] == p, axis=1))
            src.append(pi[ok])
            tri.append(ti[ok])
            edge.append(np.full(int(ok.sum()), k, dtype=np.int64))
            r.append(a[ok])
            ell.append(b[ok])
        cat = np.concatenate
        return cat(src), cat(tri), cat(edge), cat(r), cat(ell), pi, ti

    def _clip_tangent(
        self, src: IntArray, r: IntArray, ell: IntArray
    ) -> tuple[IntArray, IntArray, IntArray]:
        """Windows ``[r, l]`` of node ``src`` cut to the directions tangent at the node (two
        wedges, so up to two windows each). Returns ``(which input, r, l)``. Nodes with more
        than one corner instance keep their windows whole."""
        ray, base = self._ray, self._ray_base
        p = self.nodes[src]
        single = self._corners.single(src)
        outs_i, outs_r, outs_l = [np.flatnonzero(~single)], [r[~single]], [ell[~single]]
        idx = np.flatnonzero(single)
        ps, rs, ls = p[idx], r[idx], ell[idx]
        for c, d in ((1, 2), (3, 0)):  # [c2, -c1] and [-c2, c1]
            cw = base + 4 * src[idx] + c
            dw = base + 4 * src[idx] + d
            c_in, _ = in_wedge(ps, ray[rs], ray[ls], ray[cw])
            a_in, _ = in_wedge(ps, ray[cw], ray[dw], ray[rs])
            d_in, _ = in_wedge(ps, ray[rs], ray[ls], ray[dw])
            start = np.where(c_in, cw, rs)
            end = np.where(d_in, dw, ls)
            ok = c_in | a_in
            bad = cross(ray[start] - ps, ray[end] - ps) < 0
            end = np.where(bad, start, end)
            outs_i.append(idx[ok])
            outs_r.append(start[ok])
            outs_l.append(end[ok])
        return np.concatenate(outs_i), np.concatenate(outs_r), np.concatenate(outs_l)

    def _build_graph(self) -> None:
        mesh, nn = self._mesh, len(self.nodes)
        src, tri, edge, r, ell, pi, ti = self._portals(self.nodes)
        which, r, ell = self._clip_tangent(src, r, ell)
        src, tri, edge = src[which], tri[which], edge[which]
        keep = np.zeros(len(mesh.xy), dtype=bool)
        keep[self._vnode >= 0] = True
        go = mesh.nbr[tri, edge] >= 0
        ex = expand(
            mesh,
            self._ray,
            self.nodes,
            (src[go], tri[go], edge[go], r[go], ell[go]),
            keep_entries=True,
            keep_vertex=keep,
        )
        # what the nodes see: their triangles' vertices, and the expansion's hits
        hs = np.concatenate([np.repeat(pi, 3), ex.hit_src])
        hv = np.concatenate([mesh.tri[ti].ravel(), ex.hit_vertex])
        hc = np.concatenate([np.ones(3 * len(pi), dtype=bool), ex.hit_certain])
        j = self._vnode[hv]
        ok = (j >= 0) & (j != hs)
        i, j, cert = hs[ok], j[ok], hc[ok]
        d = self.nodes[j] - self.nodes[i]
        ok = self._corners.tangent(i, d) & self._corners.tangent(j, -d)
        lo, hi, cert = np.minimum(i, j)[ok], np.maximum(i, j)[ok], cert[ok]
        key = lo * nn + hi
        order = np.lexsort((~cert, key))  # per pair, a certain sighting first
        key, cert = key[order], cert[order]
        first = np.ones(len(key), dtype=bool)
        first[1:] = key[1:] != key[:-1]
        key, cert = key[first], cert[first]
        lo, hi = key // max(nn, 1), key % max(nn, 1)
        unsure = np.flatnonzero(~cert)
        if len(unsure):
            cert[unsure] = self._legs.free(self.nodes[lo[unsure]], self.nodes[hi[unsure]])
        lo, hi = lo[cert], hi[cert]
        self.edges: IntArray = np.stack([lo, hi], axis=1)
        w = np.hypot(*(self.nodes[hi] - self.nodes[lo]).T)
        self._graph = csr_matrix(
            (np.concatenate([w, w]), (np.concatenate([lo, hi]), np.concatenate([hi, lo]))),
            shape=(nn, nn),
        )
        # index of what the nodes see, by triangle: their own triangles' windows and the
        # triangles their expansions entered
        e_tri = np.concatenate([tri, ex.entry_tri])
        order = np.argsort(e_tri, kind="stable")
        self._ent_ptr = np.searchsorted(e_tri[order], np.arange(len(mesh.tri) + 1))
        self._ent_src = np.concatenate([src, ex.entry_src])[order].astype(np.int32)
        self._ent_r = np.concatenate([r, ex.entry_r])[order].astype(np.int32)
        self._ent_l = np.concatenate([ell, ex.entry_l])[order].astype(np.int32)

    # -- geometry ----------------------------------------------------------------------------
    def _free_points(self, pts: FloatArray) -> BoolArray:
        """Points in the closed free region: not inside an obstacle, inside the geofence."""
        return self._legs.free_points(pts)

    def free_legs(self, a: FloatArray, b: FloatArray) -> BoolArray:
        """Whether each straight leg ``a[i] -> b[i]`` (``(k, 2)`` each) is free; ``(k,)``.

        Exact (:class:`planner.pathgraph.LegTester`): a leg is blocked iff it meets the interior
        of an obstacle or leaves the closed geofence.
        """
        return self._legs.free(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))

    def snap(self, pts: FloatArray) -> tuple[FloatArray, FloatArray]:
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
        region = self._region
        for i in bad:
            p = shapely.Point(pts[i])
            q = np.asarray(nearest_points(region, p)[0].coords[0])
            d = q - pts[i]
            norm = float(np.hypot(*d))
            if norm > 0:
                q = q + d / norm * SNAP_PUSH_M
            if not self._free_points(q[None])[0]:  # pushed the wrong way: go inwards
                # on the region round the point only (buffering a city's region takes long)
                x, y, r = pts[i, 0], pts[i, 1], norm + 1.0
                near = shapely.clip_by_rect(region, x - r, y - r, x + r, y + r)
                inner = near.buffer(-SNAP_PUSH_M)
                if inner.is_empty:  # a sliver thinner than the push: look further
                    inner = region.buffer(-SNAP_PUSH_M)
                q = np.asarray(nearest_points(inner, p)[0].coords[0])
            out[i] = q
        return out, np.hypot(*(out - pts).T)

    # -- queries -----------------------------------------------------------------------------
    def _connect(
        self, pts: FloatArray, pi: IntArray, ti: IntArray
    ) -> tuple[IntArray, IntArray, FloatArray]:
        """The nodes each point sees, the leg tangent at the node: ``(point, node, length)``.

        ``(pi, ti)`` are the points' located triangles; a point in none (outside the domain)
        is tested against every node leg by leg.
        """
        k, nn = len(pts), len(self.nodes)
        if nn == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0)
        which, pos = spans(self._ent_ptr[ti], self._ent_ptr[ti + 1])
        q = pi[which]
        u = self._ent_src[pos].astype(np.int64)
        inside, cert = in_wedge(
            self.nodes[u], self._ray[self._ent_r[pos]], self._ray[self._ent_l[pos]], pts[q]
        )
        q, u, cert = q[inside], u[inside], cert[inside]
        far = np.flatnonzero(np.bincount(pi, minlength=k) == 0)
        if len(far) and nn:
            q = np.concatenate([q, np.repeat(far, nn)])
            u = np.concatenate([u, np.tile(np.arange(nn), len(far))])
            cert = np.concatenate([cert, np.zeros(len(far) * nn, dtype=bool)])
        ok = self._corners.tangent(u, pts[q] - self.nodes[u])
        q, u, cert = q[ok], u[ok], cert[ok]
        key = q * nn + u
        order = np.lexsort((~cert, key))
        key, cert = key[order], cert[order]
        first = np.ones(len(key), dtype=bool)
        first[1:] = key[1:] != key[:-1]
        key, cert = key[first], cert[first]
        q, u = key // nn, key % nn
        unsure = np.flatnonzero(~cert)
        if len(unsure):
            cert[unsure] = self._legs.free(pts[q[unsure]], self.nodes[u[unsure]])
        q, u = q[cert], u[cert]
        return q, u, np.hypot(*(self.nodes[u] - pts[q]).T)

    def _goals(self, g: FloatArray) -> list[_Goal]:
        """The cached record of each goal, computing (in one batch) those not cached."""
        keys = [row.tobytes() for row in g]
        found: dict[bytes, _Goal] = {}
        for key in keys:
            rec = self._cache.get(key)
            if rec is not None:
                found[key] = rec
        new = list(dict.fromkeys(key for key in keys if key not in found))
        if new:
            rows = [keys.index(key) for key in new]
            for key, rec in zip(new, self._new_goals(g[rows]), strict=True):
                found[key] = rec
                self._cache.put(key, rec, rec.nbytes)
        return [found[key] for key in keys]

    def _new_goals(self, g: FloatArray) -> list[_Goal]:
        """Connections, expansion and Dijkstra tree of each of the goals ``g`` (``(m, 2)``)."""
        m, nn = len(g), len(self.nodes)
        src, tri, edge, r, ell, gpi, gti = self._portals(g)
        cq, cu, cl = self._connect(g, gpi, gti)
        go = self._mesh.nbr[tri, edge] >= 0
        ex = expand(
            self._mesh,
            self._ray,
            g,
            (src[go], tri[go], edge[go], r[go], ell[go]),
            keep_entries=True,
            keep_vertex=np.zeros(len(self._mesh.xy), dtype=bool),
        )
        e_src = np.concatenate([src, ex.entry_src])
        e_tri = np.concatenate([tri, ex.entry_tri])
        e_r = np.concatenate([r, ex.entry_r])
        e_l = np.concatenate([ell, ex.entry_l])
        if nn:
            # one Dijkstra per goal, from a virtual node joined to the nodes the goal sees
            base = self._graph
            counts = np.bincount(cq, minlength=m)
            indptr = np.concatenate([base.indptr, base.indptr[-1] + np.cumsum(counts)])
            indices = np.concatenate([base.indices, cu])  # cq is sorted
            data = np.concatenate([base.data, cl])
            aug = csr_matrix((data, indices, indptr), shape=(nn + m, nn + m))
            dist, pred = dijkstra(
                aug, directed=True, indices=nn + np.arange(m), return_predecessors=True
            )
            dist = dist[:, :nn]
            pred = np.where(pred[:, :nn] >= nn, -1, pred[:, :nn]).astype(np.int32)
        else:
            dist = np.zeros((m, 0))
            pred = np.zeros((m, 0), dtype=np.int32)
        located = np.bincount(gpi, minlength=m) > 0
        c_ptr = np.searchsorted(cq, np.arange(m + 1))
        e_ord = np.lexsort((e_tri, e_src))
        e_ptr = np.searchsorted(e_src[e_ord], np.arange(m + 1))
        out: list[_Goal] = []
        for j in range(m):
            es = e_ord[e_ptr[j] : e_ptr[j + 1]]
            out.append(
                _Goal(
                    conn_node=cu[c_ptr[j] : c_ptr[j + 1]].copy(),
                    conn_len=cl[c_ptr[j] : c_ptr[j + 1]].copy(),
                    ent_tri=e_tri[es].astype(np.int32),
                    ent_r=e_r[es].astype(np.int32),
                    ent_l=e_l[es].astype(np.int32),
                    located=bool(located[j]),
                    dist=dist[j].copy(),
                    pred=pred[j].copy(),
                )
            )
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
        spi, sti = self._mesh.locate(s2)
        recs = self._goals(g2)
        direct = self._direct(s2, g2, spi, sti, recs)
        straight = np.hypot(g2[None, :, 0] - s2[:, None, 0], g2[None, :, 1] - s2[:, None, 1])
        total = np.where(direct, straight, math.inf)
        via = np.full((S, T), -1, dtype=np.int64)
        if len(self.nodes) and S and T:
            dist = np.stack([rec.dist for rec in recs])  # (T, V)
            cq, cu, cl = self._connect(s2, spi, sti)
            ptr = np.searchsorted(cq, np.arange(S + 1))  # cq is sorted
            for i in range(S):
                u, lu = cu[ptr[i] : ptr[i + 1]], cl[ptr[i] : ptr[i + 1]]
                if len(u) == 0:
                    continue
                tot = dist[:, u] + lu[None, :]
                a = np.argmin(tot, axis=1)
                best = tot[np.arange(T), a]
                use = best < total[i]
                total[i] = np.where(use, best, total[i])
                via[i] = np.where(use, u[a], -1)
        lengths = total + s_leg[:, None] + g_leg[None, :]
        return PathTable(self, s, g, s2, g2, lengths, via, tuple(rec.pred for rec in recs))

    def _direct(
        self, s: FloatArray, g: FloatArray, spi: IntArray, sti: IntArray, recs: list[_Goal]
    ) -> BoolArray:
        """``(S, T)`` whether the leg from each start to each goal is free: the start lies in
        a window the goal's expansion passed (exact test within the tolerance)."""
        S, T = len(s), len(g)
        seen = np.zeros((S, T), dtype=bool)
        sure = np.zeros((S, T), dtype=bool)
        for j, rec in enumerate(recs):
            which, pos = spans(
                np.searchsorted(rec.ent_tri, sti, side="left"),
                np.searchsorted(rec.ent_tri, sti, side="right"),
            )
            q = spi[which]
            inside, cert = in_wedge(
                np.broadcast_to(g[j], (len(q), 2)),
                self._ray[rec.ent_r[pos]],
                self._ray[rec.ent_l[pos]],
                s[q],
            )
            seen[q[inside], j] = True
            sure[q[cert], j] = True
        # points outside the triangulated domain: leg by leg
        s_out = np.bincount(spi, minlength=S) == 0
        g_out = np.array([not rec.located for rec in recs], dtype=bool)
        test = (seen & ~sure) | s_out[:, None] | g_out[None, :]
        ii, jj = np.nonzero(test)
        sure[ii, jj] = self._legs.free(s[ii], g[jj])
        return sure

    def distances(self, starts: npt.ArrayLike, goals: npt.ArrayLike) -> FloatArray:
        """Shortest free flight lengths ``(S, T)`` in metres (``inf`` if unreachable)."""
        return self.table(starts, goals).lengths

    def paths(
        self, starts: npt.ArrayLike, goals: npt.ArrayLike
    ) -> tuple[list[FloatArray], FloatArray]:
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
    """Shortest free paths from ``S`` starts to ``T`` goals (see :meth:`FlightGraph.table`).

    Attributes
    ----------
    lengths
        ``(S, T)`` path lengths in metres, ``inf`` when unreachable.
    via_first
        ``(S, T)`` first node after the start, ``-1`` for the direct leg (or unreachable).
    goal_pred
        Per goal, ``(V,)`` the previous node on the shortest path from the goal to each node
        (``-1`` for a node the goal sees).
    """

    graph: FlightGraph
    starts: FloatArray
    goals: FloatArray
    snapped_starts: FloatArray
    snapped_goals: FloatArray
    lengths: FloatArray
    via_first: IntArray
    goal_pred: tuple[npt.NDArray[np.int32], ...]

    def path(self, i: int, j: int) -> FloatArray:
        """``(w, 2)`` waypoints from start ``i`` to goal ``j``, both included.

        A start or goal snapped into the free region contributes its snapped point too. When
        the goal is unreachable the path is just the two endpoints (and ``lengths[i, j]`` is
        ``inf``).
        """
        way = [self.starts[i]]
        if not np.array_equal(self.snapped_starts[i], self.starts[i]):
            way.append(self.snapped_starts[i])
        u = int(self.via_first[i, j])
        if math.isfinite(self.lengths[i, j]) and u >= 0:
            pred = self.goal_pred[j]
            route = [u]
            while pred[route[-1]] >= 0:
                route.append(int(pred[route[-1]]))
            way.extend(self.graph.nodes[route])
        if not np.array_equal(self.snapped_goals[j], self.goals[j]):
            way.append(self.snapped_goals[j])
        way.append(self.goals[j])
        return np.array(way)
