r"""A whole parade, step by step: coverage, selection and assignment with reuse between steps.

At every step :math:`k` the parade shows a route instance :math:`r(k)` (a polyline). A step

1. **coverage** -- discretizes :math:`r(k)` into route points, looks up their line of sight to
   the candidates in a :class:`~planner.visibility.SightCache` (only points never seen before
   are ray-cast), builds :math:`A(k)` and the candidates' headings
   (:func:`~planner.coverage.compute_coverage`), and drops the candidates closer than the
   standoff to :math:`r(k)`;
2. **solve** -- selects ``S`` guards (:func:`~planner.solve.solve`), warm-started from the
   previous step's guards;
3. **assignment** -- sends the drones from where the previous step left them to the new guards
   over collision-free paths (:mod:`planner.assignment`).

What is reused between steps
----------------------------
* **Candidates** are sampled once (``candidate_policy="fixed"``, the default) and fixed for the
  parade; ``"per_step"`` resamples them at every step (seed ``seed + k``), which throws the
  sight cache away.
* **Standoff.** With fixed candidates the standoff is applied per step: candidates are sampled
  in the free space (clearance only, or with the standoff from every instance when
  ``standoff_policy="whole_parade"``), and at step :math:`k` those within ``standoff_m`` of
  :math:`r(k)` are left out of the selection. So ``n`` counts the candidates sampled, and a step
  chooses among the ones not over the crowd at that moment.
* **Line of sight** is cached per route point for the whole parade. When the full route is known
  (:func:`run_scenario`, or ``route=`` to :class:`ParadeTimeline`) the route is discretized once
  on a global arc-length grid and each instance uses the grid points inside its stretch plus its
  two ends, so consecutive steps share almost all their points (``prewarm=True`` ray-casts the
  whole grid once, at setup). Without a full route each instance is discretized on its own and
  the cache still serves the points that repeat.
* **Solver state**: the conflict graph of the fixed candidates (pairs closer than the minimum
  separation) is built once and restricted to each step's allowed candidates; the previous
  step's guards are the solver's ``warm_start``.
* **Drones** start every step where the previous step sent them; the flight graph (visibility
  graph of the inflated footprints) is built once.

Timings are wall-clock (``time.perf_counter``) and split into coverage / solve / assignment;
the one-off setup (candidates, flight graph, cache prewarm) is reported apart.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from planner.assignment import AssignmentMethod, assign_drones
from planner.camera import Camera, heading_to_yaw_deg
from planner.candidates import sample_candidates
from planner.coverage import compute_coverage
from planner.errors import PlannerInputError
from planner.l1 import L1Options
from planner.paths import FlightGraph
from planner.route import RouteGrid, discretize_route, validate_route
from planner.scenarios import ParadeScenario
from planner.scene import Building, Scene
from planner.separation import conflict_graph
from planner.solve import BACKENDS, METHODS, solve
from planner.visibility import SightCache

__all__ = [
    "ParadeTimeline",
    "StepPlan",
    "StepTimings",
    "TimelineOptions",
    "TimelineResult",
    "run_scenario",
    "run_timeline",
    "scene_from_scenario",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
CandidatePolicy = Literal["fixed", "per_step"]
StandoffPolicy = Literal["per_step", "whole_parade"]

#: An instance vertex farther than this from the full route means "not a stretch of it".
_ON_ROUTE_TOL_M = 1e-6


@dataclass(frozen=True)
class TimelineOptions:
    """Parameters of a parade run.

    Parameters
    ----------
    robots
        ``S``, drones (and guards per step), ``>= 1``.
    candidates
        ``n``, guard candidates sampled, ``>= robots``.
    method, backend
        Passed to :func:`planner.solve.solve`.
    plain_l1
        Run the report's literal :math:`\\alpha = 1` weighting instead of the scale-aware one.
    seed
        Seed of the candidate sampling.
    spacing_m
        Route discretization spacing.
    clearance_m, standoff_m
        Candidates' clearance from the footprints and standoff from the route.
    min_separation_m
        Minimum distance between two chosen guards.
    candidate_policy, standoff_policy
        See the module docstring.
    reuse_sight
        Keep one sight cache for the whole parade (``False`` ray-casts every step from
        scratch; same results, for comparison).
    prewarm
        With a full route and ``reuse_sight``: ray-cast the whole route grid at setup.
    warm_start
        Give the previous step's guards to the solver.
    assignment
        ``"bottleneck"`` (longest flight first, then total) or ``"nearest"`` (the report's
        rule); see :mod:`planner.assignment`.
    time_limit_s
        The solver's time limit (the MILP budget for ``method="milp"``).
    keep_matrices
        Store every step's coverage matrix in the plan (memory: ``8 m n`` bytes per step).
    """

    robots: int = 6
    candidates: int = 512
    method: str = "l1+swap"
    backend: str = "highs"
    plain_l1: bool = False
    seed: int = 0
    spacing_m: float = 10.0
    clearance_m: float = 5.0
    standoff_m: float = 15.0
    min_separation_m: float = 10.0
    candidate_policy: CandidatePolicy = "fixed"
    standoff_policy: StandoffPolicy = "per_step"
    reuse_sight: bool = True
    prewarm: bool = True
    warm_start: bool = True
    assignment: AssignmentMethod = "bottleneck"
    time_limit_s: float = 10.0
    keep_matrices: bool = False

    def __post_init__(self) -> None:
        for name in ("robots", "candidates", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise PlannerInputError(name, f"must be an integer, got {value!r}")
        if self.robots < 1:
            raise PlannerInputError("robots", f"must be >= 1, got {self.robots}")
        if self.candidates < self.robots:
            raise PlannerInputError(
                "candidates", f"must be >= robots ({self.robots}), got {self.candidates}"
            )
        if self.method not in METHODS:
            raise PlannerInputError("method", f"must be one of {METHODS}, got {self.method!r}")
        if self.backend not in BACKENDS:
            raise PlannerInputError("backend", f"must be one of {BACKENDS}, got {self.backend!r}")
        for name in ("spacing_m", "time_limit_s"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise PlannerInputError(name, f"must be finite and > 0, got {value}")
        for name in ("clearance_m", "standoff_m", "min_separation_m"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0):
                raise PlannerInputError(name, f"must be finite and >= 0, got {value}")
        if self.candidate_policy not in ("fixed", "per_step"):
            raise PlannerInputError(
                "candidate_policy", f"must be 'fixed' or 'per_step', got {self.candidate_policy!r}"
            )
        if self.standoff_policy not in ("per_step", "whole_parade"):
            raise PlannerInputError(
                "standoff_policy",
                f"must be 'per_step' or 'whole_parade', got {self.standoff_policy!r}",
            )
        if self.assignment not in ("bottleneck", "nearest"):
            raise PlannerInputError(
                "assignment", f"must be 'bottleneck' or 'nearest', got {self.assignment!r}"
            )


@dataclass(frozen=True)
class StepTimings:
    """Wall-clock seconds of one step, by phase."""

    coverage_s: float
    solve_s: float
    assignment_s: float

    @property
    def total_s(self) -> float:
        """The full step: coverage + solve + assignment."""
        return self.coverage_s + self.solve_s + self.assignment_s


@dataclass(frozen=True, eq=False)
class StepPlan:
    """The plan of one step.

    Attributes
    ----------
    step
        ``k``, from 0.
    points
        ``(m, 2)`` route points of the instance.
    guard_indices
        ``(S,)`` candidate index of each drone's guard: drone ``i`` flies to
        ``candidates[guard_indices[i]]`` (drone order is stable across steps).
    positions
        ``(S, 2)`` each drone's guard position.
    headings_rad
        ``(S,)`` each drone's camera heading, ENU radians (counter-clockwise from east).
    yaw_deg
        ``(S,)`` the same as a MAVLink yaw (clockwise from north, ``[0, 360)``).
    starts
        ``(S, 2)`` where each drone was when the step began.
    paths
        Each drone's collision-free flight path ``(w_i, 2)``, from ``starts[i]`` to
        ``positions[i]``.
    flight_m
        ``(S,)`` path lengths in metres.
    min_coverage
        :math:`\\min_p (A x)_p` of the chosen guards.
    upper_bound
        The LP relaxation's value: no choice of guards does better.
    iterations
        Weighted l1 solves made (the LP included).
    point_coverage
        ``(m,)`` coverage of every route point by the chosen guards.
    allowed_indices
        Candidates not within the standoff of this instance (the columns the solver saw).
    new_points
        Route points that had to be ray-cast this step (not in the sight cache).
    timings
        Seconds by phase.
    matrix
        ``(m, n)`` coverage matrix over all candidates when ``keep_matrices``, else ``None``.
    """

    step: int
    points: FloatArray
    guard_indices: IntArray
    positions: FloatArray
    headings_rad: FloatArray
    yaw_deg: FloatArray
    starts: FloatArray
    paths: tuple[FloatArray, ...]
    flight_m: FloatArray
    min_coverage: float
    upper_bound: float
    iterations: int
    point_coverage: FloatArray
    allowed_indices: IntArray
    new_points: int
    timings: StepTimings
    matrix: FloatArray | None = None

    @property
    def allowed(self) -> int:
        """Number of candidates the solver could choose from."""
        return int(self.allowed_indices.size)


@dataclass(frozen=True, eq=False)
class TimelineResult:
    """A whole parade's plans.

    Attributes
    ----------
    options
        The run's parameters.
    camera
        The camera model used.
    candidates
        ``(n, 2)`` the fixed candidates (the last step's with ``candidate_policy="per_step"``).
    steps
        One :class:`StepPlan` per route instance.
    setup_s
        One-off seconds: candidates, flight graph, sight-cache prewarm.
    """

    options: TimelineOptions
    camera: Camera
    candidates: FloatArray
    steps: tuple[StepPlan, ...]
    setup_s: float

    @property
    def min_coverage(self) -> FloatArray:
        """``(K,)`` min coverage per step."""
        return np.array([s.min_coverage for s in self.steps])

    @property
    def upper_bound(self) -> FloatArray:
        """``(K,)`` LP bound per step."""
        return np.array([s.upper_bound for s in self.steps])

    @property
    def step_seconds(self) -> FloatArray:
        """``(K,)`` full-step seconds (coverage + solve + assignment)."""
        return np.array([s.timings.total_s for s in self.steps])


def scene_from_scenario(scenario: ParadeScenario) -> Scene:
    """The planner's :class:`~planner.scene.Scene` of a scenario's plain data."""
    return Scene(
        buildings=tuple(Building(b.footprint, b.height_m, b.holes) for b in scenario.buildings),
        bounds=scenario.bounds,
        geofence=scenario.geofence,
    )


def _polyline_distance(points: FloatArray, line: FloatArray) -> FloatArray:
    """``(n,)`` distance of each point to a polyline ``(p, 2)``."""
    a, b = line[:-1], line[1:]
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    rel = points[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("nij,ij->ni", rel, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    foot = a[None, :, :] + t[:, :, None] * d[None, :, :]
    out: FloatArray = np.sqrt(((points[:, None, :] - foot) ** 2).sum(axis=2)).min(axis=1)
    return out


def _stretch_of(grid: RouteGrid, instance: FloatArray) -> tuple[float, float] | None:
    """Arc lengths ``(tail, head)`` of ``instance`` on ``grid``'s route, or ``None`` when the
    instance is not a stretch of it (a vertex off the route, out of order, or a shortcut)."""
    route = grid.vertices
    a, d = route[:-1], np.diff(route, axis=0)
    seg_len = np.hypot(d[:, 0], d[:, 1])
    cum = np.concatenate(([0.0], np.cumsum(seg_len)))
    rel = instance[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("nij,ij->ni", rel, d) / np.where(seg_len > 0, seg_len**2, 1.0), 0, 1)
    foot = a[None, :, :] + t[:, :, None] * d[None, :, :]
    dist = np.hypot(*(instance[:, None, :] - foot).transpose(2, 0, 1))
    seg = np.argmin(dist, axis=1)
    rows = np.arange(len(instance))
    if np.max(dist[rows, seg]) > _ON_ROUTE_TOL_M:
        return None
    arc = cum[seg] + t[rows, seg] * seg_len[seg]
    length = float(np.hypot(*np.diff(instance, axis=0).T).sum())
    if np.any(np.diff(arc) < -_ON_ROUTE_TOL_M) or abs(length - (arc[-1] - arc[0])) > 1e-6 * max(
        1.0, length
    ):
        return None
    return float(arc[0]), float(arc[-1])


class ParadeTimeline:
    """Plans one step after another, keeping what can be reused (see the module docstring).

    Parameters
    ----------
    scene
        The city.
    options
        Run parameters (``None``: the defaults).
    camera
        The camera model (``None``: ``Camera()``).
    route
        The whole parade route ``(R, 2)`` when known: instances that are stretches of it use
        its global point grid (and ``prewarm`` ray-casts it at setup).
    instances
        Every route instance when known in advance; needed for
        ``standoff_policy="whole_parade"``.
    initial_positions
        ``(S, 2)`` where the drones are before the first step; ``None`` puts each drone at its
        first guard (zero-length first flights).
    """

    def __init__(
        self,
        scene: Scene,
        options: TimelineOptions | None = None,
        *,
        camera: Camera | None = None,
        route: npt.ArrayLike | None = None,
        instances: Sequence[npt.ArrayLike] | None = None,
        initial_positions: npt.ArrayLike | None = None,
    ) -> None:
        t0 = time.perf_counter()
        self.scene = scene
        self.options = opts = options if options is not None else TimelineOptions()
        self.camera = camera if camera is not None else Camera()
        self._grid = RouteGrid(route, opts.spacing_m, scene=scene) if route is not None else None
        standoff_from: list[npt.ArrayLike] | None = None
        if opts.standoff_policy == "whole_parade":
            if instances is None:
                raise PlannerInputError(
                    "instances", "standoff_policy='whole_parade' needs every instance up front"
                )
            standoff_from = list(instances)
        self._standoff_from = standoff_from
        self.candidates = self._sample(opts.seed)
        self._cache: SightCache | None = None
        if opts.reuse_sight:
            self._cache = self._new_cache()
            if opts.prewarm and self._grid is not None:
                self._cache.visible(self._grid.points)
        self._conflicts = conflict_graph(self.candidates, opts.min_separation_m)
        self.flight_graph = FlightGraph(scene, opts.clearance_m)
        if initial_positions is None:
            self._positions: FloatArray | None = None
        else:
            pos = np.asarray(initial_positions, dtype=np.float64)
            if pos.shape != (opts.robots, 2) or not np.all(np.isfinite(pos)):
                raise PlannerInputError(
                    "initial_positions", f"must be finite with shape ({opts.robots}, 2)"
                )
            self._positions = pos.copy()
        self._previous: IntArray | None = None
        self._step = 0
        self.setup_s = time.perf_counter() - t0

    def _new_cache(self) -> SightCache:
        """A sight cache for the current candidates, ray-casting only within the camera's
        reach (farther points get no coverage anyway)."""
        return SightCache(
            self.scene,
            self.candidates,
            self.camera.altitude_m,
            max_distance_m=self.camera.reach_m,
        )

    def _sample(self, seed: int) -> FloatArray:
        opts = self.options
        return sample_candidates(
            self.scene,
            opts.candidates,
            self._standoff_from,
            clearance_m=opts.clearance_m,
            standoff_m=opts.standoff_m if self._standoff_from is not None else 0.0,
            seed=seed,
        )

    @property
    def positions(self) -> FloatArray | None:
        """``(S, 2)`` where the drones are now (``None`` before the first step)."""
        return None if self._positions is None else self._positions.copy()

    def route_points(self, instance: npt.ArrayLike) -> FloatArray:
        """The route points of ``instance``: on the global grid when it is a stretch of the
        full route, else its own discretization (see the module docstring)."""
        return self._points_of(validate_route(instance, self.scene, name="instance"))

    def _points_of(self, inst: FloatArray) -> FloatArray:
        if self._grid is not None:
            ends = _stretch_of(self._grid, inst)
            if ends is not None:
                return self._grid.stretch(*ends)
        return discretize_route(inst, self.options.spacing_m)

    def plan_step(self, instance: npt.ArrayLike) -> StepPlan:
        """Plan the next step for the route instance ``instance`` (``(p, 2)`` polyline)."""
        opts = self.options
        k = self._step
        # 1. coverage
        t0 = time.perf_counter()
        if opts.candidate_policy == "per_step" and k > 0:
            self.candidates = self._sample(opts.seed + k)
            self._conflicts = conflict_graph(self.candidates, opts.min_separation_m)
            self._previous = None
            if self._cache is not None:
                self._cache = self._new_cache()
        inst = validate_route(instance, self.scene, name="instance")
        points = self._points_of(inst)
        misses = 0 if self._cache is None else self._cache.misses
        cov = compute_coverage(self.scene, points, self.candidates, self.camera, cache=self._cache)
        new_points = len(points) if self._cache is None else self._cache.misses - misses
        if opts.standoff_m > 0 and self._standoff_from is None:
            allowed = np.flatnonzero(_polyline_distance(self.candidates, inst) >= opts.standoff_m)
        else:
            allowed = np.arange(len(self.candidates))
        if allowed.size < opts.robots:
            raise PlannerInputError(
                "candidates",
                f"step {k}: only {allowed.size} candidates outside the standoff, "
                f"fewer than robots = {opts.robots}",
            )
        A = cov.matrix[:, allowed]
        t1 = time.perf_counter()

        # 2. solve
        warm = None
        if opts.warm_start and self._previous is not None:
            pos = np.full(len(self.candidates), -1, dtype=np.int64)
            pos[allowed] = np.arange(allowed.size)
            w = pos[self._previous]
            warm = w[w >= 0]
        sel = solve(
            A,
            opts.robots,
            method=opts.method,
            conflicts=self._conflicts.subgraph(allowed),
            backend=opts.backend,
            time_limit_s=opts.time_limit_s,
            l1_options=(
                L1Options(scale_alpha=False, time_limit_s=opts.time_limit_s)
                if opts.plain_l1
                else None
            ),
            warm_start=warm,
        )
        chosen = allowed[sel.selected].astype(np.int64)
        t2 = time.perf_counter()

        # 3. assignment
        goals = self.candidates[chosen]
        starts = goals.copy() if self._positions is None else self._positions
        order, paths, lengths = _assign(self.flight_graph, starts, goals, opts.assignment)
        guard_indices = chosen[order]
        t3 = time.perf_counter()

        positions = self.candidates[guard_indices]
        headings = cov.headings_rad[guard_indices]
        plan = StepPlan(
            step=k,
            points=points,
            guard_indices=guard_indices,
            positions=positions,
            headings_rad=headings,
            yaw_deg=heading_to_yaw_deg(headings),
            starts=np.array(starts, copy=True),
            paths=paths,
            flight_m=lengths,
            min_coverage=float(sel.min_coverage),
            upper_bound=float(sel.upper_bound),
            iterations=int(sel.iterations),
            point_coverage=np.asarray(sel.coverage, dtype=np.float64),
            allowed_indices=allowed.astype(np.int64),
            new_points=int(new_points),
            timings=StepTimings(t1 - t0, t2 - t1, t3 - t2),
            matrix=cov.matrix if opts.keep_matrices else None,
        )
        self._positions = positions.copy()
        self._previous = guard_indices
        self._step += 1
        return plan


def _assign(
    graph: FlightGraph, starts: FloatArray, goals: FloatArray, rule: AssignmentMethod
) -> tuple[IntArray, tuple[FloatArray, ...], FloatArray]:
    """Which goal each drone takes (``order[i]`` for drone ``i``), its path and length."""
    out = assign_drones(starts, goals, graph=graph, method=rule)
    return out.targets.astype(np.int64), out.paths, out.lengths_m


def run_timeline(
    scene: Scene,
    instances: Sequence[npt.ArrayLike],
    options: TimelineOptions | None = None,
    *,
    camera: Camera | None = None,
    route: npt.ArrayLike | None = None,
    initial_positions: npt.ArrayLike | None = None,
    on_step: Callable[[StepPlan], None] | None = None,
) -> TimelineResult:
    """Plan every instance of a parade in order.

    Parameters
    ----------
    scene
        The city.
    instances
        ``K`` route instances, each a ``(p_k, 2)`` polyline.
    options, camera, route, initial_positions
        See :class:`ParadeTimeline`.
    on_step
        Called with each step's plan as soon as it is made (a progress bar, a log).

    Returns
    -------
    TimelineResult
    """
    if len(instances) == 0:
        raise PlannerInputError("instances", "a parade needs at least one route instance")
    timeline = ParadeTimeline(
        scene,
        options,
        camera=camera,
        route=route,
        instances=instances,
        initial_positions=initial_positions,
    )
    steps: list[StepPlan] = []
    for inst in instances:
        plan = timeline.plan_step(inst)
        steps.append(plan)
        if on_step is not None:
            on_step(plan)
    return TimelineResult(
        options=timeline.options,
        camera=timeline.camera,
        candidates=timeline.candidates,
        steps=tuple(steps),
        setup_s=timeline.setup_s,
    )


def run_scenario(
    scenario: ParadeScenario,
    options: TimelineOptions | None = None,
    *,
    camera: Camera | None = None,
    steps: Sequence[int] | None = None,
    on_step: Callable[[StepPlan], None] | None = None,
) -> TimelineResult:
    """Play a scenario's parade (all its instances, or the ``steps`` listed, in order).

    The scenario's full route is given to the timeline, so the instances share one point grid
    and one sight cache.
    """
    chosen = range(scenario.steps) if steps is None else steps
    return run_timeline(
        scene_from_scenario(scenario),
        [scenario.instances[k] for k in chosen],
        options,
        camera=camera,
        route=scenario.route,
        on_step=on_step,
    )
