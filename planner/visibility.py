r"""Line of sight from route points on the ground to drones at altitude, occluded by buildings.

Sight line and occlusion rule
-----------------------------
The sight line from route point :math:`p = (p_x, p_y, 0)` to the drone
:math:`g = (g_x, g_y, h)` is the 3D segment :math:`s(t) = p + t\,(g - p)`, :math:`t \in [0, 1]`:
its ground projection runs straight from :math:`p` to :math:`g` and its height is :math:`h t`.
A building with footprint :math:`F` and height :math:`H` (``inf`` when unknown) is the prism
:math:`F \times [0, H]`. The point is **visible** from the drone unless, for some building, the
sight line meets the prism's *interior*:

.. math::

    \exists\, t \in (0, 1):\quad p + t\,(g - p) \in \operatorname{int} F
    \quad\text{and}\quad h\,t < H.

Boundary semantics, explicitly: a sight line that only grazes a corner, runs along a wall, or
passes exactly over a roof edge (:math:`h t = H` at the entry point) is **not** blocked.
Occlusion is decided building by building, so two buildings sharing a wall do not block a sight
line running exactly along the shared wall. A route point strictly inside a footprint is hidden
(every sight line leaving it starts inside the building); a drone straight above the point
(:math:`g = p` in the plane) sees it unless the point is strictly inside a footprint.

Because :math:`h t` increases with :math:`t`, the prism blocks iff the first parameter
:math:`t^\ast` at which the ground projection enters :math:`\operatorname{int} F` satisfies
:math:`t^\ast < H / h`. When the projection crosses the footprint boundary only properly (no
vertex on the segment, no endpoint on an edge) :math:`t^\ast` is the smallest parameter of a
proper edge crossing, and the condition is equivalent to *some* crossed edge having
:math:`t_e < H / h`. With :math:`d_P, d_G` the signed areas
:math:`\operatorname{orient}(a, b, \cdot)` of the endpoints against edge :math:`ab`,
:math:`t_e = |d_P| / (|d_P| + |d_G|)`, so the height test is the division-free
:math:`h |d_P| < H (|d_P| + |d_G|)`.

Courtyards (:attr:`~planner.scene.Building.holes`) are not part of :math:`F`: a sight line over
or out of a courtyard is blocked only by the walls round it.

Algorithm
---------
:mod:`planner.sightlines` tests each sight line only against the edges that can meet its ground
segment: an R-tree over the edges gives those within reach of the route point, and the angular
interval each edge subtends from the point keeps, per edge, only the guards in its direction
(guards sorted by angle, so a run per edge). The triples left are decided by signed-area sign
tests with a tolerance ``1e-9 L^2`` (coordinates centred, ``L`` their scale), under which every
non-zero sign is exact: a proper crossing below the roof blocks; a triple whose signs cannot
tell a crossing from none (a vertex on or near the sight line, an endpoint on an edge, a wall
along the line, a height test within the band) sends its pair to an exact shapely test
(``relate_pattern(F, segment, "T********")`` on the part of the segment below the roof) against
the buildings of its undecided triples. Points strictly inside a footprint are hidden outright.
The cost follows the edges near each sight line, not the size of the city.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import numpy.typing as npt

from planner.errors import PlannerInputError
from planner.scene import Scene
from planner.sightlines import blocked_pairs, pairs_within

__all__ = ["SightCache", "line_of_sight", "validate_points"]

#: Points x guards per batch of :func:`line_of_sight` (bounds memory to about 100 MB).
BATCH_PAIRS = 2_000_000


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


def _validate_distance(max_distance_m: float | None) -> float | None:
    if max_distance_m is None:
        return None
    md = float(max_distance_m)
    if math.isnan(md) or md < 0:
        raise PlannerInputError("max_distance_m", f"must be >= 0 or None, got {max_distance_m}")
    return md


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
    """
    pts = validate_points(points, "points")
    gds = validate_points(guards, "guards")
    h = _validate_altitude(altitude_m)
    return _cast(scene, pts, gds, h, _validate_distance(max_distance_m))


def _cast(
    scene: Scene,
    pts: npt.NDArray[np.float64],
    gds: npt.NDArray[np.float64],
    h: float,
    md: float | None,
) -> npt.NDArray[np.bool_]:
    """:func:`line_of_sight` of validated arguments, points in batches of about
    ``BATCH_PAIRS`` pairs (the distance test holds three floats a pair)."""
    m, n = len(pts), len(gds)
    step = max(1, BATCH_PAIRS // max(n, 1))
    if m > step:
        return np.concatenate(
            [_cast(scene, pts[i : i + step], gds, h, md) for i in range(0, m, step)]
        )
    within, pairs = pairs_within(pts, gds, md)
    if len(pairs.i) == 0 or not scene.buildings:
        return within
    blocked = blocked_pairs(scene, pts, gds, pairs, h)
    within[pairs.i[blocked], pairs.j[blocked]] = False
    return within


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
    Memory is ``n`` bytes per distinct point seen (4 kB per point at ``n = 4096``). Nothing
    guard-side is precomputed (the scene's R-trees are built once per scene), so a cache is
    cheap to create and :meth:`extend` costs only the new columns.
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
        self.max_distance_m = _validate_distance(max_distance_m)
        gds = validate_points(guards, "guards").copy()
        gds.setflags(write=False)
        self.guards: npt.NDArray[np.float64] = gds
        self.altitude_m = _validate_altitude(altitude_m)
        q = float(quantum_m)
        if not math.isfinite(q) or q <= 0:
            raise PlannerInputError("quantum_m", f"must be finite and > 0, got {quantum_m}")
        self.quantum_m = q
        self._index: dict[tuple[int, int], int] = {}
        self._rows = np.zeros((64, len(gds)), dtype=bool)
        # the point each row was computed for (the first seen in its quantum cell)
        self._points = np.zeros((64, 2))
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
            fresh = pts[new_points]
            rows = _cast(self.scene, fresh, self.guards, self.altitude_m, self.max_distance_m)
            start = len(self._index)
            self._reserve(start + len(new_points), len(self.guards))
            self._rows[start : start + len(new_points)] = rows
            self._points[start : start + len(new_points)] = fresh
            self._index.update(new_keys)
        return self._rows[idx]

    def extend(self, guards: npt.ArrayLike) -> None:
        """Append guards: their ids are ``n, n + 1, ...`` after the ``n`` already held.

        Rows already cached gain the new guards' columns, computed now for the points they
        were computed for; the old columns are kept as they are. Afterwards :attr:`guards` is
        the old array followed by ``guards`` and :meth:`visible` returns ``(m, n + k)``.

        Parameters
        ----------
        guards
            ``(k, 2)`` new drone positions.
        """
        new = validate_points(guards, "guards")
        if len(new) == 0:
            return
        n, count = len(self.guards), len(self._index)
        cols = _cast(self.scene, self._points[:count], new, self.altitude_m, self.max_distance_m)
        self._reserve(len(self._rows), n + len(new))
        self._rows[:count, n:] = cols
        gds = np.concatenate([self.guards, new])
        gds.setflags(write=False)
        self.guards = gds

    def extended(self, guards: npt.ArrayLike) -> SightCache:
        """A copy of this cache with ``guards`` appended (as :meth:`extend`); this one is
        left as it is (a caller may try the extension and keep it only if it succeeds)."""
        out = copy.copy(self)
        out._index = dict(self._index)
        # extend() reallocates the row and point buffers when the columns grow, so the copy
        # never writes into this cache's arrays
        out.extend(guards)
        return out

    def _reserve(self, rows: int, cols: int) -> None:
        """Grow the row buffer to hold ``rows`` points (doubling) and ``cols`` guards."""
        have_rows, have_cols = self._rows.shape
        if rows <= have_rows and cols == have_cols:
            return
        new_rows = max(rows, 2 * have_rows) if rows > have_rows else have_rows
        count = len(self._index)
        grown = np.zeros((new_rows, cols), dtype=bool)
        grown[:count, :have_cols] = self._rows[:count]
        self._rows = grown
        pts = np.zeros((new_rows, 2))
        pts[:count] = self._points[:count]
        self._points = pts
