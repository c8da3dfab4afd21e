"""An anticipatory plan: the horizon's instances, each guard counted from its drone's arrival.

:meth:`service.planning.PlanningState.plan` chooses the max-min selection of one route and
assigns the drones to it by flight time. For a horizon (:class:`service.anticipation.Target`
with its instances) that selection is one seed of :func:`planner.relocation.relocate`, which
chooses which drones move, and where, so the parade is covered while they fly: the drones'
flight times to every candidate (the flight graph's paths at each drone's speed and
acceleration, on the parade's clock, plus :data:`MOVE_OVERHEAD_S` per move), the instances as
row subsets of the horizon's coverage matrix.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
import shapely
from scipy.optimize import linear_sum_assignment

from planner.coverage import compute_coverage
from planner.kinematics import travel_time_s
from planner.paths import PathTable
from planner.relocation import Relocation, RelocationOptions, relocate
from planner.scenarios import polyline_length, route_stretch
from planner.separation import ConflictGraph
from service.anticipation import FALLBACK_SPEED_M_S
from service.planning import PlanningState, PlanResult, delays

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Parade seconds a move costs beyond its flight at cruise: the yaw turn and the commands'
#: round trips, and, for a move the dispatcher cannot fly level, the climb to a transit layer
#: and the descent (10 m each way: ~10 s at ArduCopter's 2.5 / 1.5 m/s); most of a parade's
#: moves are level hops.
MOVE_OVERHEAD_S = 3.0
#: Parade seconds a guard is kept clear of the parade beyond the next re-plan: a drone already
#: on a spot the parade will walk past later in the horizon (or there by then) may stay there
#: while the stretch the parade occupies until the next re-plan plus this margin is outside the
#: standoff (:func:`held_in_clear`); a re-plan then moves it, and 15 m of standoff take a PX4
#: 3 s to leave at 5 m/s.
HELD_CLEAR_MARGIN_S = 10.0
#: A drone this close to a candidate is on it (a hover's wander).
ON_STATION_M = 1.5
#: Per route point, the candidates that see it best enter the relocation's search (the
#: search's cost grows with its columns; a point's 8 best keep every point's options).
POOL_PER_POINT = 8
#: The relocation scores at most this many of a horizon's instances (its cost grows with
#: them; a long horizon's instances 5 s apart differ by a few points each). A horizon of up
#: to 55 s has no more; on 31 offline plans of the report's city with an 80 s horizon (17
#: instances, 12 vehicles) searching 12 of them took a third less time for the same mean
#: score on all 17 (7.530 against 7.527; 28 choices the same, the worst 0.9996 of the
#: search over all); 8 lost up to 6 %.
MAX_INSTANCES = 12


def instance_masks(
    route: FloatArray, points: FloatArray, spans_m: Sequence[tuple[float, float]], spacing_m: float
) -> npt.NDArray[np.bool_]:
    """``(K, m)``: which of ``points`` (on the horizon's polyline ``route``) lie in each
    instance, an instance being the stretch ``spans_m[k]`` (metres along ``route`` from its
    start); half a spacing of slack, so an instance's end point is in it."""
    line = shapely.LineString(route)
    along = np.asarray(shapely.line_locate_point(line, shapely.points(points)), dtype=np.float64)
    slack = 0.5 * spacing_m
    masks = np.array(
        [(along >= a - slack) & (along <= b + slack) for a, b in spans_m], dtype=bool
    ).reshape(len(spans_m), len(points))
    return masks


def held_in_clear(
    state: PlanningState,
    route: FloatArray,
    offsets_s: Sequence[float] | FloatArray,
    spans_m: Sequence[tuple[float, float]],
    current: IntArray,
    clear_s: float | None,
) -> npt.NDArray[np.bool_]:
    """``(n,)`` the drones' current candidates (``current`` ``(V,)``, -1 none) that are
    outside the standoff of the stretch the parade occupies over the horizon's first
    ``clear_s`` parade seconds: the instances up to the first at or after ``clear_s``, whose
    stretch ``spans_m`` (metres along ``route`` from its start) ends at the latest head.
    Such a spot may be kept by its drone though the parade will pass it later in the horizon
    (the whole horizon's standoff would send the drone away a lead and a hold early: in
    Munich's narrow streets, from the spots that see the parade's corners). None, or a
    ``clear_s`` past the horizon's last instance: none (the whole horizon's standoff holds)."""
    out = np.zeros(state.n, dtype=bool)
    offsets = np.asarray(offsets_s, dtype=np.float64)
    held = current[current >= 0]
    if clear_s is None or held.size == 0 or not len(offsets) or clear_s >= offsets[-1]:
        return out
    k = int(np.searchsorted(offsets, clear_s - 1e-9))  # < len: clear_s < offsets[-1]
    head = max(float(end) for _, end in spans_m[: k + 1])
    near = route_stretch(route, 0.0, min(head, polyline_length(route)))
    out[held] = state.outside_standoff(near)[held]
    return out


def search_pool(
    coverage: FloatArray, allowed: npt.NDArray[np.bool_], current: IntArray, fresh: IntArray
) -> IntArray:
    """The candidates the relocation may choose among, sorted: for every point the
    :data:`POOL_PER_POINT` allowed candidates that see it best, the fresh selection, and the
    drones' current candidates (a column for their transit, even when no longer allowed)."""
    seen = np.where(allowed[None, :], coverage, 0.0)
    per = min(POOL_PER_POINT, coverage.shape[1])
    top = np.argpartition(-seen, per - 1, axis=1)[:, :per]
    top = top[np.take_along_axis(seen, top, axis=1) > 0]
    return np.unique(np.concatenate([top.ravel(), fresh, current[current >= 0]])).astype(np.int64)


def search_instances(offsets_s: FloatArray, limit: int) -> IntArray:
    """Which of a horizon's instances (at ``offsets_s``, ascending) the relocation scores:
    all of them up to ``limit``, else ``limit`` spread evenly over the horizon, the first
    (the parade now) and the last (the settled formation's) always among them."""
    k = len(offsets_s)
    if k <= limit:
        return np.arange(k, dtype=np.int64)
    # the instances nearest to evenly spaced times (their offsets are themselves even)
    want = np.linspace(float(offsets_s[0]), float(offsets_s[-1]), limit)
    picked = np.unique(np.abs(offsets_s[None, :] - want[:, None]).argmin(axis=1))
    return picked.astype(np.int64)


@dataclass(frozen=True, eq=False)
class Horizon:
    """What :func:`planner.relocation.relocate` is given for a plan ahead: the search pool's
    columns of the horizon's coverage and flight times, and the seeds."""

    pool: IntArray  # (P,) candidates of the search
    matrix: FloatArray  # (m, n) the horizon's coverage by every candidate
    headings_rad: FloatArray  # (n,) the candidates' camera headings for it
    coverage: FloatArray  # (m, P) the pool's columns
    masks: npt.NDArray[np.bool_]  # (K, m) the instances searched
    offsets_s: FloatArray  # (K,)
    arrival_s: FloatArray  # (V, P) parade seconds, with MOVE_OVERHEAD_S a move
    current: IntArray  # (V,) pool column each vehicle holds or flies to, -1 none
    allowed: npt.NDArray[np.bool_]  # (P,)
    conflicts: ConflictGraph  # over the pool
    seeds: tuple[tuple[tuple[int, int], ...], ...]  # (vehicle, pool column) each
    table: PathTable

    def relocate(self, robots: int, options: RelocationOptions | None) -> Relocation:
        return relocate(
            self.coverage,
            self.masks,
            self.offsets_s,
            self.arrival_s,
            robots,
            self.conflicts,
            self.current,
            allowed=self.allowed,
            seeds=self.seeds,
            options=options,
        )


def horizon(
    state: PlanningState,
    route_enu: FloatArray,
    offsets_s: Sequence[float] | FloatArray,
    spans_m: Sequence[tuple[float, float]],
    vehicles: Sequence[str],
    starts: FloatArray,
    fresh: PlanResult,
    *,
    current: dict[str, int],
    speeds: FloatArray | None,
    rate: float,
    max_instances: int | None = None,
    takeoff_s: FloatArray | None = None,
    held_clear_s: float | None = None,
) -> Horizon | None:
    """The relocation's inputs for the horizon (:func:`plan_ahead`, whose arguments these
    are; ``fresh`` the horizon's fresh plan, a seed), or None when no point of the horizon is
    in any instance. ``max_instances`` (default :data:`MAX_INSTANCES`): the instances
    searched, at most (:func:`search_instances`). A spot :func:`held_in_clear` keeps
    (``held_clear_s``) is allowed for the drone that holds it only."""
    route, points = state.route_points(route_enu)
    cov = compute_coverage(state.scene, points, state.candidates, state.camera, cache=state.cache)
    masks = instance_masks(route, points, spans_m, state.spacing_m)
    keep = masks.any(axis=1)
    if not keep.any():
        return None
    masks = masks[keep]
    offsets = np.asarray(offsets_s, dtype=np.float64)[keep]
    chosen = search_instances(offsets, MAX_INSTANCES if max_instances is None else max_instances)
    masks, offsets = masks[chosen], offsets[chosen]
    index = {v: i for i, v in enumerate(vehicles)}
    cur = np.full(len(vehicles), -1, dtype=np.int64)
    for v, j in current.items():
        if v in index and 0 <= j < state.n:
            cur[index[v]] = j
    allowed = state.outside_standoff(route)
    kept = held_in_clear(state, route, offsets_s, spans_m, cur, held_clear_s) & ~allowed
    allowed = allowed | kept  # a new array: a kept spot reached too late is taken back below
    pool = search_pool(cov.matrix, allowed, cur, fresh.candidate_indices)
    table = state.flight_graph.table(starts, state.candidates[pool])
    sv = (
        np.full((len(vehicles), 2), [FALLBACK_SPEED_M_S, np.inf])
        if speeds is None
        else np.asarray(speeds, dtype=np.float64).reshape(-1, 2)
    )
    wait = delays(takeoff_s if speeds is not None else None, len(vehicles))  # (V, 1)
    flight = (travel_time_s(table.lengths, sv[:, :1], sv[:, 1:]) + wait) * rate
    moves = (table.lengths > ON_STATION_M) | (wait > 0)  # a take-off is a move
    arrival = np.where(moves, flight + MOVE_OVERHEAD_S, 0.0)  # (V, P)
    at = {int(j): i for i, j in enumerate(pool)}
    for holder, spot in enumerate(cur.tolist()):
        if spot < 0 or not kept[spot]:
            continue
        # no other drone is sent to a spot the parade will pass, nor its own drone when it
        # would get there (a flight, a take-off) after the clear time
        others = np.arange(len(vehicles)) != holder
        arrival[others, at[spot]] = np.inf
        if held_clear_s is None or arrival[holder, at[spot]] > held_clear_s:
            arrival[holder, at[spot]] = np.inf
            allowed[spot] = False
    local_cur = np.array([at[int(j)] if j >= 0 else -1 for j in cur], dtype=np.int64)
    fresh_cols = np.array([at[int(j)] for j in fresh.candidate_indices], dtype=np.int64)
    # the fresh selection flown with the least total flight time (the fresh plan minimises
    # the longest flight, which swaps drones across the formation); the fresh plan's own
    # assignment is no seed: on 116 offline plans (report 12 min, Munich 12 min, 12
    # vehicles) it never led to a better choice than this one and cost a fifth of the search
    times = arrival[:, fresh_cols]
    rows, cols = linear_sum_assignment(np.where(np.isfinite(times), times, 1e9))
    nearest = tuple((int(r), int(fresh_cols[c])) for r, c in zip(rows, cols, strict=True))
    return Horizon(
        pool=pool,
        matrix=cov.matrix,
        headings_rad=cov.headings_rad,
        coverage=cov.matrix[:, pool],
        masks=masks,
        offsets_s=offsets,
        arrival_s=arrival,
        current=local_cur,
        allowed=allowed[pool],
        conflicts=state.conflicts.subgraph(pool),
        seeds=(nearest,),
        table=table,
    )


def plan_ahead(
    state: PlanningState,
    route_enu: FloatArray,
    offsets_s: Sequence[float] | FloatArray,
    spans_m: Sequence[tuple[float, float]],
    vehicles: Sequence[str],
    starts: FloatArray,
    robots: int,
    *,
    current: dict[str, int],
    speeds: FloatArray | None,
    rate: float,
    warm_start: npt.ArrayLike | None,
    method: str,
    time_limit_s: float,
    options: RelocationOptions | None = None,
    takeoff_s: FloatArray | None = None,
    held_clear_s: float | None = None,
) -> PlanResult:
    """Plan the horizon ``route_enu`` whose instances are ``spans_m`` at ``offsets_s`` parade
    seconds from now (module docstring). ``current``: the candidate each vehicle holds or
    flies to; ``rate``: parade seconds per wall second (the drones' speeds are wall speeds);
    ``takeoff_s``: as :meth:`PlanningState.plan`'s; ``held_clear_s``: how long a drone's
    current spot must stay clear of the parade for it to keep the spot
    (:func:`held_in_clear`; None: the whole horizon). Raises as
    :meth:`PlanningState.plan`."""
    fresh = state.plan(
        route_enu,
        vehicles,
        starts,
        robots,
        warm_start=warm_start,
        method=method,
        time_limit_s=time_limit_s,
        speeds=speeds,
        takeoff_s=takeoff_s,
    )
    if robots == 0:
        return fresh
    t = time.perf_counter()
    ahead = horizon(
        state,
        route_enu,
        offsets_s,
        spans_m,
        vehicles,
        starts,
        fresh,
        current=current,
        speeds=speeds,
        rate=rate,
        takeoff_s=takeoff_s,
        held_clear_s=held_clear_s,
    )
    if ahead is None:  # no point of the horizon in any instance: nothing to time
        return fresh
    chosen = ahead.relocate(robots, options)
    pool, table = ahead.pool, ahead.table
    picked = pool[chosen.candidates]
    paths = tuple(
        table.path(int(v), int(c)) for v, c in zip(chosen.vehicles, chosen.candidates, strict=True)
    )
    guard_coverage = ahead.matrix[:, picked]
    point_coverage = guard_coverage.sum(axis=1)
    return replace(
        fresh,
        vehicles=tuple(vehicles[int(v)] for v in chosen.vehicles),
        candidate_indices=picked,
        positions=state.candidates[picked],
        headings_rad=ahead.headings_rad[picked],
        guard_coverage=guard_coverage,
        point_coverage=point_coverage,
        min_coverage=float(point_coverage.min()),
        paths=paths,
        flight_m=table.lengths[chosen.vehicles, chosen.candidates],
        arrival_s=chosen.arrival_s,
        compute_ms=fresh.compute_ms + (time.perf_counter() - t) * 1e3,
    )
