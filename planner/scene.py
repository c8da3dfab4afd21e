"""Scene geometry: building footprints (optionally with a height and courtyards) inside bounds.

Everything is in local ENU metres: ``x`` east, ``y`` north, heights up from the ground.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import Polygon, box

from planner.errors import PlannerInputError
from planner.prepared import PerThread, built_tree, prepared_copies

__all__ = ["Building", "Scene", "as_polygon_vertices"]

#: Polygons with an area below this (m^2) are rejected as degenerate.
MIN_AREA_M2 = 1e-6


def as_polygon_vertices(vertices: npt.ArrayLike, name: str) -> tuple[tuple[float, float], ...]:
    """Validate a simple polygon and return its vertices normalized.

    Parameters
    ----------
    vertices
        ``(k, 2)`` array-like of ``(x, y)`` vertices; the ring may or may not repeat its first
        vertex at the end. Consecutive duplicate vertices are dropped.
    name
        Field name used in the error.

    Returns
    -------
    tuple of (x, y)
        The vertices, counter-clockwise, without a closing duplicate.

    Raises
    ------
    PlannerInputError
        If the array is not ``(k, 2)``, holds a non-finite value, has fewer than three distinct
        vertices, has (almost) no area, or is not a simple polygon (self-intersecting or
        self-touching).
    """
    try:
        arr = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PlannerInputError(name, f"not an array of (x, y) vertices: {exc}") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise PlannerInputError(name, f"must have shape (k, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PlannerInputError(name, "contains a NaN or infinite coordinate")
    keep = np.ones(len(arr), dtype=bool)
    keep[1:] = np.any(arr[1:] != arr[:-1], axis=1)
    arr = arr[keep]
    if len(arr) > 1 and np.all(arr[0] == arr[-1]):
        arr = arr[:-1]
    if len(arr) < 3:
        raise PlannerInputError(name, "needs at least 3 distinct vertices")
    poly = Polygon(arr)
    if not poly.is_valid:
        reason = shapely.is_valid_reason(poly)
        raise PlannerInputError(name, f"not a simple polygon ({reason})")
    if poly.area < MIN_AREA_M2:
        raise PlannerInputError(name, f"degenerate polygon (area {poly.area:.3g} m^2)")
    if not poly.exterior.is_ccw:
        arr = arr[::-1]
    return tuple((float(x), float(y)) for x, y in arr)


@dataclass(frozen=True)
class Building:
    """A building: a polygon footprint, optionally with holes, optionally extruded to a height.

    Parameters
    ----------
    footprint
        ``(k, 2)`` exterior vertices in ENU metres, any orientation, convex or concave, rotated
        or not; a repeated closing vertex is allowed. Stored as a counter-clockwise tuple of
        ``(x, y)`` pairs without the closing vertex.
    height_m
        Roof height above the ground in metres, or ``None`` for "unknown / tall": such a
        building occludes every sight line whose ground projection crosses it (2D occlusion).
        With a height the building is the prism ``footprint x [0, height_m]``.
    holes
        Inner rings (courtyards), each ``(k, 2)`` like ``footprint``; a courtyard is free space,
        so the prism is the footprint minus its holes. Stored clockwise.

    Raises
    ------
    PlannerInputError
        ``footprint`` or a hole not a simple non-degenerate polygon, the holes not inside the
        footprint or touching each other (the polygon with its holes not valid); ``height_m``
        not finite or ``<= 0``.
    """

    footprint: npt.ArrayLike
    height_m: float | None = None
    holes: Sequence[npt.ArrayLike] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "footprint", as_polygon_vertices(self.footprint, "footprint"))
        holes = tuple(as_polygon_vertices(h, f"holes[{i}]")[::-1] for i, h in enumerate(self.holes))
        object.__setattr__(self, "holes", holes)
        if holes:
            poly = Polygon(self.footprint, holes)
            if not poly.is_valid:
                reason = shapely.is_valid_reason(poly)
                raise PlannerInputError("holes", f"not inside the footprint ({reason})")
        if self.height_m is not None:
            h = float(self.height_m)
            if not math.isfinite(h) or h <= 0:
                raise PlannerInputError("height_m", f"must be finite and > 0, got {self.height_m}")
            object.__setattr__(self, "height_m", h)

    @cached_property
    def vertices(self) -> npt.NDArray[np.float64]:
        """``(k, 2)`` counter-clockwise exterior vertices."""
        out = np.array(self.footprint, dtype=np.float64)
        out.setflags(write=False)
        return out

    @cached_property
    def rings(self) -> tuple[npt.NDArray[np.float64], ...]:
        """Every boundary ring, ``(k, 2)`` each without the closing vertex: the exterior
        (counter-clockwise) first, then the holes (clockwise), so the interior is on the left
        of every edge."""
        out = [self.vertices]
        for h in self.holes:
            arr = np.array(h, dtype=np.float64)
            arr.setflags(write=False)
            out.append(arr)
        return tuple(out)

    @cached_property
    def polygon(self) -> Polygon:
        """The footprint (with its holes) as a shapely polygon, unprepared: it is shared
        between threads (:mod:`planner.prepared`; :attr:`Scene.building_tree` holds prepared
        copies)."""
        return Polygon(self.vertices, [np.asarray(h) for h in self.holes])

    @property
    def occlusion_height_m(self) -> float:
        """Height used for occlusion: ``height_m``, or ``inf`` when unknown."""
        return math.inf if self.height_m is None else self.height_m


@dataclass(frozen=True)
class Scene:
    """Buildings inside rectangular bounds, optionally restricted to a geofence.

    Parameters
    ----------
    buildings
        The buildings (may overlap; occlusion is decided per building).
    bounds
        ``(x_min, y_min, x_max, y_max)`` in ENU metres: where guard candidates are sampled.
    geofence
        Optional ``(k, 2)`` simple polygon: candidates and flight paths must stay inside it.

    Raises
    ------
    PlannerInputError
        ``bounds`` not four finite numbers with ``x_min < x_max`` and ``y_min < y_max``;
        ``buildings`` not a sequence of :class:`Building`; ``geofence`` not a simple polygon
        or not overlapping the bounds; ``buildings`` covering all of the bounds (inside the
        geofence), leaving no free space.
    """

    buildings: tuple[Building, ...]
    bounds: tuple[float, float, float, float]
    geofence: npt.ArrayLike | None = field(default=None)

    def __post_init__(self) -> None:
        try:
            buildings = tuple(self.buildings)
        except TypeError:
            raise PlannerInputError("buildings", "must be a sequence of Building") from None
        for i, b in enumerate(buildings):
            if not isinstance(b, Building):
                raise PlannerInputError(f"buildings[{i}]", f"not a Building: {type(b).__name__}")
        object.__setattr__(self, "buildings", buildings)
        try:
            bounds = tuple(float(v) for v in self.bounds)
        except (TypeError, ValueError):
            raise PlannerInputError("bounds", "must be (x_min, y_min, x_max, y_max)") from None
        if len(bounds) != 4 or not all(math.isfinite(v) for v in bounds):
            raise PlannerInputError("bounds", "must be four finite numbers")
        if not (bounds[0] < bounds[2] and bounds[1] < bounds[3]):
            raise PlannerInputError("bounds", "needs x_min < x_max and y_min < y_max")
        object.__setattr__(self, "bounds", bounds)
        if self.geofence is not None:
            object.__setattr__(self, "geofence", as_polygon_vertices(self.geofence, "geofence"))
            fence = self.geofence_polygon
            if fence is None or not fence.intersects(self.bounds_polygon):
                raise PlannerInputError("geofence", "does not overlap the scene bounds")
        if self.free_region().area < MIN_AREA_M2:
            raise PlannerInputError("buildings", "cover the whole scene: no free space")

    @cached_property
    def bounds_polygon(self) -> Polygon:
        """The bounds as a shapely box."""
        return box(*self.bounds)

    @cached_property
    def geofence_polygon(self) -> Polygon | None:
        """The geofence as a shapely polygon (unprepared, shared between threads), or
        ``None``."""
        if self.geofence is None:
            return None
        return Polygon(np.asarray(self.geofence, dtype=np.float64))

    @cached_property
    def footprints(self) -> shapely.geometry.base.BaseGeometry:
        """Union of every footprint (an empty polygon when there are no buildings)."""
        return shapely.union_all([b.polygon for b in self.buildings])

    def inflated(
        self, clearance_m: float, *, above_m: float | None = None
    ) -> shapely.geometry.base.BaseGeometry:
        r"""Union of the footprints grown by ``clearance_m``.

        Each footprint is buffered with mitred joins (mitre limit 2, bevelled beyond), which
        contains the exact Minkowski sum with a disc of radius ``clearance_m`` and keeps a
        rectangle a rectangle, so the visibility graph stays small. A point outside the result
        is farther than ``clearance_m`` from every footprint.

        Parameters
        ----------
        clearance_m
            Finite ``>= 0``; ``0`` returns the plain union.
        above_m
            If given, only the buildings an aircraft at this altitude would not clear by
            ``clearance_m``: those whose :attr:`Building.occlusion_height_m` exceeds
            ``above_m - clearance_m`` (unknown heights always count). ``None``: every building.
        """
        c = float(clearance_m)
        if not math.isfinite(c) or c < 0:
            raise PlannerInputError("clearance_m", f"must be finite and >= 0, got {clearance_m}")
        if above_m is None:
            return _inflate(self, c, -math.inf)
        a = float(above_m)
        if math.isnan(a):
            raise PlannerInputError("above_m", "must be a number or None")
        return _inflate(self, c, a - c)

    def free_region(self, clearance_m: float = 0.0) -> shapely.geometry.base.BaseGeometry:
        """Bounds (within the geofence) minus the footprints inflated by ``clearance_m``
        (memoized: a city's takes a few hundred milliseconds)."""
        memo: dict[float, shapely.geometry.base.BaseGeometry] = self.__dict__.setdefault(
            "_free_memo", {}
        )
        key = float(clearance_m)
        if key not in memo:
            region = self.bounds_polygon
            if self.geofence_polygon is not None:
                region = region.intersection(self.geofence_polygon)
            if self.buildings:
                region = region.difference(self.inflated(clearance_m))
            memo[key] = region
        return memo[key]

    @cached_property
    def edges(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Footprint edges for the vectorized line-of-sight test.

        Returns
        -------
        segments : ``(E, 2, 2)`` array
            ``segments[e] = [[ax, ay], [bx, by]]`` for every edge of every ring of every
            footprint (:attr:`Building.rings` order, building by building).
        heights : ``(E,)`` array
            The edge's building :attr:`Building.occlusion_height_m` (``inf`` when unknown).
        """
        segs: list[npt.NDArray[np.float64]] = []
        hs: list[npt.NDArray[np.float64]] = []
        for b in self.buildings:
            for v in b.rings:
                segs.append(np.stack([v, np.roll(v, -1, axis=0)], axis=1))
                hs.append(np.full(len(v), b.occlusion_height_m))
        if segs:
            out = (np.concatenate(segs), np.concatenate(hs))
        else:
            out = (np.zeros((0, 2, 2)), np.zeros(0))
        for arr in out:
            arr.setflags(write=False)
        return out

    @cached_property
    def edge_buildings(self) -> npt.NDArray[np.intp]:
        """``(E,)`` index into :attr:`buildings` of the building each of :attr:`edges` bounds."""
        counts = [sum(len(v) for v in b.rings) for b in self.buildings]
        out = np.repeat(np.arange(len(counts), dtype=np.intp), counts)
        out.setflags(write=False)
        return out

    @cached_property
    def edge_tree(self) -> shapely.STRtree:
        """An R-tree over :attr:`edges` (tree index = edge index), for box queries."""
        return built_tree(shapely.linestrings(self.edges[0]))

    @cached_property
    def _building_trees(self) -> PerThread[shapely.STRtree]:
        return PerThread(lambda: built_tree(prepared_copies([b.polygon for b in self.buildings])))

    @property
    def building_tree(self) -> shapely.STRtree:
        """An R-tree over prepared copies of the buildings' polygons, this thread's own (tree
        index = building index; its ``geometries`` are what predicates should query: see
        :mod:`planner.prepared`)."""
        return self._building_trees.get()


def _inflate(
    scene: Scene, clearance_m: float, taller_than_m: float
) -> shapely.geometry.base.BaseGeometry:
    """The buildings taller than ``taller_than_m``, inflated; memoized on the scene instance
    (the scene is immutable)."""
    memo: dict[tuple[float, float], shapely.geometry.base.BaseGeometry] = scene.__dict__.setdefault(
        "_inflated_memo", {}
    )
    key = (clearance_m, taller_than_m)
    if key not in memo:
        grown: dict[float, list[Polygon]] = scene.__dict__.setdefault("_grown_memo", {})
        if clearance_m not in grown:  # one buffer per building and clearance, for every height
            grown[clearance_m] = [
                b.polygon.buffer(clearance_m, join_style="mitre", mitre_limit=2.0)
                if clearance_m > 0
                else b.polygon
                for b in scene.buildings
            ]
        polys = [
            g
            for g, b in zip(grown[clearance_m], scene.buildings, strict=True)
            if b.occlusion_height_m > taller_than_m
        ]
        # unprepared: shared between threads (planner.prepared)
        memo[key] = shapely.union_all(polys) if polys else Polygon()
    return memo[key]
