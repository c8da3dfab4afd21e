r"""Mission spec -> planner objects, and one route update -> one plan (ENU metres).

:class:`PlanningState` is everything a mission reuses across its route updates, built once
from the stored spec (and rebuilt identically from it after a restart: the same spec and seed
give the same candidates):

* the **frame** at the mission origin and the **scene**: building footprints (converted to
  ENU once, at build time), their heights, the optional geofence. The scene bounds are the
  geofence's bounding box when there is a geofence; without one they are the bounding box of
  the buildings and the origin, grown on every side by the camera's horizontal reach (a guard
  farther than that from everything sees nothing useful). Give a geofence to plan elsewhere;
* the **camera** (``fov_deg``, ``range_m``, ``altitude_m``);
* the **candidates**: ``n`` positions sampled once (seeded) in the free space *with the
  clearance only*. The route changes with every update, so the **standoff** cannot be built
  into the sampling: at each update the candidates closer than ``standoff_m`` to the current
  route are masked out of the selection (the same per-step rule as
  :class:`planner.timeline.ParadeTimeline`). ``n`` therefore counts candidates sampled; an
  update chooses among those not over the crowd at that moment, and an update that leaves fewer
  than ``robots`` of them is refused (422 on ``body.geometry.coordinates``);
* the **sight cache** (:class:`planner.visibility.SightCache`): line of sight of every
  candidate, per route point, ray-cast only for points never seen before. It is a pure memo
  (it never changes a result) and is dropped and restarted when it holds more than
  :data:`MAX_CACHE_BYTES` worth of rows;
* the **conflict graph** of the candidates at ``min_separation_m + station_margin_m`` (room
  for two guards' hover wander) and the **flight graph**
  (visibility graph round the footprints inflated by the clearance).

Route discretization (why not :func:`planner.route.discretize_route`)
---------------------------------------------------------------------
Consecutive updates of a moving parade share most of their route, but their tail and head
move by arbitrary distances, so discretizing each update on its own would move every point of
the first and last legs and defeat the sight cache. :func:`anchored_points` instead puts, on
every leg, the points of a fixed lattice of the leg's *infinite line*: arc positions
``k * spacing`` measured from the foot of the perpendicular from the ENU origin. Any two legs
on the same street line therefore share their interior points; the route's vertices (tail,
corners, head) are kept exactly; consecutive points are at most ``spacing_m`` apart; lattice
points within 1 mm of a vertex are merged into it.

One update
----------
:meth:`PlanningState.plan` validates the route against the footprints, discretizes it,
builds the coverage matrix over all candidates from the cache, masks the standoff, solves
(``planner.solve.solve``, default ``"l1+swap"``, warm-started from the previous selection),
and assigns the available vehicles to the new guards from their current positions over
collision-free paths, minimizing the longest flight first and the total second. When more
vehicles are available than guards are placed, the assignment also chooses *which* vehicles
fly (the others are left out of the plan). With zero robots the plan has no guards and every
route point has coverage 0.
"""

from __future__ import annotations

import copy
import itertools
import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
from scipy.spatial import cKDTree

from planner.assignment import bottleneck_assignment
from planner.camera import Camera
from planner.candidates import sample_candidates
from planner.coverage import compute_coverage
from planner.errors import PlannerInputError
from planner.kinematics import travel_time_s
from planner.local_search import greedy_fill
from planner.paths import FlightGraph
from planner.route import validate_route
from planner.scene import Building, Scene
from planner.separation import ConflictGraph, conflict_graph
from planner.solve import solve
from planner.visibility import SightCache, line_of_sight
from planner.visible_candidates import reachable_region, rescue_candidates, visible_candidates
from service.errors import FieldError
from service.frames import LocalFrame
from service.schemas import MissionBase

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Where route errors are reported in a route update body.
ROUTE_FIELD = "body.geometry.coordinates"
#: Most discretized route points of one update.
MAX_ROUTE_SAMPLES = 5_000
#: Most coverage-matrix entries (points x candidates) of one update (32 MB of float64; the
#: coverage step holds a few arrays of that size at once).
MAX_MATRIX_ENTRIES = 4_000_000
#: The sight cache is restarted when its rows would exceed this many bytes.
MAX_CACHE_BYTES = 64 * 2**20
#: Most expected pairs of candidates closer than the stations' separation (the conflict graph).
MAX_CONFLICT_PAIRS = 2_000_000
#: How far inside the mission's geofence the planner keeps, metres (see :func:`_inset`).
FENCE_INSET_M = 0.05
#: Lattice points closer than this to a vertex are merged into it, metres.
_MERGE_M = 1e-3

#: planner field -> mission body field, for errors raised while building the state.
_SPEC_FIELDS = {
    "fov_deg": "body.camera.fov_deg",
    "range_m": "body.camera.range_m",
    "altitude_m": "body.camera.altitude_m",
    "geofence": "body.geofence",
    "buildings": "body.buildings",
    "footprint": "body.buildings",
    "height_m": "body.buildings",
    "bounds": "body.geofence",
    "n": "body.candidates",
    "candidates": "body.candidates",
    "clearance_m": "body.clearance_m",
    "standoff_m": "body.standoff_m",
    "min_separation_m": "body.min_separation_m",
    "scene": "body.buildings",
}


def _inset(fence: FloatArray | None) -> FloatArray | None:
    """The geofence ring moved :data:`FENCE_INSET_M` inwards: the safety gate checks targets in
    its own projection of the lon/lat fence, where a point on the edge in this frame's can be a
    hair outside; the planner keeps that much inside."""
    if fence is None:
        return None
    inner = shapely.Polygon(fence).buffer(-FENCE_INSET_M, join_style="mitre")
    if not isinstance(inner, shapely.Polygon) or inner.is_empty:
        return fence
    out: FloatArray = np.asarray(inner.exterior.coords)
    return out


def spec_error(exc: PlannerInputError, prefix: str = "") -> FieldError:
    """A planner input error raised while building a mission's state, as an API field error."""
    field = _SPEC_FIELDS.get(exc.field.split("[", 1)[0], "body")
    return FieldError(prefix or field, exc.reason)


def route_error(exc: PlannerInputError) -> FieldError:
    """A planner input error about a route update, as a 422 on the route's coordinates."""
    return FieldError(ROUTE_FIELD, exc.reason)


# -- discretization -------------------------------------------------------------------------


def anchored_points(route: FloatArray, spacing_m: float) -> FloatArray:
    """Route points on a per-line lattice (see the module docstring), vertices kept.

    Parameters
    ----------
    route
        ``(k, 2)`` polyline without consecutive duplicates (``validate_route``'s output).
    spacing_m
        Largest gap between consecutive points, ``> 0``.

    Returns
    -------
    ``(m, 2)``: the first vertex, then for every leg its lattice points strictly inside (in
    route order) and its end vertex.
    """
    out: list[FloatArray] = [route[:1]]
    for a, b in itertools.pairwise(route):
        d = b - a
        length = math.hypot(float(d[0]), float(d[1]))
        u = d / length
        s_a = float(a @ u)
        k0 = math.floor((s_a + _MERGE_M) / spacing_m) + 1
        k1 = math.ceil((s_a + length - _MERGE_M) / spacing_m) - 1
        if k1 >= k0:
            s = np.arange(k0, k1 + 1, dtype=np.float64) * spacing_m - s_a
            out.append(a + s[:, None] * u)
        out.append(b[None, :])
    return np.concatenate(out)


# -- results --------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PlanResult:
    """One planned route update, ENU metres; vehicle order is the mission's vehicle order.

    Attributes
    ----------
    points
        ``(m, 2)`` discretized route points.
    vehicles
        The ``S`` vehicles given a guard.
    candidate_indices
        ``(S,)`` candidate index of each vehicle's guard.
    positions
        ``(S, 2)`` guard positions.
    headings_rad
        ``(S,)`` camera headings, ENU radians (counter-clockwise from east).
    guard_coverage
        ``(m, S)`` coverage of each route point by each guard (columns of ``A``).
    point_coverage
        ``(m,)`` total coverage of each route point.
    min_coverage, upper_bound
        The selection's minimum coverage and the LP bound (0 and 0 with no robots).
    paths
        Each vehicle's waypoints ``(w, 2)``, from its position to its guard.
    flight_m
        ``(S,)`` path lengths.
    allowed
        Candidates outside the standoff (the columns the solver could choose).
    compute_ms
        Wall-clock milliseconds of the planner step (discretize, coverage, solve, assign).
    arrival_s
        See the attribute.
    """

    points: FloatArray
    vehicles: tuple[str, ...]
    candidate_indices: IntArray
    positions: FloatArray
    headings_rad: FloatArray
    guard_coverage: FloatArray
    point_coverage: FloatArray
    min_coverage: float
    upper_bound: float
    paths: tuple[FloatArray, ...]
    flight_m: FloatArray
    allowed: int
    compute_ms: float
    #: ``(S,)`` seconds (parade clock) until each guard's vehicle is on station, when the
    #: plan counted arrivals (:func:`service.planning_ahead.plan_ahead`)
    arrival_s: FloatArray | None = None

    @property
    def robots(self) -> int:
        return len(self.vehicles)


# -- the mission's planning state -----------------------------------------------------------


#: A re-plan for the guard count keeps the guards in place unless a fresh selection's least
#: coverage is more than this share higher (a move costs coverage in transit, which the
#: max-min cannot see).
KEEP_GAIN = 0.25


def delays(takeoff_s: npt.ArrayLike | None, vehicles: int) -> FloatArray:
    """``(vehicles, 1)`` seconds each vehicle needs before its leg (:meth:`PlanningState.plan`'s
    ``takeoff_s``; zeros without it)."""
    if takeoff_s is None:
        return np.zeros((vehicles, 1))
    d = np.asarray(takeoff_s, dtype=np.float64).reshape(-1, 1)
    if len(d) != vehicles or not np.all(np.isfinite(d) & (d >= 0)):
        raise ValueError(f"takeoff_s must be {vehicles} finite seconds >= 0")
    return d


class PlanningState:
    """What a mission reuses across route updates (see the module docstring).

    Not thread-safe: the mission service serializes the updates of one mission.

    Parameters
    ----------
    spec
        The mission (a :class:`~service.schemas.MissionCreate` or stored
        :class:`~service.schemas.MissionPublic`).
    candidates
        ``n``, the resolved candidate count.

    Raises
    ------
    FieldError
        The spec is not plannable (camera range not above its altitude, buildings leaving no
        free space, a geofence that leaves no room), naming the body field.
    """

    def __init__(self, spec: MissionBase, candidates: int) -> None:
        t0 = time.perf_counter()
        self.frame: LocalFrame = spec.origin.frame()
        try:
            self.camera = Camera(
                fov_deg=spec.camera.fov_deg,
                range_m=spec.camera.range_m,
                altitude_m=spec.camera.altitude_m,
            )
        except PlannerInputError as exc:
            raise spec_error(exc) from None
        buildings: list[Building] = []
        for fp in spec.footprints(self.frame):
            try:
                buildings.append(Building(fp.exterior, fp.height_m, fp.holes))
            except PlannerInputError as exc:
                where = f"body.buildings.features.{fp.feature}.geometry.coordinates"
                raise spec_error(exc, where) from None
        fence = _inset(spec.geofence_enu(self.frame))
        try:
            self.scene = Scene(tuple(buildings), self._bounds(buildings, fence), fence)
        except PlannerInputError as exc:
            raise spec_error(exc) from None
        self._check_density(candidates, spec.clearance_m, spec.station_separation_m)
        self.spacing_m = spec.spacing_m
        self.standoff_m = spec.standoff_m
        self.clearance_m = spec.clearance_m
        self.station_separation_m = spec.station_separation_m
        self.seed = spec.seed
        self.requested = candidates
        # guards fly at the camera altitude or above (transit layers): buildings they clear by
        # the clearance are not obstacles
        self.flight_graph = FlightGraph(
            self.scene, spec.clearance_m, altitude_m=self.camera.altitude_m
        )
        #: where a vehicle can fly from the streets at the guard altitude: candidates stay there
        self.reachable = reachable_region(self.scene, spec.clearance_m, self.camera.altitude_m)
        #: route points candidates were placed for (``None``: uniform sampling, never extended)
        self.served: FloatArray | None = None
        self._tree: cKDTree | None = None
        #: candidates placed per route point when the route reaches new ground
        self.per_point: float | None = None
        self.candidates: FloatArray = np.zeros((0, 2))
        try:
            if spec.candidate_sampling == "uniform":
                first = sample_candidates(
                    self.scene,
                    candidates,
                    None,
                    clearance_m=spec.clearance_m,
                    standoff_m=0.0,
                    seed=spec.seed,
                )
            else:
                self.served = np.zeros((0, 2))
                planned = spec.planned_route_enu(self.frame)
                first = np.zeros((0, 2))
                if planned is not None:
                    try:
                        route = validate_route(planned, self.scene, name="planned_route")
                    except PlannerInputError as exc:
                        raise FieldError("body.planned_route.coordinates", exc.reason) from None
                    points = anchored_points(route, self.spacing_m)
                    try:
                        first = self._place(points, candidates, 0)
                    except PlannerInputError as exc:
                        raise FieldError("body.planned_route", exc.reason) from None
                    self.served = points
                    self.per_point = candidates / len(points)
        except PlannerInputError as exc:
            raise spec_error(exc) from None
        self._set_candidates(first)
        if self.served is not None and len(self.served):
            # the planned route's sight lines now, not in the first updates' time budget
            self.cache.visible(self.served)
        self.setup_s = time.perf_counter() - t0

    def _place(self, points: FloatArray, count: int, salt: int) -> FloatArray:
        """``count`` candidates where they see ``points`` (``planner.visible_candidates``),
        seeded by the mission's seed and ``salt`` (the number of candidates placed before)."""
        return visible_candidates(
            self.scene,
            points,
            self.camera,
            count,
            clearance_m=self.clearance_m,
            standoff_m=self.standoff_m,
            seed=(self.seed, salt),
            within=self.reachable,
        )

    def _set_candidates(self, candidates: FloatArray, cache: SightCache | None = None) -> None:
        self.candidates = candidates
        self.candidates.setflags(write=False)
        self._candidate_geoms = shapely.points(self.candidates)
        self.conflicts: ConflictGraph = conflict_graph(self.candidates, self.station_separation_m)
        self.cache = self._new_cache() if cache is None else cache
        self._standoff: tuple[bytes, npt.NDArray[np.bool_]] | None = None

    def extended(self, route: FloatArray, points: FloatArray) -> PlanningState | None:
        """This state with candidates appended where this route update needs them, or
        ``None`` when it needs none (or the sampling is uniform):

        * for the route points no candidate was placed for (farther than ``spacing_m`` from
          every point served): ``per_point`` candidates each, placed where they see them;
        * for the points of this instance that no candidate outside its standoff sees (line of
          sight within reach): the best positions of a fine grid that do
          (:func:`planner.visible_candidates.rescue_candidates`), so the candidates are never
          the reason a point goes unseen.

        ``self`` is left as it is: the caller keeps the new state only once the update that
        needed it is stored, so that a restart, which replays the stored updates in order,
        rebuilds the same candidates with the same ids.

        Parameters
        ----------
        route
            ``(k, 2)`` the validated route (:meth:`route_points`).
        points
            ``(m, 2)`` its discretized points.
        """
        if self.served is None or len(points) == 0:
            return None
        if len(self.served):
            dist, _ = self._served_tree().query(points)
            new = points[dist > self.spacing_m + 1e-6]
        else:
            new = points
        per_point = self.per_point if self.per_point is not None else self.requested / len(points)
        extra = np.zeros((0, 2))
        try:
            if len(new):
                count = max(1, math.ceil(per_point * len(new)))
                extra = self._place(new, count, len(self.candidates))
            rescue = self._rescue(route, points, extra)
        except PlannerInputError as exc:
            raise route_error(exc) from None
        if len(extra) == 0 and len(rescue) == 0:
            return None
        out = copy.copy(self)
        out.served = np.concatenate([self.served, new])
        out._tree = None
        out.per_point = per_point
        added = np.concatenate([extra, rescue])
        # the cached sight lines gain the new columns (a copy: this state keeps its cache)
        out._set_candidates(np.concatenate([self.candidates, added]), self.cache.extended(added))
        logger.info(
            "%d candidates placed for %d new route points, %d for points no candidate saw "
            "(%d in all)",
            len(extra),
            len(new),
            len(rescue),
            out.n,
        )
        return out

    def _rescue(self, route: FloatArray, points: FloatArray, extra: FloatArray) -> FloatArray:
        """Positions for the points no candidate (nor ``extra``) sees from outside this
        route's standoff."""
        seen = np.zeros(len(points), dtype=bool)
        if self.n:
            vis = self.cache.visible(points)
            seen |= vis[:, self.outside_standoff(route)].any(axis=1)
        if len(extra):
            far = np.asarray(shapely.distance(shapely.points(extra), shapely.linestrings(route)))
            vis = line_of_sight(
                self.scene,
                points,
                extra[far >= self.standoff_m],
                self.camera.altitude_m,
                max_distance_m=self.camera.reach_m,
            )
            seen |= vis.any(axis=1)
        if seen.all():
            return np.zeros((0, 2))
        return rescue_candidates(
            self.scene,
            points,
            route,
            self.camera,
            np.flatnonzero(~seen),
            clearance_m=self.clearance_m,
            standoff_m=self.standoff_m,
            within=self.reachable,
        )

    def _served_tree(self) -> cKDTree:
        """The k-d tree of :attr:`served`, built once per set of served points."""
        if self._tree is None:
            self._tree = cKDTree(self.served)
        return self._tree

    def outside_standoff(self, route: FloatArray) -> npt.NDArray[np.bool_]:
        """``(n,)`` the candidates at least ``standoff_m`` from the route polyline (kept for
        the last route: an update asks for it while extending and again while planning)."""
        if self.standoff_m <= 0:
            return np.ones(self.n, dtype=bool)
        key = np.ascontiguousarray(route, dtype=np.float64).tobytes()
        if self._standoff is not None and self._standoff[0] == key:
            return self._standoff[1]
        dist = np.asarray(shapely.distance(self._candidate_geoms, shapely.linestrings(route)))
        out: npt.NDArray[np.bool_] = dist >= self.standoff_m
        out.setflags(write=False)
        self._standoff = (key, out)
        return out

    def _check_density(self, n: int, clearance_m: float, separation_m: float) -> None:
        """Refuse candidate counts whose conflict graph would not fit in memory: uniform
        candidates on a free area ``F`` have about ``n**2 * pi * d**2 / (2 F)`` pairs closer
        than ``d``."""
        area = max(float(self.scene.free_region(clearance_m).area), 1.0)
        pairs = n * n * math.pi * separation_m**2 / (2.0 * area)
        if pairs > MAX_CONFLICT_PAIRS:
            raise FieldError(
                "body.candidates",
                f"{n} candidates on {area:.0f} m^2 of free space would give about "
                f"{pairs:.3g} pairs closer than min_separation_m + station_margin_m = "
                f"{separation_m:g} m (at most "
                f"{MAX_CONFLICT_PAIRS:.0e}); give fewer candidates or a smaller separation",
            )

    def _bounds(
        self, buildings: Sequence[Building], fence: FloatArray | None
    ) -> tuple[float, float, float, float]:
        if fence is not None:
            lo, hi = fence.min(axis=0), fence.max(axis=0)
            return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
        pts = [np.zeros((1, 2))] + [b.vertices for b in buildings]
        every = np.concatenate(pts)
        lo, hi = every.min(axis=0), every.max(axis=0)
        r = self.camera.reach_m
        return (float(lo[0] - r), float(lo[1] - r), float(hi[0] + r), float(hi[1] + r))

    def _new_cache(self) -> SightCache:
        return SightCache(
            self.scene,
            self.candidates,
            self.camera.altitude_m,
            max_distance_m=self.camera.reach_m,
        )

    @property
    def n(self) -> int:
        return int(self.candidates.shape[0])

    def route_points(self, route_enu: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """The validated route (``(k, 2)``) and its discretized points (``(m, 2)``).

        Raises
        ------
        FieldError
            On ``body.geometry.coordinates``: the route enters a building, or discretizes into
            too many points.
        """
        try:
            route = validate_route(route_enu, self.scene)
        except PlannerInputError as exc:
            raise route_error(exc) from None
        seg = np.diff(route, axis=0)
        length = float(np.hypot(seg[:, 0], seg[:, 1]).sum())
        expected = length / self.spacing_m + len(route)
        limit = min(MAX_ROUTE_SAMPLES, MAX_MATRIX_ENTRIES // max(1, self.n))
        if expected > limit:
            raise FieldError(
                ROUTE_FIELD,
                f"the route ({length:.0f} m) discretizes into about {expected:.0f} points at "
                f"{self.spacing_m:g} m spacing; at most {limit} with {self.n} candidates",
            )
        return route, anchored_points(route, self.spacing_m)

    def plan(
        self,
        route_enu: npt.ArrayLike,
        vehicles: Sequence[str],
        starts: npt.ArrayLike,
        robots: int,
        *,
        warm_start: npt.ArrayLike | None = None,
        method: str = "l1+swap",
        time_limit_s: float = 10.0,
        speeds: npt.ArrayLike | None = None,
        takeoff_s: npt.ArrayLike | None = None,
        keep: Mapping[str, int] | None = None,
    ) -> PlanResult:
        """Plan one route update.

        Parameters
        ----------
        route_enu
            ``(k, 2)`` route polyline, ENU metres.
        vehicles
            The available vehicles, in mission order.
        starts
            ``(len(vehicles), 2)`` their current positions, ENU metres.
        robots
            Guards to place, ``0 <= robots <= len(vehicles)``.
        warm_start
            Candidate indices of the previous selection.
        method, time_limit_s
            Passed to :func:`planner.solve.solve`.
        speeds
            ``(len(vehicles), 2)`` each vehicle's cruise speed (m/s) and acceleration (m/s²):
            the assignment then minimises the longest flight *time*, then the total time
            (:func:`planner.kinematics.travel_time_s`); ``None``: the longest path length.
        takeoff_s
            ``(len(vehicles),)`` seconds before each vehicle can fly its leg (its take-off when
            it is on the ground, 0 airborne), added to its flight times (with ``speeds``
            only): a guard goes to a vehicle already in the air unless a grounded one would
            still be there first. Without it, a route update handed guards to spares on the
            ground near their homes and left airborne guards hovering idle (in the 3-hour
            benchmark the likely cause of a guard uncovered 193 s).
        keep
            Vehicle -> the candidate it holds: a re-plan for the guard count (a guard given
            up, a spare back) keeps those of them still available where they are and adds the
            best separated candidates for the rest (:func:`planner.local_search.greedy_fill`),
            unless the fresh selection's least coverage is more than :data:`KEEP_GAIN` higher.
            Without it, dropping a guard moved the others (seen on PX4 SITL: with one guard
            left every position has least coverage 0, and the re-plan flew it 172 m away and
            the next one back).

        Raises
        ------
        FieldError
            The route is unusable (through a building, too long, too few candidates outside
            its standoff, too few separated candidates), on ``body.geometry.coordinates``.
        planner.errors.PlannerError
            Any other planner failure (a backend error, unreachable guards).
        """
        t0 = time.perf_counter()
        start = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
        if len(start) != len(vehicles) or not 0 <= robots <= len(vehicles):
            raise ValueError(f"{len(vehicles)} vehicles, {len(start)} starts, {robots} robots")
        route, points = self.route_points(route_enu)
        m = len(points)
        if robots == 0:
            return PlanResult(
                points=points,
                vehicles=(),
                candidate_indices=np.zeros(0, dtype=np.int64),
                positions=np.zeros((0, 2)),
                headings_rad=np.zeros(0),
                guard_coverage=np.zeros((m, 0)),
                point_coverage=np.zeros(m),
                min_coverage=0.0,
                upper_bound=0.0,
                paths=(),
                flight_m=np.zeros(0),
                allowed=0,
                compute_ms=(time.perf_counter() - t0) * 1000.0,
            )
        if len(self.cache) * self.n > MAX_CACHE_BYTES:
            logger.info("sight cache full (%d points): restarted", len(self.cache))
            self.cache = self._new_cache()
        cov = compute_coverage(self.scene, points, self.candidates, self.camera, cache=self.cache)
        allowed = np.flatnonzero(self.outside_standoff(route))
        if allowed.size < robots:
            raise FieldError(
                ROUTE_FIELD,
                f"only {allowed.size} of {self.n} candidates are {self.standoff_m:g} m or more "
                f"from this route, fewer than the {robots} robots to place",
            )
        warm = None
        if warm_start is not None:
            pos = np.full(self.n, -1, dtype=np.int64)
            pos[allowed] = np.arange(allowed.size)
            w = pos[np.asarray(warm_start, dtype=np.int64)]
            warm = w[w >= 0] if np.any(w >= 0) else None
        try:
            sel = solve(
                cov.matrix[:, allowed],
                robots,
                method=method,
                conflicts=self.conflicts.subgraph(allowed),
                time_limit_s=time_limit_s,
                warm_start=warm,
            )
        except PlannerInputError as exc:  # e.g. fewer separated candidates than robots
            raise route_error(exc) from None
        chosen = allowed[sel.selected].astype(np.int64)
        point_coverage = np.asarray(sel.coverage, dtype=np.float64)
        min_coverage = float(sel.min_coverage)
        # the vehicles keeping their guards: row -> candidate (allowed ones, at most robots)
        column = {int(c): i for i, c in enumerate(allowed)}
        held = [(vehicles.index(v), c) for v, c in (keep or {}).items() if v in vehicles]
        held = [(r, int(c)) for r, c in held if int(c) in column][:robots]
        if held:
            local = greedy_fill(
                cov.matrix[:, allowed], [column[c] for _, c in held],
                self.conflicts.subgraph(allowed), robots,
            )  # fmt: skip
            kept = allowed[local].astype(np.int64)
            kept_cov = cov.matrix[:, kept].sum(axis=1)
            if len(kept) == robots and min_coverage <= (1.0 + KEEP_GAIN) * kept_cov.min() + 1e-9:
                chosen, point_coverage, min_coverage = kept, kept_cov, float(kept_cov.min())
            else:
                held = []
        goals = self.candidates[chosen]
        # Guards choose vehicles (rows = guards), so extra vehicles simply stay out.
        table = self.flight_graph.table(start, goals)
        cost = table.lengths
        if speeds is not None:
            # flight times at each vehicle's own cruise speed and acceleration: in a mixed
            # fleet a 10 m/s ArduCopter takes the long legs, a 5 m/s PX4 the short ones
            sv = np.asarray(speeds, dtype=np.float64).reshape(-1, 2)
            cost = travel_time_s(table.lengths, sv[:, :1], sv[:, 1:]) + delays(
                takeoff_s, len(start)
            )
        if held:  # a kept vehicle flies to its own guard only, and no other vehicle does
            base, cost = cost, np.array(cost, dtype=np.float64)
            for g, (r, _) in enumerate(held):  # greedy_fill puts the kept guards first
                cost[r, :] = np.inf
                cost[:, g] = np.inf
                cost[r, g] = base[r, g]
        pick = bottleneck_assignment(cost.T)  # (S,) vehicle of each guard
        order = np.argsort(pick, kind="stable")  # guards in mission vehicle order
        fly = pick[order]
        guard_cols = chosen[order]
        paths = tuple(table.path(int(v), int(g)) for v, g in zip(fly, order, strict=True))
        return PlanResult(
            points=points,
            vehicles=tuple(vehicles[int(v)] for v in fly),
            candidate_indices=guard_cols,
            positions=self.candidates[guard_cols],
            headings_rad=cov.headings_rad[guard_cols],
            guard_coverage=cov.matrix[:, guard_cols],
            point_coverage=point_coverage,
            min_coverage=min_coverage,
            upper_bound=float(sel.upper_bound),
            paths=paths,
            flight_m=table.lengths[fly, order],
            allowed=int(allowed.size),
            compute_ms=(time.perf_counter() - t0) * 1000.0,
        )
