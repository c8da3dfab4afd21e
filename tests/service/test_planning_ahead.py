"""service.planning_ahead: the horizon's instances, the search pool, and a plan ahead on the
report's city that keeps every rule of a plan and moves fewer drones than a fresh one."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import shapely

from planner.scenarios import polyline_length, report_city, route_stretch
from service.mission_runtime import held_clear_s
from service.planning import PlanningState
from service.planning_ahead import (
    HELD_CLEAR_MARGIN_S,
    MOVE_OVERHEAD_S,
    POOL_PER_POINT,
    held_in_clear,
    horizon,
    instance_masks,
    plan_ahead,
    search_instances,
    search_pool,
)
from service.scenario_geojson import scenario_mission_body
from service.schemas import MissionCreate

SPEEDS = np.array([[5.0, 3.0], [10.0, 2.5]] * 3)


def _state() -> PlanningState:
    body: dict[str, Any] = scenario_mission_body(
        report_city(), vehicles=[f"d{i}" for i in range(6)], robots=6, candidates=512
    )
    spec = MissionCreate.model_validate(body)
    assert spec.candidates is not None
    return PlanningState(spec, spec.candidates)


def test_instance_masks_are_the_stretches_along_the_route() -> None:
    """Points every 10 m along an L-shaped route: each instance holds exactly the points of its
    stretch (half a spacing of slack at both ends)."""
    route = np.array([[0.0, 0.0], [60.0, 0.0], [60.0, 40.0]])
    along = np.arange(0.0, 101.0, 10.0)
    points = np.array([[a, 0.0] if a <= 60 else [60.0, a - 60.0] for a in along], dtype=np.float64)
    masks = instance_masks(route, points, [(0.0, 50.0), (24.0, 76.0), (60.0, 100.0)], 10.0)
    assert masks.shape == (3, len(points))
    assert along[masks[0]].tolist() == [0, 10, 20, 30, 40, 50]
    assert along[masks[1]].tolist() == [20, 30, 40, 50, 60, 70, 80]  # 19 .. 81 with slack
    assert along[masks[2]].tolist() == [60, 70, 80, 90, 100]


def test_the_pool_holds_each_points_best_the_fresh_and_the_current() -> None:
    """Each point's best allowed candidates are in; a disallowed candidate only as a current
    target or a fresh pick; a candidate that sees nothing only as one of those."""
    rng = np.random.default_rng(3)
    coverage = rng.random((5, 40)) * (rng.random((5, 40)) < 0.5)
    coverage[:, 39] = 0.0  # sees nothing
    allowed = np.ones(40, dtype=bool)
    allowed[:4] = False
    pool = search_pool(coverage, allowed, np.array([2, -1, 39]), np.array([1, 7]))
    assert np.all(np.diff(pool) > 0)
    assert {1, 2, 7, 39} <= set(pool.tolist())
    assert 0 not in pool and 3 not in pool
    for row in coverage:
        seen = np.where(allowed, row, 0.0)
        best = np.argsort(-seen)[:POOL_PER_POINT]
        assert set(best[seen[best] > 0].tolist()) <= set(pool.tolist())


def test_a_plan_ahead_keeps_the_rules_and_moves_fewer_drones_than_a_fresh_one() -> None:
    """On the report's city, the drones on the guards of the parade 30 s ago: the plan for the
    next 60 s keeps the separation, the standoff and distinct drones, says each guard's
    arrival (0 for a drone that stays), and moves fewer drones than the fresh max-min plan of
    the same horizon."""
    state = _state()
    route = np.asarray(report_city().route)
    total = polyline_length(route)
    head0, length, speed = 400.0, 300.0, 1.3
    before = route_stretch(route, head0 - length, head0)
    vehicles = [f"d{i}" for i in range(6)]
    homes = np.array([[0.0, 0.0]] * 6) + np.arange(6)[:, None] * 3.0
    first = state.plan(before, vehicles, homes, 6, speeds=SPEEDS)
    starts = np.zeros((6, 2))
    current: dict[str, int] = {}
    for v, pos, cand in zip(first.vehicles, first.positions, first.candidate_indices, strict=True):
        starts[vehicles.index(v)] = pos
        current[v] = int(cand)
    head = min(head0 + 30 * speed, total)
    offsets = np.arange(0.0, 61.0, 5.0)
    horizon = route_stretch(route, head - length, min(head + 60 * speed, total))
    spans = [(speed * o, length + speed * o) for o in offsets]
    ahead = plan_ahead(
        state,
        horizon,
        offsets,
        spans,
        vehicles,
        starts,
        6,
        current=current,
        speeds=SPEEDS,
        rate=1.0,
        warm_start=first.candidate_indices,
        method="l1+swap",
        time_limit_s=10.0,
    )
    fresh = state.plan(horizon, vehicles, starts, 6, speeds=SPEEDS)
    assert len(set(ahead.vehicles)) == 6
    assert state.conflicts.is_separated(ahead.candidate_indices)
    r, _ = state.route_points(horizon)
    assert state.outside_standoff(r)[ahead.candidate_indices].all()
    assert np.allclose(ahead.positions, state.candidates[ahead.candidate_indices])
    assert np.allclose(ahead.point_coverage, ahead.guard_coverage.sum(axis=1))
    assert ahead.min_coverage == pytest.approx(ahead.point_coverage.min())
    assert ahead.arrival_s is not None and len(ahead.arrival_s) == 6
    moved_ahead = 0
    for v, cand, arrival in zip(
        ahead.vehicles, ahead.candidate_indices, ahead.arrival_s, strict=True
    ):
        if current[v] == int(cand):
            assert arrival == 0.0
        else:
            moved_ahead += 1
            assert arrival > 0.0
    moved_fresh = sum(
        current[v] != int(c) for v, c in zip(fresh.vehicles, fresh.candidate_indices, strict=True)
    )
    assert moved_ahead < moved_fresh
    for path, v, goal in zip(ahead.paths, ahead.vehicles, ahead.positions, strict=True):
        assert np.allclose(path[0], starts[vehicles.index(v)])
        assert np.allclose(path[-1], goal)


def test_a_grounded_vehicle_arrives_after_its_take_off() -> None:
    """The horizon's arrival times: a vehicle on the ground (a 40 s take-off, at a rate of 2
    parade seconds per second) arrives 80 parade s later than from the air, at every
    candidate, even the one right above it; the others' times do not change."""
    state = _state()
    route = route_stretch(np.asarray(report_city().route), 100.0, 400.0)
    vehicles = [f"d{i}" for i in range(6)]
    fresh = state.plan(route, vehicles, np.zeros((6, 2)), 6, speeds=SPEEDS)
    starts = fresh.positions[np.argsort([vehicles.index(v) for v in fresh.vehicles])]
    current = {v: int(c) for v, c in zip(fresh.vehicles, fresh.candidate_indices, strict=True)}
    offsets = np.arange(0.0, 31.0, 5.0)
    spans = [(1.3 * o, 300.0 + 1.3 * o) for o in offsets]
    kw: dict[str, Any] = {"current": current, "speeds": SPEEDS, "rate": 2.0}
    air = horizon(state, route, offsets, spans, vehicles, starts, fresh, **kw)
    takeoff = np.array([40.0, 0, 0, 0, 0, 0])
    ground = horizon(state, route, offsets, spans, vehicles, starts, fresh, takeoff_s=takeoff, **kw)
    assert air is not None and ground is not None
    assert np.array_equal(air.pool, ground.pool)
    above = ground.current[0]
    assert above >= 0 and air.arrival_s[0, above] == 0.0
    assert ground.arrival_s[0, above] == pytest.approx(80.0 + MOVE_OVERHEAD_S)
    moved = air.arrival_s[0] > 0
    assert np.allclose(ground.arrival_s[0, moved], air.arrival_s[0, moved] + 80.0)
    assert np.array_equal(ground.arrival_s[1:], air.arrival_s[1:])


def test_a_long_horizon_searches_a_spread_of_its_instances() -> None:
    """Up to the limit every instance is searched; beyond it, that many spread evenly, the
    parade now and the settled formation's (the last) among them, in order."""
    short = np.arange(0.0, 51.0, 5.0)
    assert search_instances(short, 12).tolist() == list(range(11))
    long = np.arange(0.0, 111.0, 5.0)  # 23 instances
    picked = search_instances(long, 12)
    assert len(picked) == 12
    assert picked[0] == 0 and picked[-1] == len(long) - 1
    assert np.all(np.diff(picked) > 0)
    gaps = np.diff(long[picked])
    assert gaps.max() <= 2 * gaps.min()  # spread, not bunched


def _passed_later(state: PlanningState) -> tuple[np.ndarray, int]:
    """A 400 m stretch of the report's route and a candidate ``j`` inside its standoff whose
    nearest point is 200-300 m in, clear of the standoff of the first 150 m: the parade,
    walking the stretch, passes ``j`` late."""
    route = route_stretch(np.asarray(report_city().route), 0.0, 400.0)
    r, _ = state.route_points(route)
    inside = ~state.outside_standoff(r)
    clear = state.outside_standoff(route_stretch(r, 0.0, 150.0))
    line = shapely.LineString(r)
    for j in np.flatnonzero(inside & clear):
        if 200.0 < line.project(shapely.Point(state.candidates[j])) < 300.0:
            return r, int(j)
    raise AssertionError("no such candidate")


def test_a_drone_keeps_a_spot_the_parade_passes_only_after_the_clear_time() -> None:
    """A drone's spot inside the standoff of the horizon's far end is kept while the stretch
    of the first ``clear_s`` seconds stays clear of it, and not once that stretch reaches it;
    spots no drone holds, and the whole-horizon rule (None), keep nothing."""
    state = _state()
    r, j = _passed_later(state)
    offsets = np.arange(0.0, 61.0, 5.0)
    spans = [(6.0 * o, 60.0 + 6.0 * o) for o in offsets]  # the head at 60 + 6 t metres
    current = np.array([j, -1, -1, -1, -1, -1])
    kept = held_in_clear(state, r, offsets, spans, current, 10.0)  # the head 120 m in
    assert kept[j] and kept.sum() == 1
    late = held_in_clear(state, r, offsets, spans, current, 55.0)  # 390 m: past j
    assert not late.any()
    assert not held_in_clear(state, r, offsets, spans, current, None).any()
    assert not held_in_clear(state, r, offsets, spans, current, 60.0).any()  # the whole horizon
    assert not held_in_clear(state, r, offsets, spans, np.full(6, -1), 10.0).any()


def test_a_kept_spot_is_its_drones_alone() -> None:
    """In the horizon, the spot drone 0 keeps is allowed (the whole horizon's standoff would
    refuse it) and reachable by drone 0 only: no other drone is sent where the parade will
    walk; without the clear time it is refused to every drone, drone 0 included, and so it
    is when drone 0, still on its way, would get there after the clear time."""
    state = _state()
    r, j = _passed_later(state)
    offsets = np.arange(0.0, 61.0, 5.0)
    spans = [(6.0 * o, 60.0 + 6.0 * o) for o in offsets]
    vehicles = [f"d{i}" for i in range(6)]
    fresh = state.plan(r, vehicles, np.zeros((6, 2)), 6, speeds=SPEEDS)
    starts = np.zeros((6, 2))
    starts[0] = state.candidates[j]
    kw: dict[str, Any] = {"current": {"d0": j}, "speeds": SPEEDS, "rate": 1.0}
    kept = horizon(state, r, offsets, spans, vehicles, starts, fresh, held_clear_s=10.0, **kw)
    whole = horizon(state, r, offsets, spans, vehicles, starts, fresh, **kw)
    assert kept is not None and whole is not None
    col = int(np.flatnonzero(kept.pool == j)[0])
    assert kept.allowed[col] and kept.current[0] == col
    assert kept.arrival_s[0, col] == 0.0
    assert np.isinf(kept.arrival_s[1:, col]).all()
    wcol = int(np.flatnonzero(whole.pool == j)[0])  # in the pool as drone 0's current target
    assert not whole.allowed[wcol]
    # drone 0 still flying to it from far off (a PX4: > 100 m at 5 m/s is past the clear
    # time): it would get there too late to stay, so the spot is refused to it too
    far = state.candidates[
        int(np.argmax(np.linalg.norm(state.candidates - state.candidates[j], axis=1)))
    ]
    starts[0] = far
    late = horizon(state, r, offsets, spans, vehicles, starts, fresh, held_clear_s=10.0, **kw)
    assert late is not None
    lcol = int(np.flatnonzero(late.pool == j)[0])
    assert not late.allowed[lcol]
    assert np.isinf(late.arrival_s[:, lcol]).all()


def test_a_spot_must_stay_clear_until_the_next_re_plan_and_a_margin() -> None:
    """The mission's clear time: its re-plan interval and the margin; without predicted
    re-plans the next plan's time is unknown, so the whole horizon's standoff holds."""
    assert held_clear_s(10.0) == pytest.approx(10.0 + HELD_CLEAR_MARGIN_S)
    assert held_clear_s(0.0) is None
