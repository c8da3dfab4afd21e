"""The issue's bad-input list through the API: 4xx JSON naming the field and the reason, and
nothing half-applied (a rejected update leaves the mission, its latest seq and plans as they
were)."""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from service.geojson_schemas import MAX_BUILDING_VERTICES
from service.schemas import PlanPublic
from service.settings import Settings
from tests.service.conftest import BUILDING, ROUTE
from tests.service.mission_helpers import FakeDirectory, MissionApp, fields, mission_app

Body = Callable[..., dict[str, Any]]

# A route straight through the conftest's building (lon 2.3220..2.3226, lat 48.8660..48.8664).
THROUGH_BUILDING = [[2.3215, 48.8662], [2.3231, 48.8662]]


def _snapshot(ctx: MissionApp, mid: int) -> tuple[Any, ...]:
    store = ctx.service.store
    mission = store.get_mission(mid)
    assert mission is not None
    return (
        mission.latest_seq,
        mission.spec,
        [(u.seq, u.body) for u in store.route_updates(mid)],
        [(p.seq, p.revision, p.geojson) for p in store.plans_after(mid)],
    )


def _coords(route: list[list[float]]) -> dict[str, Any]:
    return {"type": "LineString", "coordinates": route}


ROUTE_CASES: list[tuple[str, Any, str, str]] = [
    # (case, geometry or raw text, field prefix, a word of the reason)
    ("wrong geometry type", {"type": "Point", "coordinates": [2.32, 48.86]}, "body.geometry", ""),
    (
        "polygon geometry",
        {"type": "Polygon", "coordinates": [[ROUTE[0], ROUTE[1], ROUTE[2], ROUTE[0]]]},
        "body.geometry",
        "",
    ),
    (
        "longitude out of range",
        _coords([[2.32, 48.86], [200.0, 48.86]]),
        "body.geometry.coordinates.1.0",
        "longitude",
    ),
    (
        "latitude out of range",
        _coords([[2.32, 48.86], [2.32, 91.0]]),
        "body.geometry.coordinates.1.1",
        "latitude",
    ),
    (
        "lon/lat swapped",
        _coords([[48.8650, 2.3200], [48.8652, 2.3210]]),
        "body.geometry.coordinates.0",
        "swapped",
    ),
    ("through a building", _coords(THROUGH_BUILDING), "body.geometry.coordinates", "building"),
    ("empty route", _coords([]), "body.geometry.coordinates", ""),
    ("one-point route", _coords([ROUTE[0]]), "body.geometry.coordinates", ""),
    ("one point repeated", _coords([ROUTE[0], ROUTE[0]]), "body.geometry.coordinates", "distinct"),
    (
        "too many vertices",
        _coords([[2.32, 48.86 + i * 1e-7] for i in range(10_001)]),
        "body.geometry.coordinates",
        "at most",
    ),
    ("non-finite", _coords([[2.32, 48.86], [2.321, "NaN"]]), "body.geometry.coordinates", ""),
]


@pytest.mark.parametrize(
    ("case", "geometry", "field", "word"), ROUTE_CASES, ids=[c[0] for c in ROUTE_CASES]
)
async def test_bad_route_update_changes_nothing(
    settings: Settings,
    operator: dict[str, str],
    mission_body: Body,
    route_body: Body,
    case: str,
    geometry: Any,
    field: str,
    word: str,
) -> None:
    """Each bad route update is a 422 naming the field and why; the mission is untouched."""
    async with mission_app(settings) as ctx:
        r = await ctx.client.post("/v1/missions", json=mission_body(), headers=operator)
        mid = r.json()["id"]
        url = f"/v1/missions/{mid}/route"
        ok = await ctx.client.post(url, json=route_body(1), headers=operator)
        assert ok.status_code == 200
        before = _snapshot(ctx, mid)
        body = route_body(2)
        body["geometry"] = copy.deepcopy(geometry)
        response = await ctx.client.post(url, json=body, headers=operator)
        assert response.status_code == 422, response.text
        assert response.json()["error"] == "validation_error"
        problems = fields(response)
        matching = [f for f in problems if f.startswith(field)]
        assert matching, problems
        assert all(reason for reason in problems.values())
        assert any(word.lower() in problems[f].lower() for f in matching), problems
        assert _snapshot(ctx, mid) == before
        # the seq was not used up: it plans now with a good body
        good = await ctx.client.post(url, json=route_body(2), headers=operator)
        assert good.status_code == 200


async def test_route_discretizing_into_too_many_points(
    settings: Settings, operator: dict[str, str], mission_body: Body, route_body: Body
) -> None:
    """A route few vertices long but many kilometres at a fine spacing is refused (points)."""
    async with mission_app(settings) as ctx:
        r = await ctx.client.post(
            "/v1/missions", json=mission_body(spacing_m=0.5), headers=operator
        )
        mid = r.json()["id"]
        long_route = [[2.3100, 48.8500], [2.3500, 48.8500], [2.3500, 48.8800]]
        response = await ctx.client.post(
            f"/v1/missions/{mid}/route", json=route_body(1, long_route), headers=operator
        )
        assert response.status_code == 422
        assert "points" in fields(response)["body.geometry.coordinates"]
        assert _snapshot(ctx, mid)[0] is None


@pytest.mark.parametrize(
    "text",
    ['{"type": "Feature", "geometry": ', "not json at all", '{"type": "Feature",}'],
)
async def test_malformed_json(
    settings: Settings, operator: dict[str, str], mission_body: Body, text: str
) -> None:
    """Malformed JSON on either POST is a 422 on ``body`` saying it is malformed."""
    async with mission_app(settings) as ctx:
        mid = (await ctx.client.post("/v1/missions", json=mission_body(), headers=operator)).json()[
            "id"
        ]
        before = _snapshot(ctx, mid)
        headers = {**operator, "content-type": "application/json"}
        for url in ("/v1/missions", f"/v1/missions/{mid}/route"):
            response = await ctx.client.post(url, content=text, headers=headers)
            assert response.status_code == 422
            assert "malformed JSON" in fields(response)["body"]
        assert _snapshot(ctx, mid) == before
        assert ctx.service.store.count_missions() == 1


def _self_intersecting(body: dict[str, Any]) -> None:
    a, b, c, d = BUILDING
    body["buildings"]["features"][0]["geometry"]["coordinates"] = [[a, c, b, d, a]]


def _robots_above_vehicles(body: dict[str, Any]) -> None:
    body["robots"] = 4


def _short_camera(body: dict[str, Any]) -> None:
    body["camera"] = {"range_m": 25.0, "altitude_m": 30.0}


def _building_far_away(body: dict[str, Any]) -> None:
    ring = [[p[1], p[0]] for p in [*BUILDING, BUILDING[0]]]
    body["buildings"]["features"][0]["geometry"]["coordinates"] = [ring]


def _fence_inside_building(body: dict[str, Any]) -> None:
    lon0, lat0 = BUILDING[0]
    ring = [[lon0 + 1e-5, lat0 + 1e-5], [lon0 + 5e-5, lat0 + 1e-5], [lon0 + 5e-5, lat0 + 5e-5]]
    body["geofence"] = {"type": "Polygon", "coordinates": [[*ring, ring[0]]]}


MISSION_CASES = [
    (
        "self-intersecting building",
        _self_intersecting,
        "body.buildings.features.0.geometry",
        "invalid",
    ),
    ("robots > vehicles", _robots_above_vehicles, "body.robots", "vehicles"),
    ("camera range below altitude", _short_camera, "body.camera.range_m", "altitude"),
    (
        "building lon/lat swapped",
        _building_far_away,
        "body.buildings.features.0.geometry.coordinates.0",
        "swapped",
    ),
    ("no free space in the geofence", _fence_inside_building, "body.buildings", "free space"),
]


@pytest.mark.parametrize(
    ("case", "edit", "field", "word"), MISSION_CASES, ids=[c[0] for c in MISSION_CASES]
)
async def test_bad_mission_is_not_stored(
    settings: Settings,
    operator: dict[str, str],
    mission_body: Body,
    case: str,
    edit: Callable[[dict[str, Any]], None],
    field: str,
    word: str,
) -> None:
    """Each bad mission is a 422 naming the field and why, and no mission is stored."""
    async with mission_app(settings) as ctx:
        body = mission_body()
        edit(body)
        response = await ctx.client.post("/v1/missions", json=body, headers=operator)
        assert response.status_code == 422, response.text
        problems = fields(response)
        matching = [f for f in problems if f.startswith(field)]
        assert matching, problems
        assert any(word.lower() in problems[f].lower() for f in matching), problems
        assert ctx.service.store.count_missions() == 0


async def test_unknown_mission_and_vehicle(
    settings: Settings, operator: dict[str, str], mission_body: Body, route_body: Body
) -> None:
    """Unknown mission: 404 on path.mission_id for every mission route; a vehicle not in the
    fleet: 422 on body.vehicles.<i>."""
    directory = FakeDirectory(fleet={"d1", "d2"}, up={"d1", "d2"})
    async with mission_app(settings, directory=directory) as ctx:
        for method, url, body in (
            ("POST", "/v1/missions/77/route", route_body(1)),
            ("POST", "/v1/missions/77/plans", None),
            ("GET", "/v1/missions/77/plans/latest", None),
            ("GET", "/v1/missions/77/plans", None),
            ("GET", "/v1/missions/77", None),
        ):
            response = await ctx.client.request(method, url, json=body, headers=operator)
            assert response.status_code == 404, (url, response.text)
            assert "no mission 77" in fields(response)["path.mission_id"]
        response = await ctx.client.post("/v1/missions", json=mission_body(), headers=operator)
        assert response.status_code == 422
        assert "not in the fleet" in fields(response)["body.vehicles.2"]
        assert ctx.service.store.count_missions() == 0


async def test_mission_limits(
    settings: Settings, operator: dict[str, str], mission_body: Body
) -> None:
    """A city beyond the mission's footprint-vertex limit and a candidate count whose
    conflict graph would not fit are refused up front, naming the field."""
    async with mission_app(settings) as ctx:
        feature = mission_body()["buildings"]["features"][0]
        lon0, lat0 = BUILDING[0]
        angles = np.linspace(0.0, 2 * np.pi, 1000, endpoint=False)
        circle = [[lon0 + 1e-4 * np.cos(a), lat0 + 1e-4 * np.sin(a)] for a in angles]
        big = {**feature, "geometry": {"type": "Polygon", "coordinates": [[*circle, circle[0]]]}}
        copies = MAX_BUILDING_VERTICES // 1001 + 1
        body = mission_body(buildings={"type": "FeatureCollection", "features": [big] * copies})
        response = await ctx.client.post("/v1/missions", json=body, headers=operator)
        assert response.status_code == 422
        reason = fields(response)["body.buildings.features"]
        assert f"{copies * 1001} footprint vertices; at most {MAX_BUILDING_VERTICES}" in reason
        dense = mission_body(candidates=100_000, min_separation_m=50.0)
        response = await ctx.client.post("/v1/missions", json=dense, headers=operator)
        assert response.status_code == 422
        assert "pairs closer than min_separation_m" in fields(response)["body.candidates"]
        assert ctx.service.store.count_missions() == 0


async def test_random_routes_never_answer_5xx(
    settings: Settings, operator: dict[str, str], mission_body: Body, route_body: Body
) -> None:
    """Random routes round the building (crossing it, touching it, self-crossing, tiny legs)
    are planned or refused with a 422 on the route's coordinates, never a 5xx, and every
    refusal leaves the stored updates as they were."""
    rng = np.random.default_rng(11)
    lon0, lat0 = BUILDING[0]
    corners = [list(p) for p in BUILDING]
    async with mission_app(settings) as ctx:
        mid = (await ctx.client.post("/v1/missions", json=mission_body(), headers=operator)).json()[
            "id"
        ]
        url = f"/v1/missions/{mid}/route"
        accepted, refused = 0, 0
        for seq in range(1, 41):
            k = int(rng.integers(2, 6))
            coords = np.column_stack(
                [lon0 + rng.uniform(-2e-3, 2e-3, k), lat0 + rng.uniform(-1.5e-3, 1.5e-3, k)]
            ).tolist()
            if rng.random() < 0.25:  # a vertex on a building corner, a leg along a wall
                coords[0] = corners[int(rng.integers(0, 4))]
            if rng.random() < 0.2:  # a leg shorter than a millimetre
                coords.insert(1, [coords[0][0] + 1e-9, coords[0][1]])
            before = len(ctx.service.store.route_updates(mid))
            response = await ctx.client.post(url, json=route_body(seq, coords), headers=operator)
            assert response.status_code in (200, 422), response.text
            if response.status_code == 200:
                accepted += 1
                PlanPublic.model_validate(response.json())
            else:
                refused += 1
                assert "body.geometry.coordinates" in fields(response)
                assert len(ctx.service.store.route_updates(mid)) == before
        assert accepted > 5 and refused > 2
