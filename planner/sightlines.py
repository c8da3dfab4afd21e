r"""The sight-line kernel of :mod:`planner.visibility`: only the edges a sight line can meet.

A sight line is tested against the edges that can intersect its ground segment, found in two
conservative steps, then decided by sign tests or, where these cannot decide, exactly.

1. **Edges near the point.** A route point ``p`` is joined to its guards within reach, the
   farthest at ``R``; the edge R-tree (:attr:`planner.scene.Scene.edge_tree`) gives the edges
   whose box meets the square ``p +- R``.
2. **Edges in the guard's direction.** A segment ``p g`` can meet an edge only if the direction
   of ``g`` seen from ``p`` lies in the angular interval the edge subtends from ``p``, and only
   if ``|g - p|`` is at least the edge's distance from ``p``. The guards of ``p`` are sorted by
   angle, so the guards in an edge's interval are one or two contiguous runs
   (``searchsorted``); the triples (point, guard, edge) that survive are tested. Intervals are
   widened by ``ANGLE_SLACK`` and distances shrunk by ``DIST_SLACK * L``, far past rounding;
   an edge passing within ``NEAR * L`` of ``p`` (or subtending more than 3 rad) takes every
   guard of ``p``. Both steps only drop edges that cannot meet the segment, so the answer is
   that of testing every edge.
3. **Sign tests.** With :math:`o_a, o_b` the signed areas of the edge's ends against the sight
   line and :math:`d_P, d_G` those of the endpoints against the edge's line, each taken with a
   tolerance ``tol = TOL_REL L^2`` (``L`` the scale of the centred coordinates, so every
   non-zero sign is the exact one), a triple is a *proper crossing* when ``s(o_a) s(o_b) = -1``
   and ``s(d_P) s(d_G) = -1``, *no crossing* when ``s(o_a) = s(o_b) != 0`` or
   ``s(d_P) = s(d_G) != 0``, and *undecided* otherwise: a vertex on (or within the band of) the
   sight line, an endpoint on an edge, a wall along the line. A proper crossing blocks when the
   sight line is still below the roof there, :math:`h |d_P| < H (|d_P| + |d_G|)`; within
   ``tol`` of equality it is undecided too.
4. **Pairs.** A pair is blocked if some triple blocks (a proper crossing below the roof always
   enters the interior, whatever else the line does); else, if some triple is undecided, it is
   recomputed exactly with shapely against the buildings of its triples; else it is visible:
   every meeting of the segment with a boundary is then a proper crossing, and the first entry
   into a footprint is among the crossings tested. A point strictly inside a footprint is hidden
   from every guard (found exactly with the building R-tree).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely

from planner.scene import Scene

__all__ = ["Pairs", "blocked_pairs", "exact_blocked", "pairs_within"]

#: Relative tolerance of the sign tests (signed areas below ``TOL_REL * L**2`` are "zero").
TOL_REL = 1e-9
#: Angular widening of an edge's interval, radians (rounding errors are below 1e-9 rad here).
ANGLE_SLACK = 1e-7
#: Relative slack of the distance and box tests (times ``L``).
DIST_SLACK = 1e-6
#: An edge within this relative distance (times ``L``) of the point is tested for every guard.
NEAR = 4e-6
#: Triples tested per batch (bounds memory: about 100 bytes a triple).
CHUNK_TRIPLES = 1_000_000
#: Angular key of point ``i`` is ``i * KEY_STRIDE + angle + pi``; ``2 pi < KEY_STRIDE``.
KEY_STRIDE = 8.0

IntArray = npt.NDArray[np.intp]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def _sign(values: FloatArray, tol: float) -> npt.NDArray[np.int8]:
    out: npt.NDArray[np.int8] = (values > tol).astype(np.int8)
    out -= (values < -tol).astype(np.int8)
    return out


@dataclass(frozen=True, eq=False)
class Pairs:
    """Sight lines to decide, sorted by point.

    Attributes
    ----------
    i, j
        ``(K,)`` point and guard index of each sight line.
    d
        ``(K, 2)`` guard minus point.
    rho
        ``(K,)`` horizontal length ``|d|``.
    """

    i: IntArray
    j: IntArray
    d: FloatArray
    rho: FloatArray

    def __getitem__(self, sel: IntArray) -> Pairs:
        return Pairs(self.i[sel], self.j[sel], self.d[sel], self.rho[sel])


def pairs_within(
    pts: FloatArray, gds: FloatArray, max_distance_m: float | None
) -> tuple[BoolArray, Pairs]:
    """The ``(m, n)`` mask of pairs at most ``max_distance_m`` apart (every pair for ``None``)
    and those pairs.

    The test is ``np.hypot(p - g) <= max_distance_m``; only pairs within a relative ``1e-9``
    of the distance need the ``hypot``, the others are settled on squared distances.
    """
    m, n = len(pts), len(gds)
    dx = gds[None, :, 0] - pts[:, None, 0]
    dy = gds[None, :, 1] - pts[:, None, 1]
    d2 = dx * dx
    d2 += dy * dy
    if max_distance_m is None:
        within = np.ones((m, n), dtype=bool)
    else:
        md2 = max_distance_m * max_distance_m
        within = d2 <= md2
        band = np.abs(d2 - md2) <= 1e-9 * md2
        if band.any():
            within[band] = np.hypot(dx[band], dy[band]) <= max_distance_m
    flat = np.flatnonzero(within)
    d = np.stack([dx.ravel()[flat], dy.ravel()[flat]], axis=1)
    pairs = Pairs(flat // max(n, 1), flat % max(n, 1), d, np.sqrt(d2.ravel()[flat]))
    return within, pairs


def blocked_pairs(
    scene: Scene,
    pts: FloatArray,
    gds: FloatArray,
    pairs: Pairs,
    altitude_m: float,
) -> BoolArray:
    """Occlusion of the sight lines from ``pts[pairs.i]`` to drones at ``gds[pairs.j]``.

    Parameters
    ----------
    scene
        The buildings (at least one).
    pts, gds
        ``(m, 2)`` route points and ``(n, 2)`` guards, validated, scene coordinates.
    pairs
        The ``K`` sight lines to decide (see :func:`pairs_within`).
    altitude_m
        Drone altitude ``h > 0``.

    Returns
    -------
    ``(K,)`` bool array, true where the sight line is blocked under the rule of
    :mod:`planner.visibility`.
    """
    K = len(pairs.i)
    blocked = np.zeros(K, dtype=bool)
    if K == 0:
        return blocked
    hidden = _strictly_inside(scene, pts)
    blocked[hidden[pairs.i]] = True
    live = np.flatnonzero(~blocked)
    if len(live) == 0:
        return blocked
    sub = pairs[live]
    cast = _Cast(scene, pts, sub, altitude_m)
    sub_blocked, (pk, bk) = cast.run()
    blocked[live] = sub_blocked
    if len(pk):
        hit = exact_blocked(scene, pts[sub.i[pk]], gds[sub.j[pk]], bk, altitude_m)
        blocked[live[pk[hit]]] = True
    return blocked


def _strictly_inside(scene: Scene, pts: FloatArray) -> BoolArray:
    """``(m,)`` points strictly inside some footprint (not in a courtyard, not on a wall)."""
    out = np.zeros(len(pts), dtype=bool)
    # "within" is the strict interior: a point on a wall or a shared wall is not within.
    hit = scene.building_tree.query(shapely.points(pts), predicate="within")[0]
    out[hit] = True
    return out


class _Cast:
    """One batch of pairs: centred coordinates, the angular filter and the sign tests."""

    def __init__(self, scene: Scene, pts: FloatArray, pairs: Pairs, h: float) -> None:
        self.scene, self.pts, self.h = scene, pts, h
        edges = _centred_edges(scene)
        self.A, self.AB, self.H = edges.A, edges.AB, edges.H
        self.pi, self.D, self.rho = pairs.i, pairs.d, pairs.rho
        self.P = P = pts - edges.origin
        # |g| <= |p| + |g - p|: a bound on the guards' extent without touching them
        reach = float(np.abs(P).max()) + float(pairs.rho.max())
        self.scale = L = max(edges.scale, reach)
        self.tol = TOL_REL * L * L

    def run(self) -> tuple[BoolArray, tuple[IntArray, IntArray]]:
        """``(K,)`` blocked by a sign test, and the undecided (pair, building) to recompute."""
        K = len(self.pi)
        blocked = np.zeros(K, dtype=bool)
        undecided = np.zeros(K, dtype=bool)
        und_k: list[IntArray] = []
        und_e: list[IntArray] = []
        for tk, te in self._triples():
            tb, tu = self._signs(tk, te)
            blocked[tk[tb]] = True
            undecided[tk[tu]] = True
            und_k.append(tk[tu])
            und_e.append(te[tu])
        if not und_k:
            return blocked, (np.zeros(0, np.intp), np.zeros(0, np.intp))
        k = np.concatenate(und_k)
        e = np.concatenate(und_e)
        keep = ~blocked[k]
        # The buildings an undecided pair must be recomputed against: those of its triples
        # (decided triples of other buildings cannot block, a decided blocking one settles it).
        kb = np.unique(np.stack([k[keep], self.scene.edge_buildings[e[keep]]]), axis=1)
        return blocked, (kb[0], kb[1])

    def _triples(self) -> list[tuple[IntArray, IntArray]]:
        """Batches of ``(pair, edge)`` index arrays: every edge that can meet a pair's segment
        (and some that cannot)."""
        P, pi, L = self.P, self.pi, self.scale
        m = len(P)
        # Sort the pairs by (point, angle): one non-decreasing float key.
        phi = np.arctan2(self.D[:, 1], self.D[:, 0])
        key = pi * KEY_STRIDE + (phi + math.pi)
        order = np.argsort(key)
        key_sorted = key[order]
        # Each point's farthest guard (pairs come sorted by point); the edges within reach.
        pts_used, first = np.unique(pi, return_index=True)
        reach = np.zeros(m)
        reach[pts_used] = np.maximum.reduceat(self.rho, first)
        r = reach[pts_used] + DIST_SLACK * L
        orig = self.pts[pts_used]
        boxes = shapely.box(orig[:, 0] - r, orig[:, 1] - r, orig[:, 0] + r, orig[:, 1] + r)
        q_pt, q_e = self.scene.edge_tree.query(boxes)
        pt = pts_used[q_pt]
        ua = self.A[q_e] - P[pt]
        ub = ua + self.AB[q_e]
        dist = _point_segment_distance(ua, self.AB[q_e])
        near = dist <= reach[pt] + DIST_SLACK * L
        pt, q_e, ua, ub, dist = pt[near], q_e[near], ua[near], ub[near], dist[near]
        lo_key, hi_key, lo2, hi2 = self._arcs(pt, ua, ub, dist, m)
        lo = np.searchsorted(key_sorted, lo_key, side="left")
        hi = np.searchsorted(key_sorted, hi_key, side="right")
        lo2i = np.searchsorted(key_sorted, lo2, side="left")
        hi2i = np.searchsorted(key_sorted, hi2, side="right")
        starts = np.concatenate([lo, lo2i])
        counts = np.concatenate([hi - lo, np.maximum(hi2i - lo2i, 0)])
        edge = np.concatenate([q_e, q_e])
        dmin = np.concatenate([dist, dist]) - DIST_SLACK * L
        out: list[tuple[IntArray, IntArray]] = []
        if len(counts) == 0:
            return out
        cum = np.cumsum(counts)
        cuts = np.searchsorted(cum, np.arange(CHUNK_TRIPLES, int(cum[-1]), CHUNK_TRIPLES))
        for rows in np.split(np.arange(len(counts)), np.unique(cuts + 1)):
            c = counts[rows]
            total = int(c.sum())
            if total == 0:
                continue
            # Run r covers sorted positions starts[r] .. starts[r] + counts[r] - 1.
            offs = np.repeat(starts[rows] - (np.cumsum(c) - c), c) + np.arange(total)
            tk = order[offs]
            te = np.repeat(edge[rows], c)
            # A segment shorter than the edge's distance cannot reach it.
            keep = self.rho[tk] >= np.repeat(dmin[rows], c)
            out.append((tk[keep], te[keep]))
        return out

    def _arcs(
        self, pt: IntArray, ua: FloatArray, ub: FloatArray, dist: FloatArray, m: int
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Key ranges ``[lo, hi]`` (and a second range for intervals wrapping past ``pi``;
        empty as ``lo2 > hi2``) of the directions each edge subtends from its point."""
        ta = np.arctan2(ua[:, 1], ua[:, 0])
        tb = np.arctan2(ub[:, 1], ub[:, 0])
        delta = np.mod(tb - ta + math.pi, 2 * math.pi) - math.pi
        start = np.where(delta >= 0, ta, tb) - ANGLE_SLACK
        end = start + np.abs(delta) + 2 * ANGLE_SLACK
        wrap_low = start < -math.pi
        start = np.where(wrap_low, start + 2 * math.pi, start)
        end = np.where(wrap_low, end + 2 * math.pi, end)
        # Rounding of the float keys is below 2.2e-16 * KEY_STRIDE * m: inside the slack for
        # m below ten million points, and the 8 - 2 pi gap keeps each range within its point.
        base = pt * KEY_STRIDE + math.pi
        lo = base + start
        hi = base + np.minimum(end, math.pi)
        over = end > math.pi
        lo2 = np.where(over, base - math.pi, np.inf)
        hi2 = np.where(over, base + end - 2 * math.pi, -np.inf)
        # Too close (or too wide) to trust an angle: every guard of the point.
        full = (dist <= NEAR * self.scale) | (np.abs(delta) > 3.0)
        lo = np.where(full, pt * KEY_STRIDE - 1.0, lo)
        hi = np.where(full, pt * KEY_STRIDE + 2 * math.pi + 1.0, hi)
        lo2 = np.where(full, np.inf, lo2)
        hi2 = np.where(full, -np.inf, hi2)
        f8 = np.float64
        return (
            lo.astype(f8, copy=False),
            hi.astype(f8, copy=False),
            lo2.astype(f8, copy=False),
            hi2.astype(f8, copy=False),
        )

    def _signs(self, tk: IntArray, te: IntArray) -> tuple[BoolArray, BoolArray]:
        """``(T,)`` blocked and undecided, triple by triple (see the module docstring)."""
        tol, h = self.tol, self.h
        P = self.P[self.pi[tk]]
        D = self.D[tk]
        ua = self.A[te] - P
        AB = self.AB[te]
        # orient(p, g, a) and orient(p, g, b): the edge's ends against the sight line.
        oa = D[:, 0] * ua[:, 1] - D[:, 1] * ua[:, 0]
        ob = oa + (D[:, 0] * AB[:, 1] - D[:, 1] * AB[:, 0])
        # orient(a, b, p) and orient(a, b, g): the endpoints against the edge's line.
        dP = AB[:, 1] * ua[:, 0] - AB[:, 0] * ua[:, 1]
        dG = dP + (AB[:, 0] * D[:, 1] - AB[:, 1] * D[:, 0])
        sa, sb = _sign(oa, tol), _sign(ob, tol)
        sP, sG = _sign(dP, tol), _sign(dG, tol)
        crossing = (sa * sb == -1) & (sP * sG == -1)
        apart = ((sa == sb) & (sa != 0)) | ((sP == sG) & (sP != 0))
        undecided = ~crossing & ~apart
        blocked = crossing.copy()
        H = self.H[te]
        low = crossing & (h > H)
        if low.any():
            # Crossing at t_e = |dP| / (|dP| + |dG|) below the roof iff |dG| > k |dP|.
            Hl = H[low]
            k = (h - Hl) / Hl
            gap = np.abs(dG[low]) - k * np.abs(dP[low])
            blocked[low] = gap > tol * (1.0 + k)
            undecided[low] = np.abs(gap) <= tol * (1.0 + k)
        return blocked, undecided


@dataclass(frozen=True, eq=False)
class _Edges:
    """The scene's edges centred on its bounds: ``A`` ``(E, 2)`` first ends, ``AB`` ``(E, 2)``
    directions, ``H`` ``(E,)`` roof heights, and the scale of the centred scene."""

    origin: FloatArray
    A: FloatArray
    AB: FloatArray
    H: FloatArray
    scale: float


def _centred_edges(scene: Scene) -> _Edges:
    """:class:`_Edges` of ``scene``, memoized on the (immutable) scene instance."""
    memo: _Edges | None = scene.__dict__.get("_sightline_edges")
    if memo is None:
        segs, heights = scene.edges
        x0, y0, x1, y1 = scene.bounds
        origin = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        A = segs[:, 0] - origin
        scale = max(1.0, (x1 - x0) / 2, (y1 - y0) / 2, float(np.abs(A).max()))
        memo = _Edges(origin, A, segs[:, 1] - segs[:, 0], heights, scale)
        scene.__dict__["_sightline_edges"] = memo
    return memo


def _point_segment_distance(u: FloatArray, ab: FloatArray) -> FloatArray:
    """``(k,)`` distance from the origin to the segments ``u + s ab``, ``s in [0, 1]``."""
    len2 = np.einsum("ij,ij->i", ab, ab)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(-np.einsum("ij,ij->i", u, ab) / len2, 0.0, 1.0)
    s = np.where(len2 > 0, s, 0.0)
    c = u + s[:, None] * ab
    out: FloatArray = np.hypot(c[:, 0], c[:, 1])
    return out


def exact_blocked(
    scene: Scene,
    points: FloatArray,
    guards: FloatArray,
    buildings: IntArray,
    altitude_m: float,
) -> BoolArray:
    """Exact (shapely) occlusion of ``k`` sight lines, each by one building.

    Used for the few pairs the sign tests cannot decide; the same construction as the
    reference oracle: the segment up to where the sight line reaches the roof must not meet
    the footprint's interior (courtyards are not interior).

    Parameters
    ----------
    points, guards
        ``(k, 2)`` paired endpoints.
    buildings
        ``(k,)`` index of the building each sight line is tested against.
    altitude_m
        Drone altitude.

    Returns
    -------
    ``(k,)`` bool array, true where the building blocks the sight line.
    """
    k = len(points)
    out = np.zeros(k, dtype=bool)
    if k == 0:
        return out
    polys = scene.building_tree.geometries[buildings]
    heights = np.array([b.occlusion_height_m for b in scene.buildings])[buildings]
    d = guards - points
    vertical = np.all(d == 0, axis=1)
    t_roof = np.minimum(1.0, heights / altitude_m)[:, None]
    ends = points + t_roof * d
    slanted = ~vertical
    if slanted.any():
        lines = shapely.linestrings(np.stack([points, ends], axis=1)[slanted])
        out[slanted] = shapely.relate_pattern(polys[slanted], lines, "T********")
    if vertical.any():
        pv = points[vertical]
        out[vertical] = shapely.contains_xy(polys[vertical], pv[:, 0], pv[:, 1])
    return out
