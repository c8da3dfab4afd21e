"""The dense sight-line kernel parade-guard used before :mod:`planner.sightlines` (benchmark only).

Kept, as :mod:`benchmarks.baseline` keeps the naive step, so that :mod:`benchmarks.sight` can
time the new kernel against it in the same process. It is the kernel of ``planner/visibility.py``
at commit 413ad58 with one fix: edges wrap ring by ring (that kernel wrapped them building by
building, wrong for courtyards), so both kernels give the same (exact) answer. Guards in tiles,
every (guard, point) pair against every edge of every building near its tile.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely

from planner.errors import PlannerInputError
from planner.scene import Scene

__all__ = ["SightCache", "line_of_sight"]

#: Relative tolerance of the sign tests (signed areas below ``TOL_REL * L**2`` are "zero").
TOL_REL = 1e-9
#: Target number of elements per (guards x points x edges) chunk.
CHUNK_ELEMENTS = 1_500_000
#: Target number of guards per spatial tile.
TILE_GUARDS = 128
#: Batches of at most this many points are ray-cast point by point instead of by tile.
POINT_BLOCKS = 8


def validate_points(points: npt.ArrayLike, name: str) -> npt.NDArray[np.float64]:
    """Return ``points`` as a finite ``(k, 2)`` float array or raise naming ``name``."""
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PlannerInputError(name, f"not an array of (x, y) points: {exc}") from None
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise PlannerInputError(name, f"must have shape (k, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PlannerInputError(name, "contains a NaN or infinite coordinate")
    return arr


def _validate_altitude(altitude_m: float) -> float:
    h = float(altitude_m)
    if not math.isfinite(h) or h <= 0:
        raise PlannerInputError("altitude_m", f"must be finite and > 0, got {altitude_m}")
    return h


def _sign(values: npt.NDArray[np.float64], tol: float) -> npt.NDArray[np.int8]:
    out: npt.NDArray[np.int8] = (values > tol).astype(np.int8)
    out -= (values < -tol).astype(np.int8)
    return out


def line_of_sight(
    scene: Scene,
    points: npt.ArrayLike,
    guards: npt.ArrayLike,
    altitude_m: float,
    *,
    max_distance_m: float | None = None,
) -> npt.NDArray[np.bool_]:
    """Which route points each drone sees, under the occlusion rule of this module.

    Parameters
    ----------
    scene
        The buildings.
    points
        ``(m, 2)`` route points on the ground, ENU metres.
    guards
        ``(n, 2)`` drone positions (ground projection), ENU metres.
    altitude_m
        Flight altitude :math:`h > 0` of every drone, metres above the ground.
    max_distance_m
        If given, only pairs at most this far apart (horizontally) are ray-cast; farther pairs
        are reported not visible. Coverage passes the camera's horizontal reach, beyond which
        coverage is zero anyway.

    Returns
    -------
    ``(m, n)`` bool array
        ``out[i, j]`` is true iff point ``i`` is visible from a drone at ``guards[j]`` (and,
        with ``max_distance_m``, within that distance).

    Notes
    -----
    Guards are processed in square tiles (about ``TILE_GUARDS`` each); for each tile only the
    points within ``max_distance_m`` of it and the buildings whose bounding box meets the
    tile-and-points box take part, which cuts the work several-fold in a city.
    """
    pts = validate_points(points, "points")
    gds = validate_points(guards, "guards")
    h = _validate_altitude(altitude_m)
    m, n = len(pts), len(gds)
    if max_distance_m is not None:
        md = float(max_distance_m)
        if math.isnan(md) or md < 0:
            raise PlannerInputError("max_distance_m", f"must be >= 0 or None, got {max_distance_m}")
    if m == 0 or n == 0 or not scene.buildings:
        out = np.ones((m, n), dtype=bool)
        if max_distance_m is not None:
            out &= np.hypot(*(pts[:, None, :] - gds[None, :, :]).transpose(2, 0, 1)) <= md
        return out

    prep = _GuardSet(scene, gds)
    return prep.line_of_sight(pts, h, max_distance_m)


class _GuardSet:
    """The scene- and guard-dependent half of :func:`line_of_sight`, reusable across calls.

    Coordinates are centred on the scene bounds; the sign tolerance is set from the extent of
    the bounds, the guards and the footprints (a call with points beyond it rebuilds).
    """

    def __init__(self, scene: Scene, gds: npt.NDArray[np.float64], extent: float = 0.0) -> None:
        self.scene = scene
        self.gds = gds
        segs, self.heights = scene.edges
        x0, y0, x1, y1 = scene.bounds
        self.origin = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        G = gds - self.origin
        A = segs[:, 0] - self.origin
        B = segs[:, 1] - self.origin
        self.scale = max(
            1.0,
            extent,
            (x1 - x0) / 2,
            (y1 - y0) / 2,
            float(np.abs(G).max()),
            float(np.abs(A).max()),
        )
        tol = self.tol = TOL_REL * self.scale * self.scale
        self.G, self.A = G, A
        # Vertices: edges of a building are consecutive, edge e runs from vertex e to next(e).
        counts = [sum(len(r) for r in b.rings) for b in scene.buildings]
        first = np.concatenate([[0], np.cumsum(counts)]).astype(np.intp)
        ring_sizes = [len(r) for b in scene.buildings for r in b.rings]
        ring_first = np.concatenate([[0], np.cumsum(ring_sizes)]).astype(np.intp)
        self.nxt = np.empty(len(A), dtype=np.intp)
        for r0, r1 in itertools.pairwise(ring_first):  # every ring wraps on itself
            self.nxt[r0:r1] = np.roll(np.arange(r0, r1), -1)
        self.b_lo = np.empty((len(counts), 2))
        self.b_hi = np.empty((len(counts), 2))
        for b, (s0, s1) in enumerate(itertools.pairwise(first)):
            self.b_lo[b] = A[s0:s1].min(axis=0)
            self.b_hi[b] = A[s0:s1].max(axis=0)
        self.b_edges = [np.arange(s0, s1) for s0, s1 in itertools.pairwise(first)]
        self.AB = AB = B - A
        self.edge_len2 = np.einsum("ij,ij->i", AB, AB)
        # Signed areas of the guards against each edge line: (n, E).
        dG = AB[None, :, 0] * (G[:, None, 1] - A[None, :, 1]) - AB[None, :, 1] * (
            G[:, None, 0] - A[None, :, 0]
        )
        self.sG = _sign(dG, tol)
        self.adG = np.abs(dG)
        # edges x guards copies for the one-point casts (numpy's inner loops over guards)
        self.sGT = np.ascontiguousarray(self.sG.T)
        self.adGT = np.ascontiguousarray(self.adG.T)
        self.GT = np.ascontiguousarray(G.T)
        self.exact_cols = self._on_edge_band(G, self.sG)
        self.tiles = _tiles(G)
        self.tile_lo = np.array([G[t].min(axis=0) for t in self.tiles])
        self.tile_hi = np.array([G[t].max(axis=0) for t in self.tiles])

    def _on_edge_band(
        self, X: npt.NDArray[np.float64], s: npt.NDArray[np.int8]
    ) -> npt.NDArray[np.bool_]:
        """Rows of ``X`` within the tolerance band of some edge (not only of its line)."""
        near = s == 0
        if not near.any():
            return np.zeros(len(X), dtype=bool)
        r, e = np.nonzero(near)
        proj = np.einsum("ij,ij->i", X[r] - self.A[e], self.AB[e]) / self.edge_len2[e]
        slack = 1e-6 + math.sqrt(self.tol) / np.sqrt(self.edge_len2[e])
        hit = (proj >= -slack) & (proj <= 1 + slack)
        out = np.zeros(len(X), dtype=bool)
        out[r[hit]] = True
        return out

    def line_of_sight(
        self, pts: npt.NDArray[np.float64], h: float, max_distance_m: float | None
    ) -> npt.NDArray[np.bool_]:
        """``(m, n)`` line of sight of validated points at altitude ``h``."""
        P = pts - self.origin
        if len(P) and float(np.abs(P).max()) > self.scale:
            wider = _GuardSet(self.scene, self.gds, extent=float(np.abs(P).max()))
            return wider.line_of_sight(pts, h, max_distance_m)
        scene, G, A, AB, tol = self.scene, self.G, self.A, self.AB, self.tol
        heights = self.heights
        m, n, E = len(P), len(G), len(A)
        verts = A

        # Signed areas of the points against each edge line: (m, E).
        dP = AB[None, :, 0] * (P[:, None, 1] - A[None, :, 1]) - AB[None, :, 1] * (
            P[:, None, 0] - A[None, :, 0]
        )
        sP = _sign(dP, tol)
        adP = np.abs(dP)

        # Height test for edges of buildings lower than the drone: |dG| > k |dP|, k = (h - H) / H.
        k_all = np.where(heights < h, (h - heights) / np.where(heights < h, heights, 1.0), 0.0)

        # Rows to recompute exactly: points inside or on a footprint / within an edge's band.
        exact_rows = self._on_edge_band(P, sP)
        exact_rows |= shapely.intersects_xy(scene.footprints, pts[:, 0], pts[:, 1])

        # orient(p_i, g, v) = g_x (v_y - p_y) - g_y (v_x - p_x) + (p_y v_x - p_x v_y): affine in g.
        coef = np.empty((3, m, E))
        coef[0] = verts[None, :, 1] - P[:, None, 1]
        coef[1] = -(verts[None, :, 0] - P[:, None, 0])
        coef[2] = P[:, None, 1] * verts[None, :, 0] - P[:, None, 0] * verts[None, :, 1]

        maxd = math.inf if max_distance_m is None else float(max_distance_m)
        blocked = np.zeros((n, m), dtype=bool)
        exact_pairs: list[tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]] = []
        cast = _Cast(P, coef, sP, adP, k_all, blocked, exact_pairs)
        if m <= POINT_BLOCKS:
            for i in range(m):
                self._cast_point(cast, i, maxd)
        else:
            for guards, isub, near_b in self._tile_blocks(P, maxd):
                self._cast_block(cast, guards, isub, near_b)

        # Exact recomputation of the undecided pairs.
        pair_mask = np.zeros((n, m), dtype=bool)
        for jj, ii in exact_pairs:
            pair_mask[jj, ii] = True
        pair_mask[:, exact_rows] = True
        pair_mask[self.exact_cols, :] = True
        within: npt.NDArray[np.bool_] | None = None
        if math.isfinite(maxd):
            dx = G[:, None, 0] - P[None, :, 0]
            dy = G[:, None, 1] - P[None, :, 1]
            within = dx * dx + dy * dy <= maxd * maxd
            pair_mask &= within
        if pair_mask.any():
            jj, ii = np.nonzero(pair_mask)
            blocked[jj, ii] = exact_blocked(scene, pts[ii], self.gds[jj], h)
        vis = ~blocked
        if within is not None:
            vis &= within
        return np.ascontiguousarray(vis.T)

    def _tile_blocks(
        self, P: npt.NDArray[np.float64], maxd: float
    ) -> Iterator[tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], npt.NDArray[np.intp]]]:
        """``(guards, points, buildings)`` per guard tile: the points within ``maxd`` of the
        tile and the buildings whose box meets the tile-and-points box."""
        m = len(P)
        if math.isfinite(maxd):
            # (tiles, m): squared distance from each tile's box to each point.
            gap = np.maximum(
                np.maximum(self.tile_lo[:, None, :] - P[None], P[None] - self.tile_hi[:, None, :]),
                0.0,
            )
            reach = np.einsum("tij,tij->ti", gap, gap) <= maxd * maxd
        for t, tile in enumerate(self.tiles):
            isub = np.flatnonzero(reach[t]) if math.isfinite(maxd) else np.arange(m)
            if len(isub) == 0:
                continue
            Pt = P[isub]
            lo = np.minimum(self.tile_lo[t], Pt.min(axis=0))
            hi = np.maximum(self.tile_hi[t], Pt.max(axis=0))
            near_b = np.flatnonzero(np.all((self.b_lo <= hi) & (self.b_hi >= lo), axis=1))
            if len(near_b):
                yield tile, isub, near_b

    def _cast_point(self, cast: _Cast, i: int, maxd: float) -> None:
        """:meth:`_cast_block` for point ``i`` alone, building by building.

        A parade step brings one or two new points; by tile they would cost a pass over
        every tile and every nearby edge. Here a building is tested only against the
        guards (within ``maxd``) whose sight line's box meets its box -- widened far past
        the sign tests' band, so no vertex a tile would flag is missed -- and the arrays
        run edges x guards, so numpy's inner loops go over the many guards rather than the
        few edges. The arithmetic is the tiles', term for term.
        """
        G = self.G
        p = cast.P[i]
        guards = np.arange(len(G))
        if math.isfinite(maxd):
            d = G - p
            guards = np.flatnonzero(np.einsum("ij,ij->i", d, d) <= maxd * maxd)
        if len(guards) == 0:
            return
        gx, gy = self.GT[0, guards], self.GT[1, guards]
        # (buildings, guards): the sight line's box meets the building's box
        slack = 1e-4 * self.scale
        meets = np.minimum(gx, p[0])[None, :] <= self.b_hi[:, 0:1] + slack
        meets &= np.maximum(gx, p[0])[None, :] >= self.b_lo[:, 0:1] - slack
        meets &= np.minimum(gy, p[1])[None, :] <= self.b_hi[:, 1:2] + slack
        meets &= np.maximum(gy, p[1])[None, :] >= self.b_lo[:, 1:2] - slack
        for b in np.flatnonzero(meets.any(axis=1)):
            cols = np.flatnonzero(meets[b])
            self._cast_point_building(cast, i, int(b), guards[cols], gx[cols], gy[cols])

    def _cast_point_building(
        self,
        cast: _Cast,
        i: int,
        b: int,
        jg: npt.NDArray[np.intp],
        gx: npt.NDArray[np.float64],
        gy: npt.NDArray[np.float64],
    ) -> None:
        """Sign tests of the sight lines from point ``i`` to guards ``jg`` (at ``gx, gy``)
        against building ``b``'s edges, edges x guards."""
        tol = self.tol
        eb = self.b_edges[b]
        nxt_l = self.nxt[eb] - eb[0]  # a building's edges are consecutive
        c0, c1, c2 = cast.coef[0, i, eb], cast.coef[1, i, eb], cast.coef[2, i, eb]
        orient = gx[None, :] * c0[:, None] + gy[None, :] * c1[:, None] + c2[:, None]
        sO = _sign(orient, tol)  # (edges, guards); vertex e starts edge e
        cross = (sO * sO[nxt_l]) == -1
        cross &= (self.sGT[eb][:, jg] * cast.sP[i, eb][:, None]) == -1
        k = float(cast.k_all[eb[0]])  # one height per building
        if k > 0:
            lhs = self.adGT[eb][:, jg]
            adP_low = (k * cast.adP[i, eb])[:, None]
            band = cross & (np.abs(lhs - adP_low) <= tol * (1.0 + k))
            cross &= lhs > adP_low
            if band.any():
                cast.exact_pairs.append((jg[np.nonzero(band)[1]], np.full(1, i)))
        cast.blocked[jg[cross.any(axis=0)], i] = True

        # Vertices within the band of the sight line, between its endpoints.
        vv, jj = np.nonzero(sO == 0)
        if len(jj):
            Pt = cast.P[i : i + 1]
            d = self.G[jg[jj]] - Pt
            dd = np.einsum("ij,ij->i", d, d)
            with np.errstate(divide="ignore", invalid="ignore"):
                proj = np.einsum("ij,ij->i", self.A[eb[vv]] - Pt, d) / dd
            slack = 1e-6 + np.sqrt(tol / np.maximum(dd, tol))
            hit = ~(dd > tol) | ((proj >= -slack) & (proj <= 1 + slack))
            cast.exact_pairs.append((jg[jj[hit]], np.full(1, i)))

    def _cast_block(
        self,
        cast: _Cast,
        guards: npt.NDArray[np.intp],
        isub: npt.NDArray[np.intp],
        near_b: npt.NDArray[np.intp],
    ) -> None:
        """Sign tests of the sight lines from ``isub`` to ``guards`` against the edges of
        the buildings ``near_b``: fills ``cast.blocked`` and ``cast.exact_pairs``."""
        G, A, tol, nxt = self.G, self.A, self.tol, self.nxt
        sG, adG, verts = self.sG, self.adG, self.A
        Pt = cast.P[isub]
        eidx = np.concatenate([self.b_edges[b] for b in near_b])
        loc = np.empty(len(A), dtype=np.intp)
        loc[eidx] = np.arange(len(eidx))
        nxt_l = loc[nxt[eidx]]
        ms, es = len(isub), len(eidx)
        coef_t = cast.coef[:, isub][:, :, eidx].reshape(3, ms * es)
        sP_t = cast.sP[isub][:, eidx]
        low_l = np.flatnonzero(cast.k_all[eidx] > 0)
        k_low = cast.k_all[eidx[low_l]]
        adP_low = k_low * cast.adP[isub][:, eidx[low_l]]
        chunk = max(1, CHUNK_ELEMENTS // (ms * es))
        for c0 in range(0, len(guards), chunk):
            jg = guards[c0 : c0 + chunk]
            Gc = G[jg]
            orient = Gc[:, 0:1] * coef_t[0] + Gc[:, 1:2] * coef_t[1] + coef_t[2]
            sO = _sign(orient, tol).reshape(len(jg), ms, es)
            cross = (sO * sO[:, :, nxt_l]) == -1
            cross &= (sG[jg][:, eidx][:, None, :] * sP_t[None, :, :]) == -1
            if len(low_l):
                lhs = adG[jg][:, eidx[low_l]][:, None, :]
                sub = cross[:, :, low_l]
                cross[:, :, low_l] = sub & (lhs > adP_low)
                band = sub & (np.abs(lhs - adP_low) <= tol * (1.0 + k_low))
                if band.any():
                    jj, ii, _ = np.nonzero(band)
                    cast.exact_pairs.append((jg[jj], isub[ii]))
            cast.blocked[jg[:, None], isub[None, :]] = cross.any(axis=2)

            # Vertices within the band of the sight line, between its endpoints.
            jj, ii, vv = np.nonzero(sO == 0)
            if len(jj):
                d = Gc[jj] - Pt[ii]
                dd = np.einsum("ij,ij->i", d, d)
                with np.errstate(divide="ignore", invalid="ignore"):
                    proj = np.einsum("ij,ij->i", verts[eidx[vv]] - Pt[ii], d) / dd
                slack = 1e-6 + np.sqrt(tol / np.maximum(dd, tol))
                hit = ~(dd > tol) | ((proj >= -slack) & (proj <= 1 + slack))
                cast.exact_pairs.append((jg[jj[hit]], isub[ii[hit]]))
            # A drone straight above the point: every orientation is zero, caught above.


@dataclass(frozen=True, eq=False)
class _Cast:
    """The point-dependent arrays of one :meth:`_GuardSet.line_of_sight` call, and its
    outputs (filled block by block)."""

    P: npt.NDArray[np.float64]
    coef: npt.NDArray[np.float64]
    sP: npt.NDArray[np.int8]
    adP: npt.NDArray[np.float64]
    k_all: npt.NDArray[np.float64]
    blocked: npt.NDArray[np.bool_]
    exact_pairs: list[tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]]


def _tiles(G: npt.NDArray[np.float64]) -> list[npt.NDArray[np.intp]]:
    """Guards grouped by square tiles of about ``TILE_GUARDS`` guards each (index arrays)."""
    n = len(G)
    lo, hi = G.min(axis=0), G.max(axis=0)
    area = max(float(np.prod(np.maximum(hi - lo, 1.0))), 1.0)
    side = max(1.0, math.sqrt(area * TILE_GUARDS / n))
    cell = np.floor((G - lo) / side).astype(np.int64)
    key = cell[:, 0] * (int(cell[:, 1].max()) + 1) + cell[:, 1]
    order = np.argsort(key, kind="stable")
    cuts = np.flatnonzero(np.diff(key[order])) + 1
    return np.split(order, cuts)


def exact_blocked(
    scene: Scene,
    points: npt.NDArray[np.float64],
    guards: npt.NDArray[np.float64],
    altitude_m: float,
) -> npt.NDArray[np.bool_]:
    """Exact (shapely) occlusion of ``k`` sight lines, point ``i`` to guard ``i``.

    Used by :func:`line_of_sight` for the few pairs its sign tests cannot decide.

    Parameters
    ----------
    points, guards
        ``(k, 2)`` paired endpoints.
    altitude_m
        Drone altitude.

    Returns
    -------
    ``(k,)`` bool array, true where the sight line is blocked.
    """
    k = len(points)
    blocked = np.zeros(k, dtype=bool)
    if k == 0:
        return blocked
    d = guards - points
    vertical = np.all(d == 0, axis=1)
    for b in scene.buildings:
        t_roof = min(1.0, b.occlusion_height_m / altitude_m)
        ends = points + t_roof * d
        lines = shapely.linestrings(np.stack([points, ends], axis=1)[~vertical])
        blocked[~vertical] |= shapely.relate_pattern(b.polygon, lines, "T********")
        if vertical.any():
            blocked[vertical] |= shapely.contains_xy(
                b.polygon, points[vertical, 0], points[vertical, 1]
            )
    return blocked


class SightCache:
    """Line of sight of a fixed set of drones, cached per route point.

    One cache serves a whole parade (timeline) or a whole mission (service): candidates and
    altitude are fixed, route instances change, and most of their points were seen before.

    Parameters
    ----------
    scene
        The buildings.
    guards
        ``(n, 2)`` drone positions (the candidates), fixed for the cache's life.
    altitude_m
        Flight altitude.
    quantum_m
        Points are keyed by their coordinates rounded to this grid (default 1 mm): a point
        within the same cell as one seen before reuses that point's row.
    max_distance_m
        Passed to :func:`line_of_sight`: pairs farther apart are not ray-cast (reported not
        visible). Use the camera's :attr:`~planner.camera.Camera.reach_m` (or more).

    Notes
    -----
    Memory is ``n`` bytes per distinct point seen (4 kB per point at ``n = 4096``).
    """

    def __init__(
        self,
        scene: Scene,
        guards: npt.ArrayLike,
        altitude_m: float,
        *,
        quantum_m: float = 1e-3,
        max_distance_m: float | None = None,
    ) -> None:
        self.scene = scene
        if max_distance_m is not None and not float(max_distance_m) >= 0:
            raise PlannerInputError("max_distance_m", f"must be >= 0 or None, got {max_distance_m}")
        self.max_distance_m = None if max_distance_m is None else float(max_distance_m)
        gds = validate_points(guards, "guards").copy()
        gds.setflags(write=False)
        self.guards: npt.NDArray[np.float64] = gds
        self.altitude_m = _validate_altitude(altitude_m)
        q = float(quantum_m)
        if not math.isfinite(q) or q <= 0:
            raise PlannerInputError("quantum_m", f"must be finite and > 0, got {quantum_m}")
        self.quantum_m = q
        self._prep: _GuardSet | None = None
        self._index: dict[tuple[int, int], int] = {}
        self._rows = np.zeros((64, len(gds)), dtype=bool)
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        """Number of distinct points cached."""
        return len(self._index)

    def visible(self, points: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Line of sight of ``points`` (``(m, 2)``) to every guard, as ``(m, n)`` bool.

        Only points whose quantized coordinates were not seen before are computed, in one
        batch through :func:`line_of_sight`.
        """
        pts = validate_points(points, "points")
        keys = np.round(pts / self.quantum_m).astype(np.int64)
        idx = np.empty(len(pts), dtype=np.intp)
        new_keys: dict[tuple[int, int], int] = {}
        new_points: list[int] = []
        for r, (kx, ky) in enumerate(keys.tolist()):
            key = (kx, ky)
            row = self._index.get(key)
            if row is None:
                row = new_keys.get(key)
                if row is None:
                    row = len(self._index) + len(new_keys)
                    new_keys[key] = row
                    new_points.append(r)
                    self.misses += 1
                else:
                    self.hits += 1
            else:
                self.hits += 1
            idx[r] = row
        if new_points:
            if not self.scene.buildings or len(self.guards) == 0:
                rows = line_of_sight(
                    self.scene,
                    pts[new_points],
                    self.guards,
                    self.altitude_m,
                    max_distance_m=self.max_distance_m,
                )
            else:
                if self._prep is None:
                    self._prep = _GuardSet(self.scene, self.guards)
                rows = self._prep.line_of_sight(
                    pts[new_points], self.altitude_m, self.max_distance_m
                )
            need = len(self._index) + len(new_points)
            if need > len(self._rows):
                grown = np.zeros((max(need, 2 * len(self._rows)), len(self.guards)), dtype=bool)
                grown[: len(self._index)] = self._rows[: len(self._index)]
                self._rows = grown
            self._rows[len(self._index) : need] = rows
            self._index.update(new_keys)
        return self._rows[idx]
