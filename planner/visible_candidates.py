r"""Guard candidates where they can see the route: the visibility region, densest where the
route is hard to see.

In a dense city most of the free space sees no route point (a courtyard, the far side of a
block): uniform candidates are wasted there, and the few positions that see a narrow street are
missed. Here the candidates are drawn from the route's **visibility region**

.. math::

    V = \{\, g \in \Omega \;:\; \exists\, p_i:\ \lVert g - p_i \rVert \le \rho_{\max},\ 
        \text{line of sight}(p_i, g) \,\}

with :math:`\Omega` the free space (clearance from the footprints, inside the geofence, outside
every courtyard, and -- with ``within`` -- inside a given region, e.g. :func:`reachable_region`:
a real city's blocks close pockets of free space that no vehicle can fly into) and
:math:`\rho_{\max}` the camera's horizontal reach.

The standoff (no guard over the crowd) is a rule of each plan: a candidate closer than
:math:`s` to the current route instance is masked. A position close to route point :math:`k`
therefore serves route point :math:`i` only while :math:`k` is not in the parade with
:math:`i`: always, if the parade is shorter than their distance along the route
(``standoff_window_m``), or only while the parade's head or tail is between them. Two weights
tell the two apart: :math:`w^{far}_{ij}` counts position :math:`j` for point :math:`i` only if it
is at least :math:`s` from every route point within the window of :math:`i` (default: the whole
route, so it serves :math:`i` in any instance); the near weights :math:`w^{ahead}_{ij}`
(:math:`w^{behind}_{ij}`) count it if every route point it is within :math:`s` of is ahead of
(behind) :math:`i` along the route by :math:`D > s`, scaled by :math:`D / (D + \rho_{\max})`: it
serves :math:`i` while the parade's head (tail) is between them, the longer the farther apart.
The draw:

1. **Pool.** ``pool_factor * n`` positions uniform in :math:`\Omega \cap \bigcup_i
   B(p_i, \rho_{\max})` (seeded), and the raw weights
   line of sight x the camera's distance falloff (the field of view is left out: headings are
   chosen per plan), masked into :math:`w^{far}` and :math:`w^{near}`. A route point no pool
   position serves far (a narrow street: the sliver of free space that sees it is easily
   missed) gets a local grid of positions :data:`LOCAL_GRID_M` apart in its own disc, added to
   the pool.
2. **Every point seen.** Route points in increasing order of how much of the pool serves them
   far (:math:`c_i = \sum_j w^{far}_{ij}`): each gets its ``min_seers`` best far seers, unless
   already chosen ones serve it that many times; then its ``min_seers`` best seers ahead and
   behind (a near seer serves at some moments only, so every point gets its own). So where
   any position of the pool sees a route point, some candidate does, and the hardest points
   are served first.
3. **The rest, by importance.** The remaining candidates are drawn without replacement with
   probability :math:`\propto s_j = \sum_i w_{ij} / c_i` (:math:`w^{far}`, or the larger near
   weight for a point nothing serves far): every route point spreads one unit of weight over the
   positions that see it, so a position seeing a rarely seen point weighs much more than one of
   many seeing an open square.

Positions seeing nothing fill up only when the visibility region holds fewer than ``n`` pool
positions. The same arguments and seed give the same candidates.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt
import shapely
from scipy import sparse
from scipy.spatial import cKDTree
from shapely.geometry import MultiPoint, Polygon

from planner.camera import Camera
from planner.candidates import DEFAULT_CLEARANCE_M
from planner.errors import PlannerInputError
from planner.prepared import prepared_copy
from planner.scene import MIN_AREA_M2, Scene
from planner.visibility import line_of_sight, validate_points

__all__ = ["candidate_region", "reachable_region", "rescue_candidates", "visible_candidates"]

FloatArray = npt.NDArray[np.float64]

#: Pool positions drawn per candidate.
POOL_FACTOR = 4
#: Candidates each route point gets before the importance draw (when the pool has them).
MIN_SEERS = 3
#: Spacing of the local grid laid round a route point the pool does not see, metres.
LOCAL_GRID_M = 3.0
#: Spacing of the grid searched for an instance's point no candidate serves, metres.
RESCUE_GRID_M = 2.0


def reachable_region(
    scene: Scene, clearance_m: float, altitude_m: float
) -> shapely.geometry.base.BaseGeometry:
    """The largest connected part of the free space at ``altitude_m``: inside the bounds and
    geofence, outside the footprints a vehicle at that altitude does not clear by
    ``clearance_m`` (:meth:`Scene.inflated` with ``above_m``). Courtyards and pockets walled
    in by taller buildings, or by buildings of unknown height, are other parts: a vehicle
    cannot fly there from the streets."""
    region = scene.bounds_polygon
    if scene.geofence_polygon is not None:
        region = region.intersection(scene.geofence_polygon)
    region = region.difference(scene.inflated(clearance_m, above_m=altitude_m))
    parts = [p for p in shapely.get_parts(region) if not p.is_empty]
    if not parts:
        return region
    return max(parts, key=lambda p: p.area)


def candidate_region(
    scene: Scene,
    points: npt.ArrayLike,
    reach_m: float,
    *,
    clearance_m: float = DEFAULT_CLEARANCE_M,
    standoff_m: float = 0.0,
    within: shapely.geometry.base.BaseGeometry | None = None,
) -> shapely.geometry.base.BaseGeometry:
    """Free space within ``reach_m`` of some route point (see the module docstring).

    Parameters
    ----------
    scene
        Buildings, bounds, geofence.
    points
        ``(m, 2)`` route points at most about the standoff apart (the standoff is kept from
        each point, so the points need not be one stretch of route).
    reach_m
        The camera's horizontal reach, ``> 0``.
    clearance_m, standoff_m
        Distance kept from the footprints and from the route, ``>= 0``.
    within
        If given, only the part inside it (e.g. :func:`reachable_region`).
    """
    pts = validate_points(points, "points")
    if len(pts) == 0:
        raise PlannerInputError("points", "needs at least one route point")
    r = float(reach_m)
    if not math.isfinite(r) or r <= 0:
        raise PlannerInputError("reach_m", f"must be finite and > 0, got {reach_m}")
    s = float(standoff_m)
    if not math.isfinite(s) or s < 0:
        raise PlannerInputError("standoff_m", f"must be finite and >= 0, got {standoff_m}")
    region = scene.free_region(clearance_m).intersection(MultiPoint(pts).buffer(r))
    if within is not None:
        region = region.intersection(within)
    courtyards = [Polygon(b.vertices) for b in scene.buildings if b.holes]
    if courtyards:
        # a courtyard is free space for the cameras, not a place to hover: reached over roofs
        # only, and boxed in by walls
        region = region.difference(shapely.union_all(courtyards))
    if s > 0:
        region = region.difference(_standoff_band(pts, s))
    return region


def _standoff_band(pts: FloatArray, s: float) -> shapely.geometry.base.BaseGeometry:
    """The points grown by ``s``, and the segments between consecutive points closer than
    ``2 s`` (a stretch of route: the band round its line, not a string of discs)."""
    parts: list[shapely.geometry.base.BaseGeometry] = [MultiPoint(pts)]
    if len(pts) > 1:
        gap = np.hypot(*np.diff(pts, axis=0).T)
        near = np.flatnonzero(gap <= 2 * s)
        if len(near):
            parts.append(shapely.multilinestrings(np.stack([pts[near], pts[near + 1]], axis=1)))
    return shapely.union_all(parts).buffer(s)


def _uniform(
    region: shapely.geometry.base.BaseGeometry, count: int, rng: np.random.Generator
) -> FloatArray:
    """``count`` points uniform in ``region`` (rejection from its bounding box)."""
    if count <= 0 or region.is_empty or region.area < MIN_AREA_M2:
        return np.zeros((0, 2))
    region = prepared_copy(region)  # the caller's may be shared between threads
    x0, y0, x1, y1 = region.bounds
    accept = region.area / max((x1 - x0) * (y1 - y0), MIN_AREA_M2)
    found: list[FloatArray] = []
    have = 0
    for _ in range(64):  # bounded: a thin region is sampled as far as it goes
        batch = max(64, int(1.2 * (count - have) / max(accept, 1e-3)) + 16)
        pts = rng.uniform((x0, y0), (x1, y1), size=(batch, 2))
        ok = pts[shapely.contains_xy(region, pts[:, 0], pts[:, 1])]
        found.append(ok)
        have += len(ok)
        if have >= count:
            break
    return np.concatenate(found)[:count]


def _grid(
    region: shapely.geometry.base.BaseGeometry,
    centre: FloatArray,
    radius: float,
    step_m: float = LOCAL_GRID_M,
) -> FloatArray:
    """The region's points of a ``step_m`` grid within ``radius`` of ``centre`` (the grid is
    aligned on the origin, so two nearby points share their grid points)."""
    lo = np.floor((centre - radius) / step_m) * step_m
    xs = np.arange(lo[0], centre[0] + radius, step_m)
    ys = np.arange(lo[1], centre[1] + radius, step_m)
    gx, gy = np.meshgrid(xs, ys)
    g = np.column_stack([gx.ravel(), gy.ravel()])
    g = g[np.hypot(*(g - centre).T) <= radius]
    out: FloatArray = g[shapely.contains_xy(region, g[:, 0], g[:, 1])]
    return out


def _arc(pts: FloatArray) -> FloatArray:
    """``(m,)`` distance along the points from the first."""
    out: FloatArray = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    return out


def _raw_weights(
    scene: Scene, pts: FloatArray, pool: FloatArray, camera: Camera
) -> sparse.csc_array:
    """``(m, P)`` line of sight x distance falloff, sparse by position (column): a position
    sees few of the route's points."""
    if len(pool) == 0:
        return sparse.csc_array((len(pts), 0))
    vis = line_of_sight(scene, pts, pool, camera.altitude_m, max_distance_m=camera.reach_m)
    i, j = np.nonzero(vis)
    w = camera.falloff(np.hypot(*(pts[i] - pool[j]).T))
    keep = w > 0
    return sparse.csc_array((w[keep], (i[keep], j[keep])), shape=vis.shape)


def _close_points(pts: FloatArray, pool: FloatArray, standoff_m: float) -> list[list[int]]:
    """For each position, the route points within the standoff of it."""
    out: list[list[int]] = cKDTree(pts).query_ball_point(pool, standoff_m).tolist()
    return out


def _scaled(
    raw: sparse.csc_array,
    close: list[list[int]],
    factor: Callable[[FloatArray, FloatArray], FloatArray],
) -> sparse.csc_array:
    """``raw`` with each entry of a position near route points ``K`` multiplied by
    ``factor(rows' arcs, K's arcs)``; entries that become zero are dropped."""
    out = raw.copy()
    for jj in np.flatnonzero([len(k) > 0 for k in close]):
        lo, hi = out.indptr[jj], out.indptr[jj + 1]
        if lo < hi:
            out.data[lo:hi] *= factor(out.indices[lo:hi], np.asarray(close[jj]))
    out.eliminate_zeros()
    return out


def _masked(
    raw: sparse.csc_array, pts: FloatArray, close: list[list[int]], window_m: float
) -> sparse.csc_array:
    """The far weights: ``raw`` without the entries of a position within the standoff of a
    route point within ``window_m`` of the entry's point along the route."""
    arc = _arc(pts)

    def keep(rows: FloatArray, ks: FloatArray) -> FloatArray:
        gap = np.abs(arc[rows][:, None] - arc[ks][None, :]).min(axis=1)
        out: FloatArray = (gap > window_m).astype(np.float64)
        return out

    return _scaled(raw, close, keep)


def _near(
    raw: sparse.csc_array,
    pts: FloatArray,
    close: list[list[int]],
    standoff_m: float,
    scale_m: float,
) -> tuple[sparse.csc_array, sparse.csc_array]:
    """The near weights, ahead and behind: for a position within the standoff of route points
    ``K`` all farther along than the entry's point by ``D > standoff_m`` (ahead: it serves the
    point while the parade's head is between them), or all behind it by ``D`` (behind: while
    the tail is), ``raw`` scaled by ``D / (D + scale_m)``; zero otherwise. Positions near no
    route point keep ``raw`` in both."""
    arc = _arc(pts)

    def ahead(rows: FloatArray, ks: FloatArray) -> FloatArray:
        d = arc[ks].min() - arc[rows]
        out: FloatArray = np.where(d > standoff_m, d / (d + scale_m), 0.0)
        return out

    def behind(rows: FloatArray, ks: FloatArray) -> FloatArray:
        d = arc[rows] - arc[ks].max()
        out: FloatArray = np.where(d > standoff_m, d / (d + scale_m), 0.0)
        return out

    return _scaled(raw, close, ahead), _scaled(raw, close, behind)


def _intervals(arcs: FloatArray, window_m: float) -> list[tuple[float, float]]:
    """The union of ``[a - window, a + window]`` over sorted ``arcs``, as intervals."""
    out: list[tuple[float, float]] = []
    for a in np.sort(arcs):
        lo, hi = a - window_m, a + window_m
        if out and lo <= out[-1][1]:
            out[-1] = (out[-1][0], hi)
        else:
            out.append((lo, hi))
    return out


def visible_candidates(
    scene: Scene,
    points: npt.ArrayLike,
    camera: Camera,
    n: int,
    *,
    clearance_m: float = DEFAULT_CLEARANCE_M,
    standoff_m: float = 0.0,
    seed: int | Sequence[int] = 0,
    pool_factor: int = POOL_FACTOR,
    min_seers: int = MIN_SEERS,
    within: shapely.geometry.base.BaseGeometry | None = None,
    standoff_window_m: float | None = None,
) -> FloatArray:
    """``n`` guard candidates in the visibility region of ``points`` (module docstring).

    Parameters
    ----------
    scene
        Buildings, bounds, geofence.
    points
        ``(m, 2)`` route points (e.g. the planned route, discretized).
    camera
        Altitude (for the line of sight), reach and falloff.
    n
        Candidates wanted, ``>= 1``.
    clearance_m
        Distance kept from the footprints.
    standoff_m, standoff_window_m
        The plans' standoff, and the parade's longest length along the route (default: the
        whole route): see the module docstring.
    seed
        Seed of ``numpy.random.default_rng`` (an int or a sequence of ints).
    pool_factor, min_seers
        Pool positions per candidate (``>= 1``), candidates each point gets first (``>= 0``).
    within
        See :func:`candidate_region`.

    Returns
    -------
    ``(k, 2)`` candidate positions, ``k = n`` unless the free space within reach of the route
    holds fewer pool positions (then every one of them).

    Raises
    ------
    PlannerInputError
        Bad arguments; no free space within reach of the route.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise PlannerInputError("n", f"must be an integer >= 1, got {n!r}")
    if pool_factor < 1 or min_seers < 0:
        raise PlannerInputError("pool_factor", "needs pool_factor >= 1 and min_seers >= 0")
    pts = validate_points(points, "points")
    s = float(standoff_m)
    if not math.isfinite(s) or s < 0:
        raise PlannerInputError("standoff_m", f"must be finite and >= 0, got {standoff_m}")
    window = math.inf if standoff_window_m is None else float(standoff_window_m)
    # no standoff cut: a position near one stretch of route may serve another (the weights)
    region = candidate_region(scene, pts, camera.reach_m, clearance_m=clearance_m, within=within)
    nowhere = PlannerInputError(
        "scene",
        f"no free space within the camera's reach ({camera.reach_m:.0f} m) of the route "
        f"(clearance {clearance_m} m, standoff {standoff_m} m)",
    )
    if region.is_empty or region.area < MIN_AREA_M2:
        raise nowhere
    rng = np.random.default_rng(seed)
    pool = _uniform(region, pool_factor * int(n), rng)
    raw = _raw_weights(scene, pts, pool, camera)
    close = _close_points(pts, pool, s) if s > 0 else [[] for _ in range(len(pool))]
    far = _masked(raw, pts, close, window) if s > 0 else raw
    unseen = np.flatnonzero(_row_sums(far) <= 0)
    if len(unseen):
        local = [_grid(region, pts[i], camera.reach_m) for i in unseen]
        extra = np.unique(np.concatenate(local), axis=0)
        if len(extra):
            pool = np.concatenate([pool, extra])
            raw = sparse.hstack([raw, _raw_weights(scene, pts, extra, camera)], format="csc")
            if s > 0:
                close += _close_points(pts, extra, s)
                far = _masked(raw, pts, close, window)
            else:
                far = raw
    if s > 0:
        ahead, behind = _near(raw, pts, close, s, camera.reach_m)
    else:
        ahead = behind = raw
    if ahead.nnz == 0 and behind.nnz == 0:
        raise nowhere
    return pool[_choose(far, (ahead, behind), int(n), min_seers, rng)]


def _row_sums(w: sparse.sparray) -> FloatArray:
    out: FloatArray = np.asarray(w.sum(axis=1)).ravel()
    return out


def _choose(
    far: sparse.csc_array,
    near: tuple[sparse.csc_array, sparse.csc_array],
    n: int,
    min_seers: int,
    rng: np.random.Generator,
) -> npt.NDArray[np.intp]:
    """Indices of ``min(n, P)`` pool positions: every point's best seers under each weight
    (the hardest points first), then by importance (the far weights, or the near ones for a
    point no position serves far)."""
    m, P = far.shape
    if n >= P:
        return np.arange(P)
    chosen = np.zeros(P, dtype=bool)
    for w, shortcut in ((far, True), (near[0], False), (near[1], False)):
        rows = w.tocsr()
        c = _row_sums(rows)
        seen = np.zeros(m)  # times each point is seen by chosen positions
        if shortcut:
            # any far seer serves a point in every instance; a near one only at some moments,
            # so every point gets its own best near seers
            seen += np.asarray((w[:, chosen] > 0).sum(axis=1)).ravel()
        for i in np.argsort(c, kind="stable"):
            if c[i] <= 0 or seen[i] >= min_seers:
                continue
            idx = rows.indices[rows.indptr[i] : rows.indptr[i + 1]]
            val = rows.data[rows.indptr[i] : rows.indptr[i + 1]]
            free = ~chosen[idx]
            idx, val = idx[free], val[free]
            best = idx[np.argsort(-val, kind="stable")[: int(min_seers - seen[i])]]
            best = best[: n - int(chosen.sum())]
            chosen[best] = True
            if shortcut:
                for b in best:
                    seen[w.indices[w.indptr[b] : w.indptr[b + 1]]] += 1
            if chosen.sum() >= n:
                return np.flatnonzero(chosen)
    c_far = _row_sums(far)
    use_far = sparse.diags_array((c_far > 0).astype(np.float64))
    use_near = sparse.diags_array((c_far <= 0).astype(np.float64))
    w = (use_far @ far + use_near @ near[0].maximum(near[1])).tocsc()
    c = _row_sums(w)
    rest = n - int(chosen.sum())
    inv = sparse.diags_array(np.where(c > 0, 1.0 / np.where(c > 0, c, 1.0), 0.0))
    score = np.asarray((inv @ w).sum(axis=0)).ravel()
    score[chosen] = 0.0
    live = np.flatnonzero(score > 0)
    if len(live) <= rest:
        chosen[live] = True
        # the visibility region is exhausted: fill with positions that see nothing
        blind = np.flatnonzero(~chosen)[: n - int(chosen.sum())]
        chosen[blind] = True
    else:
        p = score[live] / score[live].sum()
        chosen[rng.choice(live, size=rest, replace=False, p=p)] = True
    return np.flatnonzero(chosen)


def rescue_candidates(
    scene: Scene,
    points: npt.ArrayLike,
    route: npt.ArrayLike,
    camera: Camera,
    unseen: npt.ArrayLike,
    *,
    clearance_m: float = DEFAULT_CLEARANCE_M,
    standoff_m: float = 0.0,
    within: shapely.geometry.base.BaseGeometry | None = None,
    per_point: int = MIN_SEERS,
) -> FloatArray:
    """Candidates for the route points of one instance that no candidate serves in it.

    For each point of ``unseen``, the positions of a :data:`RESCUE_GRID_M` grid within the
    camera's reach that are free (as :func:`candidate_region`, ``within``), at least
    ``standoff_m`` from this instance's ``route`` polyline, and see the point; its
    ``per_point`` best by distance falloff. So the candidates are never the reason a point
    goes unseen, where a position on that grid sees it.

    Parameters
    ----------
    points
        ``(m, 2)`` the instance's route points.
    route
        ``(k, 2)`` the instance's polyline (the plan's standoff is kept from it).
    unseen
        Indices into ``points``.

    Returns
    -------
    ``(r, 2)`` positions (``r`` may be 0: nothing on the grid sees those points).
    """
    pts = validate_points(points, "points")
    line = validate_points(route, "route")
    idx = np.asarray(unseen, dtype=np.intp)
    if len(idx) == 0:
        return np.zeros((0, 2))
    region = candidate_region(
        scene, pts[idx], camera.reach_m, clearance_m=clearance_m, within=within
    )
    if standoff_m > 0:
        band = shapely.LineString(line).buffer(standoff_m) if len(line) > 1 else None
        if band is not None:
            region = region.difference(band)
    out: list[FloatArray] = []
    for i in idx:
        grid = _grid(region, pts[i], camera.reach_m, RESCUE_GRID_M)
        if len(grid) == 0:
            continue
        w = _raw_weights(scene, pts[i : i + 1], grid, camera).toarray()[0]
        best = np.argsort(-w, kind="stable")[:per_point]
        out.append(grid[best[w[best] > 0]])
    if not out:
        return np.zeros((0, 2))
    return np.unique(np.concatenate(out), axis=0)
