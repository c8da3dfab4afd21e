r"""Helpers of :mod:`planner.paths` (pure numpy/shapely): corners and tangents, free-space
triangulation, visibility by triangular expansion, exact leg tests, a bounded cache.

**Corners.** :class:`Corners` holds the convex corners of the obstacles and the reflex
corners of the fence, and tells which lines through a corner are tangent there.

**Mesh.** The free region (a domain -- the geofence, or a box well beyond the obstacles --
minus the inflated obstacles) is cut into triangles by a constrained Delaunay triangulation
(GEOS, no Steiner points: every triangle vertex is a vertex of the region). Triangle edges on
the region's boundary are *constrained* (an obstacle wall or the fence); the others are
*portals* between two triangles.

**Triangular expansion** (Bungiu, Hemmer, Hershberger, Huang, Kröller, "Efficient computation
of visibility polygons", EuroCG 2014). What a source point ``p`` sees is found by walking from
its triangle through portals with an angular *window* -- the directions from ``p`` that reach
the portal unobstructed, two rays ``p -> R`` and ``p -> L`` (counter-clockwise from ``R`` to
``L``, less than half a turn). Entering a triangle through a portal, its third vertex ``w``
is seen when it lies in the window, and the window is split at ``w`` between the triangle's
two other edges; constrained edges stop it. Every source is expanded in lock step, one
triangle per step for all of them, so the work is numpy over the whole front.

Windows are kept exactly (clipped at vertices); only the classification uses a tolerance, an
angle of :data:`EPS` radians: a vertex within it of a window ray is reported as an
*uncertain* hit and the window on that side is kept (closed, possibly of zero width), so the
expansion reports a superset of what is visible, with every *certain* hit truly visible
(strictly inside every window it passed). Uncertain pairs -- a sight line grazing a corner,
running along a wall -- are settled by :class:`LegTester`.

Every (triangle, source, window) the expansion passes is an *entry*: a point ``q`` in that
triangle is visible from the source iff it lies in the window, so the entries of the graph's
nodes, indexed by triangle, answer "which nodes does ``q`` see" with one vectorized wedge test.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient

from planner.prepared import PerThread, built_tree, prepared_copy

__all__ = [
    "EPS",
    "BoundedCache",
    "Corners",
    "Expansion",
    "LegTester",
    "Mesh",
    "cross",
    "expand",
    "in_wedge",
    "spans",
    "triangulate",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

T = TypeVar("T")

#: Angular tolerance (radians) of the orientation tests: within it a point is "on" a ray.
EPS = 1e-9
#: Next and previous local edge of a triangle: edge ``k`` runs from ``tri[k]`` to ``tri[k+1]``.
_NEXT = np.array([1, 2, 0], dtype=np.int64)
_PREV = np.array([2, 0, 1], dtype=np.int64)


def cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """``(k,)`` cross products of the rows of ``a`` and ``b`` (``(k, 2)`` each)."""
    out: FloatArray = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _turns(ring: FloatArray) -> FloatArray:
    """``(k,)`` cross product ``(v - prev) x (next - v)`` at each vertex of a closed ring."""
    return cross(ring - np.roll(ring, 1, axis=0), np.roll(ring, -1, axis=0) - ring)


@dataclass(frozen=True)
class Corners:
    """The corners a shortest path can bend round, and which lines are tangent there.

    A corner is a convex corner of the obstacles (either ring orientation) or a reflex corner
    of the fence, in the free region. Its blocked cone (the obstacle, or the outside of the
    fence, next to it) runs counter-clockwise from ``c1 - p`` to ``c2 - p``, ``c1`` and
    ``c2`` being its ring neighbours. Where obstacles touch at a corner, its node has one
    *instance* per ring.

    Attributes
    ----------
    nodes
        ``(V, 2)`` distinct corner points.
    c1, c2
        ``(I, 2)`` each instance's neighbours.
    inst
        ``(R, V)``: the ``r``-th instance of each node, ``-1`` past its last.
    """

    nodes: FloatArray
    c1: FloatArray
    c2: FloatArray
    inst: IntArray

    @classmethod
    def of(
        cls,
        obstacles: BaseGeometry,
        fence: BaseGeometry | None,
        free_points: Callable[[FloatArray], BoolArray],
    ) -> Corners:
        """The corners of ``obstacles`` and ``fence`` for which ``free_points`` holds."""
        xy: list[FloatArray] = [np.zeros((0, 2))]
        c1: list[FloatArray] = [np.zeros((0, 2))]
        c2: list[FloatArray] = [np.zeros((0, 2))]
        for part in shapely.get_parts(obstacles):
            if part.is_empty:
                continue
            poly = orient(part, 1.0)  # exterior CCW, holes CW: the obstacle is on the left
            for ring in [poly.exterior, *poly.interiors]:
                a = np.asarray(ring.coords)[:-1]
                sel = _turns(a) > 0  # convex corners of the obstacle (left turns)
                xy.append(a[sel])
                c1.append(np.roll(a, -1, axis=0)[sel])
                c2.append(np.roll(a, 1, axis=0)[sel])
        if fence is not None:
            a = np.asarray(orient(fence, 1.0).exterior.coords)[:-1]
            sel = _turns(a) < 0  # reflex corners of the fence (right turns, CCW)
            xy.append(a[sel])
            c1.append(np.roll(a, 1, axis=0)[sel])
            c2.append(np.roll(a, -1, axis=0)[sel])
        nodes, inv = np.unique(np.concatenate(xy), axis=0, return_inverse=True)
        inv = inv.ravel()
        free = free_points(nodes)
        keep = free[inv]
        inst_node = (np.cumsum(free) - 1)[inv[keep]]
        # instances by rank within their node
        order = np.argsort(inst_node, kind="stable")
        sn = inst_node[order]
        rank = np.arange(len(sn)) - np.searchsorted(sn, sn, side="left")
        n_rank = int(rank.max()) + 1 if len(rank) else 1
        inst = np.full((n_rank, int(free.sum())), -1, dtype=np.int64)
        inst[rank, sn] = order
        return cls(nodes[free], np.concatenate(c1)[keep], np.concatenate(c2)[keep], inst)

    def single(self, node: IntArray) -> BoolArray:
        """``(k,)`` whether each node has one corner instance only."""
        if len(self.inst) == 1:
            return np.ones(len(node), dtype=bool)
        out: BoolArray = self.inst[1, node] < 0
        return out

    def first_neighbours(self) -> tuple[FloatArray, FloatArray]:
        """``(V, 2)`` each: ``c1`` and ``c2`` of each node's first instance."""
        first = np.maximum(self.inst[0], 0)
        if len(self.c1) == 0:
            return np.zeros((0, 2)), np.zeros((0, 2))
        return self.c1[first], self.c2[first]

    def tangent(self, node: IntArray, d: FloatArray) -> BoolArray:
        """Whether the line through ``nodes[node]`` along ``d`` (``(k, 2)``) is tangent to
        some corner at the node: it does not strictly separate the corner's neighbours (a
        shortest path bending there, or leaving from there, runs only along such lines)."""
        out = np.zeros(len(node), dtype=bool)
        p = self.nodes[node]
        nd = np.hypot(d[:, 0], d[:, 1])
        for row in self.inst:
            inst = row[node]
            c1 = self.c1[np.maximum(inst, 0)] - p if len(self.c1) else np.zeros((len(node), 2))
            c2 = self.c2[np.maximum(inst, 0)] - p if len(self.c2) else np.zeros((len(node), 2))
            x1, x2 = cross(d, c1), cross(d, c2)
            t1 = EPS * nd * np.hypot(c1[:, 0], c1[:, 1])
            t2 = EPS * nd * np.hypot(c2[:, 0], c2[:, 1])
            split = ((x1 > t1) & (x2 < -t2)) | ((x1 < -t1) & (x2 > t2))
            out |= (inst >= 0) & ~split
        return out


@dataclass(frozen=True)
class Mesh:
    """A triangulated region.

    Attributes
    ----------
    xy
        ``(NV, 2)`` vertices.
    tri
        ``(NT, 3)`` vertex ids of each triangle, counter-clockwise.
    nbr
        ``(NT, 3)`` triangle across edge ``k`` (``tri[k] -> tri[k+1]``), ``-1`` if constrained.
    nbe
        ``(NT, 3)`` local index of that edge in the neighbour.
    tree
        STRtree of the triangles (polygons) for point location.
    """

    xy: FloatArray
    tri: IntArray
    nbr: IntArray
    nbe: IntArray
    tree: shapely.STRtree

    def locate(self, pts: FloatArray) -> tuple[IntArray, IntArray]:
        """Every (point, triangle) with the point in the closed triangle; ``(m,)`` each."""
        if len(pts) == 0 or len(self.tri) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        pi, ti = self.tree.query(shapely.points(pts), predicate="intersects")
        return pi.astype(np.int64), ti.astype(np.int64)


def triangulate(region: BaseGeometry) -> Mesh:
    """Constrained Delaunay triangulation of a (multi)polygon, with triangle adjacency."""
    polys = shapely.get_parts(shapely.constrained_delaunay_triangles(region))
    polys = polys[~shapely.is_empty(polys)]
    if len(polys) == 0:
        z = np.zeros((0, 3), dtype=np.int64)
        return Mesh(np.zeros((0, 2)), z, z, z, built_tree(polys))
    c = shapely.get_coordinates(polys).reshape(-1, 4, 2)[:, :3]
    area2 = (c[:, 1, 0] - c[:, 0, 0]) * (c[:, 2, 1] - c[:, 0, 1]) - (c[:, 1, 1] - c[:, 0, 1]) * (
        c[:, 2, 0] - c[:, 0, 0]
    )
    cw = area2 < 0
    c[cw] = c[cw][:, ::-1]
    xy, inv = np.unique(c.reshape(-1, 2), axis=0, return_inverse=True)
    tri = inv.reshape(-1, 3).astype(np.int64)
    nt, nv = len(tri), len(xy)
    a, b = tri, tri[:, _NEXT]
    key = (np.minimum(a, b) * nv + np.maximum(a, b)).ravel()
    order = np.argsort(key, kind="stable")
    sk = key[order]
    same = np.flatnonzero(sk[1:] == sk[:-1])
    i, j = order[same], order[same + 1]
    nbr = np.full(nt * 3, -1, dtype=np.int64)
    nbe = np.zeros(nt * 3, dtype=np.int64)
    nbr[i], nbe[i] = j // 3, j % 3
    nbr[j], nbe[j] = i // 3, i % 3
    return Mesh(xy, tri, nbr.reshape(nt, 3), nbe.reshape(nt, 3), built_tree(polys))


def in_wedge(
    p: FloatArray, r: FloatArray, ell: FloatArray, q: FloatArray
) -> tuple[BoolArray, BoolArray]:
    """Whether ``q`` is in the window from ``p`` between rays to ``r`` and ``ell``.

    All ``(k, 2)``. Returns ``(inside, certain)``: inside within the angular tolerance, and
    inside by more than it. A ``q`` equal to ``p`` is certainly inside.
    """
    qx, qy = q[:, 0] - p[:, 0], q[:, 1] - p[:, 1]
    rx, ry = r[:, 0] - p[:, 0], r[:, 1] - p[:, 1]
    lx, ly = ell[:, 0] - p[:, 0], ell[:, 1] - p[:, 1]
    o_r = rx * qy - ry * qx
    o_l = qx * ly - qy * lx
    nq = np.hypot(qx, qy)
    t_r = EPS * np.hypot(rx, ry) * nq
    t_l = EPS * np.hypot(lx, ly) * nq
    at_p = nq == 0
    inside = ((o_r >= -t_r) & (o_l >= -t_l)) | at_p
    certain = ((o_r > t_r) & (o_l > t_l)) | at_p
    return inside, certain


@dataclass
class Expansion:
    """What a triangular expansion saw.

    Attributes
    ----------
    hit_src, hit_vertex, hit_certain
        ``(h,)`` each: source ``hit_src[i]`` sees mesh vertex ``hit_vertex[i]`` (certainly, or
        within the tolerance). Pairs may repeat.
    entry_tri, entry_src, entry_r, entry_l
        ``(e,)`` each (only with ``keep_entries``): source ``entry_src[i]`` sees the part of
        triangle ``entry_tri[i]`` inside its window, rays to ray points ``entry_r[i]`` and
        ``entry_l[i]``.
    """

    hit_src: IntArray
    hit_vertex: IntArray
    hit_certain: BoolArray
    entry_tri: IntArray
    entry_src: IntArray
    entry_r: IntArray
    entry_l: IntArray


def expand(
    mesh: Mesh,
    ray_xy: FloatArray,
    src_xy: FloatArray,
    state: tuple[IntArray, IntArray, IntArray, IntArray, IntArray],
    *,
    keep_entries: bool,
    keep_vertex: BoolArray | None = None,
) -> Expansion:
    """Triangular expansion of many sources in lock step.

    Parameters
    ----------
    mesh
        The triangulation.
    ray_xy
        ``(NR, 2)`` points the window rays aim at: the mesh vertices first (``NR >= NV``, the
        expansion clips windows at vertices), then any extra points the initial windows use.
    src_xy
        ``(S, 2)`` sources.
    state
        Initial states ``(src, tri, edge, r, l)``, ``(k,)`` each: source ``src`` looks out of
        triangle ``tri`` through its local edge ``edge`` (a portal) within the window of rays
        to ``ray_xy[r]`` and ``ray_xy[l]``.
    keep_entries
        Record every triangle entered with its window (see :class:`Expansion`).
    keep_vertex
        ``(NV,)`` which vertices' hits to report (default all).
    """
    s, t, k, r, ell = state
    hs: list[IntArray] = []
    hv: list[IntArray] = []
    hc: list[BoolArray] = []
    es: list[IntArray] = []
    et: list[IntArray] = []
    er: list[IntArray] = []
    el: list[IntArray] = []
    xy, tri, nbr, nbe = mesh.xy, mesh.tri, mesh.nbr, mesh.nbe
    while len(s):
        t2 = nbr[t, k]
        k2 = nbe[t, k]
        if keep_entries:
            et.append(t2)
            es.append(s)
            er.append(r)
            el.append(ell)
        w = tri[t2, _PREV[k2]]
        p = src_xy[s]
        px, py = p[:, 0], p[:, 1]
        wx, wy = xy[w, 0] - px, xy[w, 1] - py
        rp, lp = ray_xy[r], ray_xy[ell]
        rx, ry = rp[:, 0] - px, rp[:, 1] - py
        lx, ly = lp[:, 0] - px, lp[:, 1] - py
        o_r = rx * wy - ry * wx
        o_l = wx * ly - wy * lx
        nw = np.hypot(wx, wy)
        t_r = EPS * np.hypot(rx, ry) * nw
        t_l = EPS * np.hypot(lx, ly) * nw
        in_r = o_r >= -t_r
        in_l = o_l >= -t_l
        vis = in_r & in_l
        if keep_vertex is not None:
            vis &= keep_vertex[w]
        if vis.any():
            hs.append(s[vis])
            hv.append(w[vis])
            hc.append((o_r[vis] > t_r[vis]) & (o_l[vis] > t_l[vis]))
        # The right child looks through edge (a, w), the left one through (w, b); each keeps
        # the part of the window on its side of w, clamped to zero width when w is within the
        # tolerance outside the window (never inverted).
        kr, kl = _NEXT[k2], _PREV[k2]
        go_r = in_r & (nbr[t2, kr] >= 0)
        go_l = in_l & (nbr[t2, kl] >= 0)
        l_r = np.where(o_r < 0, r, np.where(o_l >= 0, w, ell))
        r_l = np.where(o_l < 0, ell, np.where(o_r >= 0, w, r))
        s = np.concatenate([s[go_r], s[go_l]])
        t = np.concatenate([t2[go_r], t2[go_l]])
        k = np.concatenate([kr[go_r], kl[go_l]])
        r = np.concatenate([r[go_r], r_l[go_l]])
        ell = np.concatenate([l_r[go_r], ell[go_l]])

    def cat(parts: list[IntArray]) -> IntArray:
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)

    return Expansion(
        hit_src=cat(hs),
        hit_vertex=cat(hv),
        hit_certain=np.concatenate(hc) if hc else np.zeros(0, dtype=bool),
        entry_tri=cat(et),
        entry_src=cat(es),
        entry_r=cat(er),
        entry_l=cat(el),
    )


class LegTester:
    """Exact test of straight legs against obstacles and a geofence (shapely).

    A leg is **free** when it does not meet the interior of the obstacles and, with a fence,
    lies in the closed fence: legs along an obstacle's boundary, or grazing a corner, are
    free. Only the legs the expansion cannot decide come here, so shapely's exact predicates
    (on prepared copies of the obstacles and fence, each thread its own: the flight graph is
    shared between the service's threads, :mod:`planner.prepared`) are fast enough.

    Parameters
    ----------
    obstacles
        (Multi)polygon of the obstacles (left unprepared).
    fence
        Optional polygon the legs must stay in.
    """

    def __init__(self, obstacles: BaseGeometry, fence: BaseGeometry | None) -> None:
        self._prepared = PerThread(
            lambda: (prepared_copy(obstacles), None if fence is None else prepared_copy(fence))
        )

    @property
    def obstacles(self) -> BaseGeometry:
        return self._prepared.get()[0]

    @property
    def fence(self) -> BaseGeometry | None:
        return self._prepared.get()[1]

    def free_points(self, pts: FloatArray) -> BoolArray:
        """``(k,)`` points in the closed free region: not inside an obstacle, in the fence."""
        ok: BoolArray = ~np.asarray(
            shapely.contains_xy(self.obstacles, pts[:, 0], pts[:, 1]), dtype=bool
        )
        if self.fence is not None:
            ok &= np.asarray(shapely.intersects_xy(self.fence, pts[:, 0], pts[:, 1]), dtype=bool)
        return ok

    def free(self, a: FloatArray, b: FloatArray) -> BoolArray:
        """Whether each leg ``a[i] -> b[i]`` (``(k, 2)`` each) is free; ``(k,)``.

        A zero-length leg is free iff its point is; any other is blocked iff it meets the
        obstacles' interior (``relate_pattern`` ``T********``) or leaves the fence.
        """
        ok = np.zeros(len(a), dtype=bool)
        zero = np.all(a == b, axis=1)
        ok[zero] = self.free_points(a[zero])
        nz = np.flatnonzero(~zero)
        if len(nz):
            lines = shapely.linestrings(np.stack([a[nz], b[nz]], axis=1))
            free = ~shapely.relate_pattern(self.obstacles, lines, "T********")
            if self.fence is not None:
                free &= shapely.covers(self.fence, lines)
            ok[nz] = free
        return ok


def spans(lo: IntArray, hi: IntArray) -> tuple[IntArray, IntArray]:
    """Every position in the half-open spans ``[lo[i], hi[i])``: ``(i, position)``, flat."""
    cnt = hi - lo
    which = np.repeat(np.arange(len(lo)), cnt)
    first = np.cumsum(cnt) - cnt
    pos = lo[which] + np.arange(int(cnt.sum())) - first[which]
    return which, pos


class BoundedCache(Generic[T]):
    """A map that forgets its least recently used entries past a budget in bytes; safe to
    share between threads (a mission plans in a worker thread)."""

    def __init__(self, budget_bytes: int) -> None:
        self.budget = int(budget_bytes)
        self.used = 0
        self._items: OrderedDict[bytes, tuple[T, int]] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._items)

    def get(self, key: bytes) -> T | None:
        """The value, now the most recently used, or ``None``."""
        with self._lock:
            item = self._items.get(key)
            if item is None:
                return None
            self._items.move_to_end(key)
            return item[0]

    def put(self, key: bytes, value: T, nbytes: int) -> None:
        """Keep ``value`` (of ``nbytes``), forgetting the oldest entries to stay in budget;
        a value larger than the whole budget is not kept."""
        if nbytes > self.budget:
            return
        with self._lock:
            old = self._items.pop(key, None)
            if old is not None:
                self.used -= old[1]
            self._items[key] = (value, nbytes)
            self.used += nbytes
            while self.used > self.budget:
                _, (_, size) = self._items.popitem(last=False)
                self.used -= size
