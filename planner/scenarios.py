"""The parades everyone plays: the report's study city and a rotated-grid city, as plain ENU data.

Pure, deterministic data builders. A scenario is polygons (building footprints with optional
heights), the scene bounds, the whole parade route and the sequence of route instances
``r(k)`` the parade shows at each step: the parade's current stretch, its tail and head moving
along the long route, growing at the start, turning corners, shrinking at the end.

Nothing here imports the planner's computational modules: the data stays plain numpy arrays and
tuples of vertices, so the service can convert it to GeoJSON (after a frame conversion, with
``geodetic_origin``) and the planner can build its :class:`~planner.scene.Scene` from it.

Conventions
-----------
* ENU metres: ``x`` east, ``y`` north; heights above ground.
* A footprint is a simple polygon given counter-clockwise, not closed (the first vertex is not
  repeated).
* ``height_m=None`` means "height unknown": the building occludes at every altitude, like a 2D
  obstacle.
* The route runs on street centre lines; streets are 20 to 30 m wide and blocks 60 to 120 m, so
  drones kept a standoff of 15 m from the crowd and a clearance of 5 m from the facades find free
  space at intersections, in the side streets, in the plazas and on the ring road around the city.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from planner.errors import PlannerInputError

__all__ = [
    "SCENARIOS",
    "BuildingData",
    "ParadeScenario",
    "city_scenario",
    "get_scenario",
    "polyline_length",
    "report_city",
    "rotated_grid",
    "route_stretch",
]

FloatArray = NDArray[np.float64]
Point = tuple[float, float]


@dataclass(frozen=True)
class BuildingData:
    """One building footprint: a polygon (counter-clockwise, not closed), its courtyards and a
    height.

    Parameters
    ----------
    name
        A short label (``"B3"``), unique within the scenario.
    footprint
        The polygon's vertices ``((x0, y0), (x1, y1), ...)`` in ENU metres, at least three.
    height_m
        Height above ground in metres, or ``None`` when unknown: the building then occludes at
        every altitude.
    holes
        Courtyards, each a ring of vertices (any orientation, not closed).
    """

    name: str
    footprint: tuple[Point, ...]
    height_m: float | None = None
    holes: tuple[tuple[Point, ...], ...] = ()

    def __post_init__(self) -> None:
        if len(self.footprint) < 3:
            raise PlannerInputError("footprint", "a polygon needs at least three vertices")
        coords = np.asarray(self.footprint, dtype=float)
        if coords.shape != (len(self.footprint), 2) or not np.all(np.isfinite(coords)):
            raise PlannerInputError("footprint", "vertices must be finite (x, y) pairs")
        if _signed_area(coords) <= 0.0:
            raise PlannerInputError("footprint", "vertices must be counter-clockwise")
        if self.height_m is not None and not (math.isfinite(self.height_m) and self.height_m > 0.0):
            raise PlannerInputError("height_m", "must be a positive finite number or None")

    @property
    def vertices(self) -> FloatArray:
        """The footprint as an ``(p, 2)`` array."""
        return np.asarray(self.footprint, dtype=float)


@dataclass(frozen=True, eq=False)
class ParadeScenario:
    """A city and a parade: everything a timeline needs, as plain ENU data.

    Parameters
    ----------
    name
        Registry key (``"report"``, ``"rotated"``).
    description
        One sentence for figure titles and logs.
    bounds
        ``(xmin, ymin, xmax, ymax)`` of the workspace, ENU metres.
    buildings
        The footprints, see :class:`BuildingData`.
    route
        The whole parade route, ``(R, 2)``, a polyline along street centre lines.
    instances
        The route instance ``r(k)`` shown at every step ``k``: ``K`` polylines, each ``(p_k, 2)``
        with ``p_k >= 2``, each a stretch of ``route``.
    tail_m, head_m
        Arc length along ``route`` of the parade's tail and head at every step, ``(K,)``:
        ``instances[k] == route_stretch(route, tail_m[k], head_m[k])``.
    geodetic_origin
        ``(lat_deg, lon_deg, alt_m)`` suggested as the ENU origin when the scenario is turned
        into GeoJSON or flown in a simulator.
    geofence
        An optional polygon (counter-clockwise vertices) drones must stay inside, or ``None``.
    street_width_m
        ``(narrowest, widest)`` street in the layout, for documentation and tests.
    """

    name: str
    description: str
    bounds: tuple[float, float, float, float]
    buildings: tuple[BuildingData, ...]
    route: FloatArray
    instances: tuple[FloatArray, ...]
    tail_m: FloatArray
    head_m: FloatArray
    geodetic_origin: tuple[float, float, float]
    geofence: tuple[Point, ...] | None = None
    street_width_m: tuple[float, float] = (20.0, 30.0)
    tags: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        xmin, ymin, xmax, ymax = self.bounds
        if not (xmin < xmax and ymin < ymax):
            raise PlannerInputError("bounds", "need xmin < xmax and ymin < ymax")
        if not self.instances:
            raise PlannerInputError("instances", "a parade needs at least one route instance")
        if len(self.tail_m) != len(self.instances) or len(self.head_m) != len(self.instances):
            raise PlannerInputError("head_m", "one tail and one head per instance")
        names = [b.name for b in self.buildings]
        if len(set(names)) != len(names):
            raise PlannerInputError("buildings", "building names must be unique")
        for arr in (self.route, self.tail_m, self.head_m, *self.instances):
            arr.setflags(write=False)

    @property
    def steps(self) -> int:
        """Number of route instances ``K``."""
        return len(self.instances)

    @property
    def footprints(self) -> tuple[FloatArray, ...]:
        """Every footprint as a ``(p, 2)`` array, in building order."""
        return tuple(b.vertices for b in self.buildings)

    @property
    def heights_m(self) -> tuple[float | None, ...]:
        """Every building's height (``None`` when unknown), in building order."""
        return tuple(b.height_m for b in self.buildings)


# --------------------------------------------------------------------------------------------
# Geometry helpers (pure numpy).


def _signed_area(coords: FloatArray) -> float:
    x, y = coords[:, 0], coords[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def polyline_length(points: FloatArray) -> float:
    """Total arc length of a polyline ``(p, 2)``, metres."""
    pts = np.asarray(points, dtype=float)
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))


def route_stretch(route: FloatArray, start_m: float, end_m: float) -> FloatArray:
    """The part of ``route`` between arc lengths ``start_m`` and ``end_m``, corners kept.

    Parameters
    ----------
    route
        A polyline ``(R, 2)``.
    start_m, end_m
        Arc lengths with ``0 <= start_m < end_m <= length(route)``.

    Returns
    -------
    ndarray
        ``(p, 2)``: the point at ``start_m``, every vertex of ``route`` strictly between, and the
        point at ``end_m``.
    """
    pts = np.asarray(route, dtype=float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate(([0.0], np.cumsum(seg)))
    total = float(cum[-1])
    if not (0.0 <= start_m < end_m <= total + 1e-9):
        raise PlannerInputError("end_m", f"need 0 <= start < end <= {total:.3f}")

    def at(s: float) -> FloatArray:
        i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
        frac = 0.0 if seg[i] == 0.0 else (s - cum[i]) / seg[i]
        return np.asarray(pts[i] + min(max(frac, 0.0), 1.0) * (pts[i + 1] - pts[i]))

    inner = pts[(cum > start_m + 1e-9) & (cum < end_m - 1e-9)]
    return np.vstack([at(start_m), inner, at(end_m)])


def _rect(x0: float, y0: float, x1: float, y1: float) -> tuple[Point, ...]:
    return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))


def _parade_schedule(
    total_m: float, steps: int, start_m: float, max_length_m: float, min_length_m: float
) -> tuple[FloatArray, FloatArray]:
    """Tail and head arc lengths: the head advances at a constant pace and reaches the end of
    the route with a few steps to spare; the tail follows ``max_length_m`` behind (so the parade
    grows at the start) and keeps moving after the head stops (so it shrinks at the end)."""
    grow_steps = steps - 1 - max(2, steps // 6)
    pace = (total_m - start_m) / grow_steps
    raw_head = start_m + pace * np.arange(steps, dtype=float)
    head = np.minimum(raw_head, total_m)
    tail = np.clip(raw_head - max_length_m, 0.0, None)
    tail = np.minimum(tail, head - min_length_m)
    return tail, head


def _instances(route: FloatArray, tail: FloatArray, head: FloatArray) -> tuple[FloatArray, ...]:
    return tuple(route_stretch(route, float(t), float(h)) for t, h in zip(tail, head, strict=True))


def city_scenario(
    name: str,
    description: str,
    buildings: Sequence[BuildingData],
    route: FloatArray,
    *,
    geodetic_origin: tuple[float, float, float],
    geofence: Sequence[Point] | None = None,
    step_m: float = 40.0,
    parade_length_m: float = 400.0,
    tags: tuple[str, ...] = (),
) -> ParadeScenario:
    """A parade through any city (e.g. one read from OpenStreetMap by the service): the head
    advances ``step_m`` a step from ``step_m`` in, the parade grows to ``parade_length_m`` and
    shrinks again at the end, as in the report's study. Bounds: the footprints' and the
    route's bounding box (the geofence's when given)."""
    route = np.asarray(route, dtype=np.float64)
    total = polyline_length(route)
    if not step_m > 0 or total < 2 * step_m:
        raise PlannerInputError("route", f"{total:.0f} m is too short for {step_m:g} m steps")
    steps = max(3, math.ceil(total / step_m) + 3)
    tail, head = _parade_schedule(
        total, steps, start_m=step_m, max_length_m=parade_length_m, min_length_m=step_m
    )
    every = [route, *(b.vertices for b in buildings)]
    if geofence is not None:
        every = [np.asarray(geofence, dtype=np.float64)]
    xy = np.concatenate(every)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    return ParadeScenario(
        name=name,
        description=description,
        bounds=(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])),
        buildings=tuple(buildings),
        route=route,
        instances=_instances(route, tail, head),
        tail_m=tail,
        head_m=head,
        geodetic_origin=geodetic_origin,
        geofence=None if geofence is None else tuple((float(x), float(y)) for x, y in geofence),
        tags=tags,
    )


# --------------------------------------------------------------------------------------------
# The report's study.

REPORT_STEPS = 37
"""The report's parade is sampled into ``k_1 .. k_37``."""


def report_city() -> ParadeScenario:
    """The report's study: a 2D city of 10 building blocks and a 37-step parade through it.

    Layout (ENU metres, bounds ``(0, 0, 525, 402)``): a 4 x 3 grid of block slots, two of them
    left open as plazas, so 10 rectangular blocks 70 to 110 m wide and 80 to 100 m deep. The
    streets between the blocks are 22 to 30 m wide (the two avenues the parade uses most are
    30 m); a 40 m ring road runs round the city. Seven blocks have heights (9 to 60 m); three
    have none and occlude at any altitude.

    The route (about 1.47 km, seven straight legs, six corners) enters from the west on the
    avenue at ``y = 135``, turns south, east along the southern ring road, north up the avenue at
    ``x = 400``, west along the street at ``y = 261``, north up the avenue at ``x = 155`` and east
    along the northern ring road. The parade is at most 350 m long: it grows from 50 m during the
    first steps, moves with a constant head pace, and shrinks once its head has reached the end.
    """
    # Block slots: columns (x) and rows (y); streets between them.
    cols = ((40.0, 140.0), (170.0, 250.0), (275.0, 385.0), (415.0, 485.0))
    rows = ((40.0, 120.0), (150.0, 250.0), (272.0, 362.0))
    plazas = {(1, 1), (3, 0)}  # (col, row) slots left open
    heights: dict[tuple[int, int], float | None] = {
        (0, 0): 24.0,
        (1, 0): None,
        (2, 0): 12.0,
        (0, 1): 45.0,
        (2, 1): None,
        (3, 1): 18.0,
        (0, 2): 9.0,
        (1, 2): 60.0,
        (2, 2): 30.0,
        (3, 2): None,
    }
    buildings: list[BuildingData] = []
    for r, (y0, y1) in enumerate(rows):
        for c, (x0, x1) in enumerate(cols):
            if (c, r) in plazas:
                continue
            name = f"B{len(buildings) + 1}"
            buildings.append(BuildingData(name, _rect(x0, y0, x1, y1), heights[(c, r)]))

    route = np.array(
        [
            (0.0, 135.0),  # enters from the west on the avenue between rows 0 and 1
            (262.5, 135.0),
            (262.5, 20.0),  # south along the 25 m street, onto the southern ring road
            (400.0, 20.0),
            (400.0, 261.0),  # north up the 30 m avenue
            (155.0, 261.0),  # west along the 22 m street, past the plaza
            (155.0, 382.0),  # north up the 30 m avenue onto the northern ring road
            (505.0, 382.0),  # east to the north-east corner
        ]
    )
    tail, head = _parade_schedule(
        polyline_length(route), REPORT_STEPS, start_m=50.0, max_length_m=350.0, min_length_m=40.0
    )
    return ParadeScenario(
        name="report",
        description="report study: 10 building blocks, 37-step parade",
        bounds=(0.0, 0.0, 525.0, 402.0),
        buildings=tuple(buildings),
        route=route,
        instances=_instances(route, tail, head),
        tail_m=tail,
        head_m=head,
        geodetic_origin=(39.5296, -119.8138, 1373.0),  # Reno, NV: the report's university
        geofence=None,
        street_width_m=(22.0, 30.0),
        tags=("axis-aligned", "rectangles"),
    )


# --------------------------------------------------------------------------------------------
# A rotated street grid with non-rectangular footprints (the demo's city).

ROTATED_STEPS = 25
ROTATION_DEG = 27.0


def rotated_grid() -> ParadeScenario:
    """A street grid rotated by 27 degrees, with an L-shaped (concave) and a chamfered block.

    Built in grid coordinates ``(u, v)`` (a 370 x 245 m city with a 30 m ring road, blocks 80 to
    95 m, streets 25 m), then rotated counter-clockwise by ``ROTATION_DEG`` about ``(0, 0)`` and
    shifted so the workspace bounds start at ``(0, 0)``. Six buildings: three rotated rectangles,
    one L-shaped (concave) footprint, one rectangle with a chamfered corner (a pentagon) and one
    small pavilion in the middle of a plaza. The geofence is a rotated rectangle, so the
    corners of the axis-aligned bounds are out of bounds for drones (the fence is the city
    rectangle and a 25 m verge round it).

    The parade (about 1 km, 25 steps, at most 250 m long) spirals inwards: east along the middle
    street, north, east on the northern ring road, south on the eastern one, west on the southern
    one, and north up a side street towards the middle.
    """
    blocks_uv: list[tuple[str, tuple[Point, ...], float | None]] = [
        # L-shape: the slot [30, 120] x [135, 215] without its north-east corner.
        (
            "L1",
            (
                (30.0, 135.0),
                (120.0, 135.0),
                (120.0, 175.0),
                (80.0, 175.0),
                (80.0, 215.0),
                (30.0, 215.0),
            ),
            35.0,
        ),
        ("R2", _rect(30.0, 30.0, 120.0, 110.0), None),
        ("R3", _rect(145.0, 135.0, 235.0, 215.0), 20.0),
        # Chamfered corner facing the south-east intersection.
        (
            "P4",
            ((260.0, 30.0), (315.0, 30.0), (340.0, 55.0), (340.0, 110.0), (260.0, 110.0)),
            50.0,
        ),
        ("R5", _rect(260.0, 135.0, 340.0, 215.0), 14.0),
        # A pavilion in the plaza [145, 235] x [30, 110].
        ("K6", _rect(175.0, 55.0, 205.0, 85.0), 8.0),
    ]
    fence_uv = _rect(-25.0, -25.0, 395.0, 270.0)  # the city and a 25 m verge round it
    route_uv = np.array(
        [
            (0.0, 122.5),
            (247.5, 122.5),
            (247.5, 230.0),
            (355.0, 230.0),
            (355.0, 15.0),
            (132.5, 15.0),
            (132.5, 95.0),
        ]
    )

    theta = math.radians(ROTATION_DEG)
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    fence_rot = np.asarray(fence_uv, dtype=float) @ rot.T
    margin = 10.0
    shift = -fence_rot.min(axis=0) + margin

    def to_enu(points: Sequence[Point] | FloatArray) -> FloatArray:
        return np.asarray(np.asarray(points, dtype=float) @ rot.T + shift)

    def as_tuple(points: FloatArray) -> tuple[Point, ...]:
        return tuple((round(float(x), 6), round(float(y), 6)) for x, y in points)

    buildings = tuple(BuildingData(name, as_tuple(to_enu(fp)), h) for name, fp, h in blocks_uv)
    fence = to_enu(fence_uv)
    xmax, ymax = (fence.max(axis=0) + margin).tolist()
    route = to_enu(route_uv)
    tail, head = _parade_schedule(
        polyline_length(route), ROTATED_STEPS, start_m=40.0, max_length_m=250.0, min_length_m=40.0
    )
    return ParadeScenario(
        name="rotated",
        description=f"street grid rotated {ROTATION_DEG:g} deg, concave and chamfered blocks",
        bounds=(0.0, 0.0, round(xmax, 6), round(ymax, 6)),
        buildings=buildings,
        route=route,
        instances=_instances(route, tail, head),
        tail_m=tail,
        head_m=head,
        geodetic_origin=(47.3769, 8.5417, 408.0),  # Zurich
        geofence=as_tuple(fence),
        street_width_m=(25.0, 30.0),
        tags=("rotated", "concave", "geofence"),
    )


SCENARIOS: dict[str, Callable[[], ParadeScenario]] = {
    "report": report_city,
    "rotated": rotated_grid,
}
"""Scenario builders by name."""


def get_scenario(name: str) -> ParadeScenario:
    """Build the scenario registered as ``name`` (see :data:`SCENARIOS`)."""
    try:
        builder = SCENARIOS[name]
    except KeyError:
        known = ", ".join(sorted(SCENARIOS))
        raise PlannerInputError("scenario", f"unknown scenario {name!r}; known: {known}") from None
    return builder()
