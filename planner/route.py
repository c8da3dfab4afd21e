r"""Parade route instances: validation and discretization by arc length.

A route instance :math:`r(k)` is a polyline of :math:`k \ge 2` vertices in ENU metres. It is
discretized segment by segment: a segment of length :math:`\ell` is split into
:math:`\lceil \ell / \Delta \rceil` equal parts, so consecutive points are at most
:math:`\Delta` (the spacing) apart along the route, every corner (polyline vertex) is a point,
and the points are in route order. A route that is a single point repeated, or enters the
interior of a footprint, is rejected; touching a wall or corner is allowed.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import LineString

from planner.errors import PlannerInputError
from planner.scene import Scene

__all__ = ["DEFAULT_SPACING_M", "RouteGrid", "discretize_route", "route_length", "validate_route"]

DEFAULT_SPACING_M = 10.0


def validate_route(
    route: npt.ArrayLike, scene: Scene | None = None, *, name: str = "route"
) -> npt.NDArray[np.float64]:
    """Check a route polyline and return it without consecutive duplicate vertices.

    Parameters
    ----------
    route
        ``(k, 2)`` polyline vertices, ENU metres.
    scene
        If given, the route must not enter the interior of any footprint.
    name
        Field name used in errors.

    Returns
    -------
    ``(k', 2)`` float array, ``k' >= 2``.

    Raises
    ------
    PlannerInputError
        Empty, wrong shape, NaN/inf, a single (repeated) point, or through a building.
    """
    try:
        arr = np.asarray(route, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PlannerInputError(name, f"not an array of (x, y) vertices: {exc}") from None
    if arr.size == 0:
        raise PlannerInputError(name, "is empty")
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise PlannerInputError(name, f"must have shape (k, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PlannerInputError(name, "contains a NaN or infinite coordinate")
    keep = np.ones(len(arr), dtype=bool)
    keep[1:] = np.any(arr[1:] != arr[:-1], axis=1)
    arr = arr[keep]
    if len(arr) < 2:
        raise PlannerInputError(name, "is a single point; a route needs two distinct vertices")
    if scene is not None and scene.buildings:
        line = LineString(arr)
        polys = scene.building_tree.geometries  # this thread's prepared copies
        inside = shapely.relate_pattern(polys, line, "T********")
        if np.any(inside):
            i = int(np.flatnonzero(inside)[0])
            raise PlannerInputError(name, f"passes through building {i}")
    return arr


def route_length(route: npt.ArrayLike) -> float:
    """Arc length of a ``(k, 2)`` polyline in metres."""
    arr = validate_route(route)
    return float(np.hypot(*np.diff(arr, axis=0).T).sum())


def discretize_route(
    route: npt.ArrayLike,
    spacing_m: float = DEFAULT_SPACING_M,
    *,
    scene: Scene | None = None,
) -> npt.NDArray[np.float64]:
    r"""Points along a route instance, at most ``spacing_m`` apart, corners kept.

    Parameters
    ----------
    route
        ``(k, 2)`` polyline, ENU metres.
    spacing_m
        :math:`\Delta > 0`, the largest arc-length gap between consecutive points.
    scene
        If given, the route is checked against the footprints (see :func:`validate_route`).

    Returns
    -------
    ``(m, 2)`` float array with :math:`m = 1 + \sum_s \lceil \ell_s / \Delta \rceil`: the
    first vertex, then for every segment its equally spaced interior points and its end vertex.

    Raises
    ------
    PlannerInputError
        Bad route (see :func:`validate_route`) or ``spacing_m`` not finite and ``> 0``.
    """
    s = float(spacing_m)
    if not math.isfinite(s) or s <= 0:
        raise PlannerInputError("spacing_m", f"must be finite and > 0, got {spacing_m}")
    arr = validate_route(route, scene)
    seg = np.diff(arr, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    parts = np.maximum(1, np.ceil(lengths / s * (1 - 1e-12)).astype(np.intp))
    out = [arr[:1]]
    for a, d, k in zip(arr[:-1], seg, parts, strict=True):
        t = np.arange(1, k + 1, dtype=np.float64) / k
        out.append(a + t[:, None] * d)
    pts = np.concatenate(out)
    pts[np.cumsum(np.concatenate([[0], parts]))] = arr  # corners exactly
    return pts


class RouteGrid:
    r"""A whole parade route discretized once; route instances are stretches of it.

    The timeline and the service see a moving parade: instance :math:`r(k)` is the stretch of
    the route between arc lengths ``start_m`` (tail) and ``end_m`` (head). Discretizing every
    instance on its own would give new points at every step (the tail moves by an arbitrary
    distance), defeating :class:`~planner.visibility.SightCache`. :meth:`stretch` instead
    returns the points of the route's own discretization (:func:`discretize_route`) inside the
    stretch plus its two ends, so consecutive instances share all but about two points, and
    the spacing and corner guarantees still hold.

    Parameters
    ----------
    route
        ``(k, 2)`` polyline of the whole route.
    spacing_m
        Largest gap between consecutive points (default 10 m).
    scene
        If given, the route is checked against the footprints.

    Attributes
    ----------
    points
        ``(M, 2)`` discretization of the whole route.
    arc_m
        ``(M,)`` arc length of each point from the route's start.
    length_m
        Total arc length.
    """

    def __init__(
        self,
        route: npt.ArrayLike,
        spacing_m: float = DEFAULT_SPACING_M,
        *,
        scene: Scene | None = None,
    ) -> None:
        self.vertices = validate_route(route, scene)
        self.points = discretize_route(self.vertices, spacing_m)
        self._vertex_arc = np.concatenate(
            [[0.0], np.cumsum(np.hypot(*np.diff(self.vertices, axis=0).T))]
        )
        self.length_m = float(self._vertex_arc[-1])
        self.arc_m = self._arc_of_points()

    def _arc_of_points(self) -> npt.NDArray[np.float64]:
        steps = np.hypot(*np.diff(self.points, axis=0).T)
        return np.concatenate([[0.0], np.cumsum(steps)])

    def at(self, arc_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """``(k, 2)`` positions at arc lengths ``arc_m`` (``(k,)``, clipped to the route)."""
        s = np.clip(np.atleast_1d(np.asarray(arc_m, dtype=np.float64)), 0.0, self.length_m)
        seg = np.clip(
            np.searchsorted(self._vertex_arc, s, side="right") - 1, 0, len(self.vertices) - 2
        )
        a = self.vertices[seg]
        d = self.vertices[seg + 1] - a
        length = self._vertex_arc[seg + 1] - self._vertex_arc[seg]
        t = (s - self._vertex_arc[seg]) / length
        out: npt.NDArray[np.float64] = a + t[:, None] * d
        return out

    def stretch(self, start_m: float, end_m: float) -> npt.NDArray[np.float64]:
        """Points of the instance between arc lengths ``start_m`` and ``end_m``.

        Returns
        -------
        ``(m, 2)``: the point at ``start_m``, every grid point strictly between, the point at
        ``end_m`` (grid points within 1 mm of an end are merged into it).

        Raises
        ------
        PlannerInputError
            Non-finite values, ``start_m >= end_m``, or a stretch outside ``[0, length_m]``
            (beyond 1 mm).
        """
        s0, s1 = float(start_m), float(end_m)
        if not (math.isfinite(s0) and math.isfinite(s1)):
            raise PlannerInputError("start_m", "start_m and end_m must be finite")
        if not s0 < s1:
            raise PlannerInputError("end_m", f"must exceed start_m ({s0}), got {s1}")
        if s0 < -1e-3 or s1 > self.length_m + 1e-3:
            raise PlannerInputError(
                "end_m" if s1 > self.length_m + 1e-3 else "start_m",
                f"stretch [{s0}, {s1}] m leaves the route [0, {self.length_m:.3f}] m",
            )
        inner = np.flatnonzero((self.arc_m > s0 + 1e-3) & (self.arc_m < s1 - 1e-3))
        ends = self.at([s0, s1])
        return np.concatenate([ends[:1], self.points[inner], ends[1:]])
