"""Tests of service.planning and service.plan_geojson: mission spec -> planner -> plan GeoJSON."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import shapely

import service.planning
from planner.camera import heading_to_yaw_deg
from planner.scenarios import report_city
from service.errors import FieldError
from service.plan_geojson import guard_positions_enu, guards_of, plan_geojson, plan_public
from service.planning import KEEP_GAIN, ROUTE_FIELD, PlanningState, PlanResult, anchored_points
from service.scenario_geojson import scenario_frame, scenario_mission_body, scenario_route_bodies
from service.schemas import GuardFeature, MissionCreate, RoutePointFeature, RouteUpdateIn


def _state(body: dict[str, Any]) -> tuple[MissionCreate, PlanningState]:
    spec = MissionCreate.model_validate(body)
    assert spec.candidates is not None
    return spec, PlanningState(spec, spec.candidates)


def _report_state(n: int = 256, **extra: Any) -> tuple[MissionCreate, PlanningState]:
    body = scenario_mission_body(
        report_city(), vehicles=[f"d{i}" for i in range(6)], robots=6, candidates=n, **extra
    )
    return _state(body)


def _instance(k: int) -> np.ndarray:
    return np.asarray(report_city().instances[k])


@pytest.mark.parametrize("spacing", [3.0, 10.0, 25.0])
def test_anchored_points_keep_vertices_and_spacing(spacing: float) -> None:
    """Every vertex is a point, in order, and no two consecutive points are farther apart than
    the spacing."""
    route = np.array([[3.3, -7.1], [120.4, -7.1], [120.4, 88.8], [40.0, 130.0]])
    pts = anchored_points(route, spacing)
    gaps = np.hypot(*np.diff(pts, axis=0).T)
    assert gaps.max() <= spacing + 1e-9
    assert gaps.min() > 0
    found = [int(np.flatnonzero(np.all(np.isclose(pts, v, atol=0), axis=1))[0]) for v in route]
    assert found == sorted(found) and found[0] == 0 and found[-1] == len(pts) - 1


def test_anchored_points_shared_by_moving_stretches() -> None:
    """Two stretches of one street line whose ends moved share all their interior points."""
    a = anchored_points(np.array([[3.7, 50.0], [171.2, 50.0], [171.2, 300.0]]), 10.0)
    b = anchored_points(np.array([[28.9, 50.0], [171.2, 50.0], [171.2, 263.4]]), 10.0)
    key = {tuple(np.round(p, 6)) for p in a}
    inner_b = b[1:-1]
    assert all(tuple(np.round(p, 6)) in key for p in inner_b)
    # ... while discretizing each on its own would not
    assert len(inner_b) > 20


def test_state_is_deterministic_for_a_seed() -> None:
    """The same spec and seed give the same candidates; another seed gives others."""
    _, one = _report_state(seed=3)
    _, two = _report_state(seed=3)
    _, other = _report_state(seed=4)
    assert np.array_equal(one.candidates, two.candidates)
    assert not np.array_equal(one.candidates, other.candidates)


def test_candidates_keep_clearance_and_geofence() -> None:
    """Candidates are outside every footprint grown by the clearance, inside the geofence."""
    spec, state = _report_state(n=512)
    pts = shapely.points(state.candidates)
    assert not np.any(shapely.intersects(state.scene.inflated(spec.clearance_m), pts))
    fence = state.scene.geofence_polygon
    assert fence is not None and np.all(shapely.covers(fence, pts))


@pytest.mark.parametrize("margin", [0.0, 1.0, 2.5])
def test_stations_keep_the_separation_and_the_margin(margin: float) -> None:
    """Two candidates conflict when closer than the separation plus the station margin (room
    for two hover wanders), so candidates just over one separation apart never both hold a
    guard unless the margin is 0; no separation, no margin."""
    spec, state = _report_state(n=512, station_margin_m=margin)
    c = state.candidates
    d = np.hypot(*(c[:, None] - c[None]).transpose(2, 0, 1))
    near = [(i, j) for i, j in zip(*np.nonzero((d >= 10.0) & (d < 12.5)), strict=True) if i < j]
    assert len(near) > 20
    for i, j in near[:200]:
        assert (j in state.conflicts.neighbours(int(i))) == (d[i, j] < 10.0 + margin)
    spec, free = _report_state(n=512, station_margin_m=margin, min_separation_m=0.0)
    assert spec.station_separation_m == 0.0
    assert all(len(free.conflicts.neighbours(i)) == 0 for i in range(free.n))


def test_plan_respects_standoff_separation_and_vehicles() -> None:
    """Guards keep the standoff from the current route and the separation from each other;
    each path runs from its vehicle's start to its guard."""
    spec, state = _report_state(n=256)
    route = _instance(12)
    starts = np.array([[10.0 + 20 * i, 10.0] for i in range(6)])
    vehicles = [f"d{i}" for i in range(6)]
    result = state.plan(route, vehicles, starts, 6)
    assert sorted(result.vehicles) == vehicles
    dist = shapely.distance(shapely.points(result.positions), shapely.linestrings(route))
    assert np.all(dist >= spec.standoff_m)
    d = np.hypot(*(result.positions[:, None] - result.positions[None]).transpose(2, 0, 1))
    # the separation and the hover-wander margin on it
    assert spec.station_separation_m == spec.min_separation_m + spec.station_margin_m > 10.0
    assert np.all(d[np.triu_indices(6, 1)] >= spec.station_separation_m)
    for vehicle, path, pos in zip(result.vehicles, result.paths, result.positions, strict=True):
        assert np.allclose(path[0], starts[vehicles.index(vehicle)])
        assert np.allclose(path[-1], pos)
    assert np.isclose(result.min_coverage, result.point_coverage.min())
    assert result.min_coverage <= result.upper_bound + 1e-9
    assert np.allclose(result.guard_coverage.sum(axis=1), result.point_coverage)


def test_more_vehicles_than_robots_flies_the_nearest() -> None:
    """With 4 vehicles for 2 robots, the assignment picks which fly (a near one over a far)."""
    _, state = _report_state(n=256)
    route = _instance(5)
    first = state.plan(route, ["a", "b"], np.array([[0.0, 0.0], [500.0, 380.0]]), 2)
    guards = first.positions
    # two vehicles parked on the guards, two far away
    starts = np.vstack([guards, [[520.0, 5.0], [5.0, 395.0]]])
    result = state.plan(
        route, ["x", "y", "far1", "far2"], starts, 2, warm_start=first.candidate_indices
    )
    assert result.robots == 2
    assert set(result.vehicles) == {"x", "y"}
    assert result.flight_m.max() < 1.0


def test_assignment_minimises_the_longest_flight_time_with_vehicle_speeds() -> None:
    """Two vehicles at one spot: with their speeds, the fast one (20 m/s) takes the farther
    guard and the formation completes sooner than the other way round."""
    _, state = _report_state(n=256)
    route = _instance(5)
    start = np.array([[0.0, 0.0], [0.0, 0.0]])
    first = state.plan(route, ["a", "b"], start, 2)
    for speeds, fast in (([[2.0, 1.0], [20.0, 3.0]], "b"), ([[20.0, 3.0], [2.0, 1.0]], "a")):
        timed = state.plan(route, ["a", "b"], start, 2, speeds=np.array(speeds))
        assert sorted(timed.flight_m.tolist()) == pytest.approx(sorted(first.flight_m.tolist()))
        assert timed.vehicles[int(np.argmax(timed.flight_m))] == fast


def test_a_take_off_counts_in_the_flight_time() -> None:
    """One guard; a vehicle on the ground right under it and one in the air 100 m away at
    5 m/s: the grounded one flies while its take-off is shorter than the other's leg, the
    airborne one once it is longer; a bad take-off time is refused."""
    _, state = _report_state(n=256)
    route = _instance(5)
    guard = state.plan(route, ["a"], np.zeros((1, 2)), 1).positions[0]
    starts = np.array([guard, guard + np.array([100.0, 0.0])])
    path_m = state.flight_graph.table(starts[1:], guard[None, :]).lengths[0, 0]
    speeds = np.array([[5.0, np.inf], [5.0, np.inf]])
    leg_s = path_m / 5.0
    quick = state.plan(route, ["ground", "air"], starts, 1, speeds=speeds,
                       takeoff_s=np.array([leg_s - 5.0, 0.0]))  # fmt: skip
    slow = state.plan(route, ["ground", "air"], starts, 1, speeds=speeds,
                      takeoff_s=np.array([leg_s + 5.0, 0.0]))  # fmt: skip
    assert quick.vehicles == ("ground",) and slow.vehicles == ("air",)
    with pytest.raises(ValueError, match="takeoff_s"):
        state.plan(
            route, ["ground", "air"], starts, 1, speeds=speeds, takeoff_s=np.array([-1.0, 0])
        )


def test_a_re_plan_for_the_guard_count_keeps_the_guards_in_place() -> None:
    """Six guards; one vehicle gone (the one whose loss costs least): a fresh plan of five
    moves some of the others, with ``keep`` the five stay on their candidates (no flight) and
    the plan's coverage is theirs; the vehicle back fills a separated candidate beside them
    without lowering the least coverage."""
    _, state = _report_state(n=256)
    route = _instance(3)
    vehicles = [f"v{i}" for i in range(6)]
    first = state.plan(route, vehicles, np.zeros((6, 2)), 6)
    at = kept_of(first)
    col = {v: list(first.candidate_indices).index(at[v]) for v in vehicles}

    def least(pair: list[str]) -> float:
        return float(first.guard_coverage[:, [col[v] for v in pair]].sum(axis=1).min())

    gone = max(vehicles, key=lambda g: least([v for v in vehicles if v != g]))
    left = [v for v in vehicles if v != gone]
    starts = np.array([state.candidates[at[v]] for v in left])
    fresh = state.plan(route, left, starts, 5)
    assert np.any(fresh.flight_m > 1.0)  # the case: a fresh plan moves guards
    assert fresh.min_coverage <= (1 + KEEP_GAIN) * least(left)
    kept = state.plan(route, left, starts, 5, keep=at)
    assert kept_of(kept) == {v: at[v] for v in left}
    assert np.allclose(kept.flight_m, 0.0)
    assert kept.min_coverage == pytest.approx(least(left))
    assert np.allclose(kept.point_coverage, kept.guard_coverage.sum(axis=1))
    # the sixth back, from far away: the five stay, it gets a separated candidate
    back = state.plan(route, [*left, gone], np.vstack([starts, [[0.0, 0.0]]]), 6,
                      keep=kept_of(kept))  # fmt: skip
    got = kept_of(back)
    assert {v: got[v] for v in left} == {v: at[v] for v in left}
    assert got[gone] not in [at[v] for v in left]
    assert state.conflicts.is_separated(back.candidate_indices)
    assert back.min_coverage >= kept.min_coverage - 1e-9


def test_keep_gives_way_to_a_much_better_fresh_selection(monkeypatch: pytest.MonkeyPatch) -> None:
    """Kept guards are dropped when the fresh selection's least coverage is more than
    KEEP_GAIN higher: with a gain of -100 % every fresh selection is, and the plan is the
    fresh one."""
    _, state = _report_state(n=256)
    route = _instance(12)
    first = state.plan(route, ["a", "b"], np.zeros((2, 2)), 2)
    fresh = state.plan(route, ["a", "b"], np.zeros((2, 2)), 2, warm_start=first.candidate_indices)
    stale = {"a": int(np.flatnonzero(state.outside_standoff(state.route_points(route)[0]))[0])}
    monkeypatch.setattr(service.planning, "KEEP_GAIN", -1.0)
    plan = state.plan(route, ["a", "b"], np.zeros((2, 2)), 2, keep=stale,
                      warm_start=first.candidate_indices)  # fmt: skip
    assert plan.min_coverage == pytest.approx(fresh.min_coverage)


def kept_of(plan: PlanResult) -> dict[str, int]:
    return dict(zip(plan.vehicles, plan.candidate_indices.tolist(), strict=True))


def test_zero_robots_is_an_empty_plan() -> None:
    """No vehicle available: no guards, every route point at coverage 0."""
    _, state = _report_state(n=64)
    result = state.plan(_instance(3), [], np.zeros((0, 2)), 0)
    assert result.robots == 0 and result.min_coverage == 0.0
    assert len(result.points) > 2 and not result.point_coverage.any()


def test_route_through_a_building_names_the_field() -> None:
    """A route crossing a footprint is a FieldError on the route's coordinates."""
    _, state = _report_state(n=64)
    with pytest.raises(FieldError) as info:
        state.plan(np.array([[0.0, 80.0], [200.0, 80.0]]), ["d0"], np.zeros((1, 2)), 1)
    assert info.value.field == ROUTE_FIELD and "building" in info.value.reason


def test_standoff_leaving_too_few_candidates() -> None:
    """A standoff that masks nearly every uniform candidate is refused, saying how many are
    left; with candidates placed for the route, a standoff beyond the camera's reach is
    refused on the planned route at creation, or on the route of the update that needs them."""
    body = scenario_mission_body(
        report_city(),
        vehicles=["d0", "d1"],
        robots=2,
        candidates=32,
        standoff_m=400.0,
        planned=False,
        candidate_sampling="uniform",
    )
    _, state = _state(body)
    with pytest.raises(FieldError) as info:
        state.plan(_instance(10), ["d0", "d1"], np.zeros((2, 2)), 2)
    assert info.value.field == ROUTE_FIELD and "candidates" in info.value.reason
    body.pop("candidate_sampling")
    _, state = _state(body)
    assert state.n == 0  # placed with the first update
    with pytest.raises(FieldError) as info:
        state.extended(*state.route_points(_instance(10)))
    assert info.value.field == ROUTE_FIELD and "no free space within" in info.value.reason
    planned = scenario_mission_body(
        report_city(), vehicles=["d0", "d1"], robots=2, candidates=32, standoff_m=400.0
    )
    with pytest.raises(FieldError) as info:
        _state(planned)
    assert info.value.field == "body.planned_route" and "standoff 400" in info.value.reason


def test_sight_cache_reused_across_updates() -> None:
    """Consecutive parade steps ray-cast only the points they did not share."""
    _, state = _report_state(n=128)
    state.plan(_instance(10), ["d0"], np.zeros((1, 2)), 1)
    before = state.cache.misses
    result = state.plan(_instance(11), ["d0"], np.zeros((1, 2)), 1)
    new = state.cache.misses - before
    assert 0 < new < len(result.points) / 3


def test_spec_errors_name_the_body_field(mission_body: Callable[..., dict[str, Any]]) -> None:
    """A camera whose range does not exceed its altitude is refused on body.camera.range_m."""
    spec = MissionCreate.model_validate(mission_body(camera={"range_m": 20.0, "altitude_m": 30.0}))
    with pytest.raises(FieldError) as info:
        PlanningState(spec, 64)
    assert info.value.field == "body.camera.range_m"


def test_plan_geojson_matches_the_result() -> None:
    """The GeoJSON plan: guards at (lon, lat, alt AMSL), compass headings, covers and
    covered_by consistent with the coverage, paths per vehicle; round trip to ENU."""
    spec, state = _report_state(n=256)
    frame = state.frame
    route = _instance(20)
    vehicles = [f"d{i}" for i in range(6)]
    result = state.plan(route, vehicles, np.zeros((6, 2)), 6)
    data = plan_geojson(result, frame, mission=7, seq=3, altitude_m=spec.camera.altitude_m)
    plan = plan_public(data)
    props = plan.properties
    assert (props.mission, props.seq, props.robots, props.trigger) == (7, 3, 6, "route")
    assert props.min_coverage == pytest.approx(result.min_coverage, abs=1e-6)
    guards = guards_of(plan)
    points = [f for f in plan.features if isinstance(f, RoutePointFeature)]
    assert len(guards) == 6 and len(points) == len(result.points)
    alt = spec.origin.ground_alt_amsl_m + spec.camera.altitude_m
    yaw = heading_to_yaw_deg(result.headings_rad)
    for j, g in enumerate(guards):
        assert isinstance(g, GuardFeature)
        assert g.geometry.coordinates[2] == pytest.approx(alt)
        # meridian convergence is tiny within 500 m of the origin
        diff = (g.properties.heading_deg - yaw[j] + 180.0) % 360.0 - 180.0
        assert abs(diff) < 0.01
        assert g.properties.covers == np.flatnonzero(result.guard_coverage[:, j] > 0).tolist()
        assert props.paths[g.properties.vehicle][-1][:2] == pytest.approx(
            list(g.geometry.coordinates[:2]), abs=1e-9
        )
    for p in points:
        i = p.properties.index
        who = {g.properties.vehicle for g in guards if i in g.properties.covers}
        assert set(p.properties.covered_by) == who
    assert min(p.properties.coverage for p in points) == pytest.approx(props.min_coverage)
    back = guard_positions_enu(plan, frame)
    for vehicle, pos in zip(result.vehicles, result.positions, strict=True):
        assert np.allclose(back[vehicle], pos, atol=1e-3)


def test_scenario_bodies_round_trip() -> None:
    """The scenario converter's buildings and routes come back to the same ENU metres."""
    scenario = report_city()
    body = scenario_mission_body(scenario, vehicles=["d1"], robots=1, candidates=16)
    spec = MissionCreate.model_validate(body)
    frame = scenario_frame(scenario)
    footprints = spec.footprints(frame)
    assert len(footprints) == len(scenario.buildings)
    for fp, b in zip(footprints, scenario.buildings, strict=True):
        assert np.allclose(fp.exterior[:-1], b.vertices, atol=1e-6)
        assert fp.height_m == b.height_m and fp.holes == ()
    routes = scenario_route_bodies(scenario, steps=[0, 30])
    assert [r["properties"]["seq"] for r in routes] == [1, 2]
    for route, k in zip(routes, (0, 30), strict=True):
        enu = RouteUpdateIn.model_validate(route).to_enu(frame)
        assert np.allclose(enu, scenario.instances[k], atol=1e-6)


def test_candidates_extend_with_the_route_and_keep_their_ids() -> None:
    """Without a planned route, the first update places n candidates for its points; a later
    update on new ground appends more after them (the old ones unchanged); an update on
    ground already served changes nothing; the uniform sampling never extends."""
    _, state = _report_state(n=128, planned=False)
    assert state.n == 0
    first = state.extended(*state.route_points(_instance(5)))
    assert first is not None and first.n >= 128 and state.n == 0
    again = first.extended(*first.route_points(_instance(5)))
    assert again is None
    later = first.extended(*first.route_points(_instance(30)))
    assert later is not None and later.n > first.n
    np.testing.assert_array_equal(later.candidates[: first.n], first.candidates)
    result = later.plan(_instance(30), ["d0", "d1"], np.zeros((2, 2)), 2)
    assert result.candidate_indices.max() < later.n
    _, uniform = _report_state(n=128, planned=False, candidate_sampling="uniform")
    assert uniform.n == 128
    assert uniform.extended(*uniform.route_points(_instance(30))) is None
