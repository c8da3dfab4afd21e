"""Tests of service.schemas: the API-edge models accept good input and name the bad field."""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from pydantic import BaseModel, ValidationError

from fleet.types import CommandOutcome, GeoPosition, HealthState, Telemetry
from service.errors import FieldError
from service.frames import LocalFrame
from service.geojson_schemas import MAX_BUILDING_VERTICES, MAX_BUILDINGS, MAX_ROUTE_POINTS
from service.schemas import (
    CommandIn,
    CommandResultPublic,
    MissionCreate,
    PlanPublic,
    RouteUpdateIn,
    VehiclePublic,
    error_details,
)

Body = dict[str, Any]


def _fields(model: type[BaseModel], data: Any) -> dict[str, str]:
    """Validate ``data`` expecting failure; return {field: reason} as the API would name them."""
    with pytest.raises(ValidationError) as info:
        if isinstance(data, str):
            model.model_validate_json(data)
        else:
            model.model_validate(data)
    details = error_details(info.value.errors())
    assert details, "a validation error must produce at least one detail"
    return {d.field: d.reason for d in details}


def _set(body: Body, path: str, value: Any) -> Body:
    """Set a dotted path (list indices as numbers) in a nested body."""
    node: Any = body
    parts = path.split(".")
    for part in parts[:-1]:
        node = node[int(part)] if isinstance(node, list) else node[part]
    last = parts[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return body


def _ring(*points: tuple[float, float]) -> list[list[float]]:
    return [list(p) for p in points] + [list(points[0])]


SELF_INTERSECTING = _ring(
    (2.3220, 48.8660), (2.3226, 48.8664), (2.3226, 48.8660), (2.3220, 48.8664)
)
SWAPPED = _ring((48.8660, 2.3220), (48.8660, 2.3226), (48.8664, 2.3226), (48.8664, 2.3220))
FEATURE0 = "buildings.features.0"


def test_valid_mission_round_trips(mission_body: Callable[..., Body]) -> None:
    """A valid body validates; defaults are filled; dumping and re-validating is stable."""
    mission = MissionCreate.model_validate(mission_body())
    assert mission.camera.fov_deg == 175.0
    assert (mission.standoff_m, mission.clearance_m, mission.min_separation_m) == (15, 5, 10)
    assert mission.spacing_m == 10.0 and mission.auto_dispatch is False
    assert (mission.station_margin_m, mission.station_separation_m) == (1.0, 11.0)
    dumped = mission.model_dump(mode="json")
    assert MissionCreate.model_validate(dumped) == mission
    assert "bbox" not in dumped["buildings"]  # GeoJSON: optional members are left out


@pytest.mark.parametrize(
    ("path", "value", "field", "reason"),
    [
        ("robots", 4, "robots", "only 3 vehicles"),
        ("robots", "2", "robots", "integer"),
        ("robots", 0, "robots", "greater than or equal"),
        ("candidates", 1, "candidates", "1 candidates < 2 robots"),
        ("vehicles", ["d1", "d1"], "vehicles.1", "listed twice"),
        ("vehicles", [], "vehicles", "at least 1"),
        ("vehicles", ["bad id!"], "vehicles.0", "pattern"),
        ("origin.lat", 95.0, "origin.lat", "less than 90"),
        ("origin", {"lat": 48.8, "lon": 2.3}, "origin.ground_alt_amsl_m", "Field required"),
        ("origin.lon", -200.0, "origin.lon", "greater than or equal to -180"),
        ("camera.fov_deg", 400.0, "camera.fov_deg", "less than or equal to 360"),
        ("camera.range_m", math.nan, "camera.range_m", "finite number"),
        ("camera.altitude_m", None, "camera.altitude_m", "valid number"),
        ("name", "   ", "name", "at least 1"),
        ("seed", -1, "seed", "greater than or equal to 0"),
        ("station_margin_m", -0.5, "station_margin_m", "greater than or equal to 0"),
        ("station_margin_m", math.inf, "station_margin_m", "finite number"),
        ("robot", 2, "robot", "Extra inputs are not permitted"),
        (
            f"{FEATURE0}.geometry.coordinates.0",
            SELF_INTERSECTING,
            f"{FEATURE0}.geometry.coordinates",
            "Self-intersection",
        ),
        (
            f"{FEATURE0}.geometry.coordinates.0",
            SWAPPED,
            f"{FEATURE0}.geometry.coordinates.0.0",
            "swapped",
        ),
        (
            f"{FEATURE0}.geometry.coordinates.0.4",
            [2.3221, 48.8660],
            f"{FEATURE0}.geometry.coordinates",
            "same start and end",
        ),
        (
            f"{FEATURE0}.geometry.coordinates.0.1",
            [2.3226, 95.0],
            f"{FEATURE0}.geometry.coordinates.0.1.1",
            "latitude 95.0",
        ),
        (
            f"{FEATURE0}.geometry.coordinates.0.1",
            [2.3226, math.inf],
            f"{FEATURE0}.geometry.coordinates.0.1",
            "finite",
        ),
        (
            f"{FEATURE0}.geometry.coordinates",
            [],
            f"{FEATURE0}.geometry.coordinates",
            "exterior ring",
        ),
        (
            f"{FEATURE0}.geometry.coordinates",
            [[[2.32, 48.86], [2.33, 48.86], [2.32, 48.86]]],
            f"{FEATURE0}.geometry.coordinates.0",
            "at least 4",
        ),
        (
            f"{FEATURE0}.geometry",
            {"type": "LineString", "coordinates": [[2.32, 48.86], [2.33, 48.86]]},
            f"{FEATURE0}.geometry",
            "'Polygon', 'MultiPolygon'",
        ),
        (f"{FEATURE0}.geometry", None, f"{FEATURE0}.geometry", "valid dictionary"),
        (
            f"{FEATURE0}.properties",
            {"height": -3.0},
            f"{FEATURE0}.properties.height",
            "greater than 0",
        ),
        ("buildings.type", "Feature", "buildings.type", "'FeatureCollection'"),
        (
            "geofence",
            {"type": "Polygon", "coordinates": [SWAPPED]},
            "geofence.coordinates.0.0",
            "km from the mission origin",
        ),
    ],
)
def test_bad_mission_names_the_field(
    mission_body: Callable[..., Body], path: str, value: Any, field: str, reason: str
) -> None:
    """Each bad mission member is rejected with its dotted path and a reason."""
    fields = _fields(MissionCreate, _set(mission_body(), path, value))
    assert field in fields, fields
    assert reason in fields[field]


def test_too_many_buildings_is_refused_before_validating_them(
    mission_body: Callable[..., Body],
) -> None:
    """More than MAX_BUILDINGS footprints: one error on the collection, not one per polygon."""
    body = mission_body()
    feature = body["buildings"]["features"][0]
    body["buildings"]["features"] = [feature] * (MAX_BUILDINGS + 1)
    fields = _fields(MissionCreate, body)
    assert fields == {
        "buildings.features": f"at most {MAX_BUILDINGS} buildings, got {MAX_BUILDINGS + 1}"
    }


def test_too_many_footprint_vertices_are_refused_before_validating_them(
    mission_body: Callable[..., Body],
) -> None:
    """More vertices than a mission may hold: one error on the collection, with the count."""
    body = mission_body()
    feature = copy.deepcopy(body["buildings"]["features"][0])
    lon0, lat0 = feature["geometry"]["coordinates"][0][0]
    angles = np.linspace(0.0, 2 * math.pi, 1000, endpoint=False)
    ring = [[lon0 + 1e-4 * math.cos(a), lat0 + 1e-4 * math.sin(a)] for a in angles]
    feature["geometry"]["coordinates"] = [[*ring, ring[0]]]
    copies = MAX_BUILDING_VERTICES // 1001 + 1
    body["buildings"]["features"] = [feature] * copies
    fields = _fields(MissionCreate, body)
    assert list(fields) == ["buildings.features"]
    assert (
        f"{copies * 1001} footprint vertices; at most {MAX_BUILDING_VERTICES}"
        in (fields["buildings.features"])
    )


def test_building_without_height_or_properties_is_accepted(
    mission_body: Callable[..., Body],
) -> None:
    """``properties.height`` is optional, extra properties are kept, null properties allowed."""
    body = mission_body()
    feature = body["buildings"]["features"][0]
    feature["properties"] = {"name": "Hotel de la Marine"}
    second = dict(feature, properties=None)
    body["buildings"]["features"].append(second)
    mission = MissionCreate.model_validate(body)
    first = mission.buildings.features[0].properties
    assert first is not None and first.height is None
    assert first.model_dump()["name"] == "Hotel de la Marine"
    assert mission.buildings.features[1].properties is None


def test_polygon_with_a_courtyard_and_multipolygons_are_accepted(
    mission_body: Callable[..., Body],
) -> None:
    """A courtyard (hole) is kept, a MultiPolygon gives one footprint per polygon, both with
    the feature's height and index."""
    body = mission_body()
    outer = _ring((2.3210, 48.8655), (2.3240, 48.8655), (2.3240, 48.8670), (2.3210, 48.8670))
    hole = _ring((2.3220, 48.8660), (2.3225, 48.8660), (2.3225, 48.8665), (2.3220, 48.8665))
    body["buildings"]["features"][0]["geometry"]["coordinates"] = [outer, hole]
    east = _ring((2.3250, 48.8655), (2.3260, 48.8655), (2.3260, 48.8660), (2.3250, 48.8660))
    body["buildings"]["features"].append(
        {
            "type": "Feature",
            "geometry": {"type": "MultiPolygon", "coordinates": [[outer], [east]]},
            "properties": {"height": "12 m"},
        }
    )
    mission = MissionCreate.model_validate(body)
    fps = mission.footprints()
    assert [(f.feature, len(f.holes), f.height_m) for f in fps] == [
        (0, 1, 20.0),
        (1, 0, 12.0),
        (1, 0, 12.0),
    ]
    frame = mission.origin.frame()
    np.testing.assert_allclose(fps[0].holes[0], frame.to_enu(hole), atol=1e-9)
    np.testing.assert_allclose(fps[2].exterior, frame.to_enu(east), atol=1e-9)


@pytest.mark.parametrize(
    ("properties", "unknown", "expected"),
    [
        ({"height": "12 m"}, None, 12.0),
        ({"height": "40 ft"}, None, 12.192),
        ({"height": 7.5}, None, 7.5),
        ({"building:height": "9,5"}, None, 9.5),
        ({"building:levels": "4"}, None, 12.0),
        ({"building:levels": 4, "roof:levels": 1}, None, 15.0),
        ({"height": 8, "building:levels": 10}, None, 8.0),
        ({"name": "no height"}, None, None),
        ({"name": "no height"}, 18.0, 18.0),
        (None, 18.0, 18.0),
    ],
)
def test_building_heights_follow_the_tags_and_the_unknown_height_policy(
    mission_body: Callable[..., Body],
    properties: dict[str, Any] | None,
    unknown: float | None,
    expected: float | None,
) -> None:
    """Heights with units, building:height, levels x storey (+ roof levels), and the
    mission's assumed height for buildings without one."""
    body = mission_body(unknown_height_m=unknown)
    body["buildings"]["features"][0]["properties"] = properties
    mission = MissionCreate.model_validate(body)
    got = mission.building_heights()[0]
    assert got == (None if expected is None else pytest.approx(expected))
    assert mission.footprints()[0].height_m == got


@pytest.mark.parametrize(
    ("properties", "field", "reason"),
    [
        ({"height": "tall"}, "properties.height", "not a length"),
        ({"height": "-3 m"}, "properties.height", "> 0"),
        ({"building:height": "abc"}, "properties.building:height", "not a length"),
        ({"building:levels": "many"}, "properties.building:levels", "not a level count"),
    ],
)
def test_bad_height_tags_are_refused_naming_the_tag(
    mission_body: Callable[..., Body], properties: dict[str, Any], field: str, reason: str
) -> None:
    """A height tag the service would use but cannot read is a 422 on that tag."""
    body = mission_body()
    body["buildings"]["features"][0]["properties"] = properties
    fields = _fields(MissionCreate, body)
    assert reason in fields[f"{FEATURE0}.{field}"], fields


def test_geofence_with_a_hole_is_refused(mission_body: Callable[..., Body]) -> None:
    """A geofence is one area: holes are refused with a hint."""
    outer = _ring((2.3210, 48.8655), (2.3240, 48.8655), (2.3240, 48.8670), (2.3210, 48.8670))
    hole = _ring((2.3220, 48.8660), (2.3225, 48.8660), (2.3225, 48.8665), (2.3220, 48.8665))
    body = mission_body(geofence={"type": "Polygon", "coordinates": [outer, hole]})
    fields = _fields(MissionCreate, body)
    assert "no holes" in fields["geofence.coordinates"]


def test_footprints_convert_all_buildings_with_heights(
    mission_body: Callable[..., Body],
) -> None:
    """footprints() gives each closed ring in metres at the origin, with its height."""
    body = mission_body()
    second = copy.deepcopy(body["buildings"]["features"][0])
    second["properties"] = None
    body["buildings"]["features"].append(second)
    mission = MissionCreate.model_validate(body)
    frame = mission.origin.frame()
    footprints = mission.footprints()
    assert [f.height_m for f in footprints] == [20.0, None]
    ring = footprints[0].exterior
    assert ring.shape == (5, 2) and (ring[0] == ring[-1]).all()
    lonlat = body["buildings"]["features"][0]["geometry"]["coordinates"][0]
    np.testing.assert_allclose(ring, frame.to_enu(lonlat), atol=1e-9)
    assert mission.geofence_enu() is None


def test_far_vertex_of_a_later_building_is_named_exactly(
    mission_body: Callable[..., Body],
) -> None:
    """One bad vertex among many buildings: the error names its building and vertex."""
    body = mission_body()
    features = body["buildings"]["features"]
    features += copy.deepcopy(features) + copy.deepcopy(features)
    ring = features[2]["geometry"]["coordinates"][0]
    ring[2] = [ring[2][0], ring[2][1] + 1.0]  # third building, vertex 2: 111 km north
    fields = _fields(MissionCreate, body)
    assert list(fields) == ["buildings.features.2.geometry.coordinates.0.2"]


def test_malformed_json_names_body() -> None:
    """Malformed JSON is a single error on ``body`` saying it is malformed."""
    fields = _fields(MissionCreate, '{"name": "x",')
    assert list(fields) == ["body"]
    assert "malformed JSON" in fields["body"]


def test_valid_route(route_body: Callable[..., Body]) -> None:
    """A LineString Feature with seq validates; extra properties are kept; 3D positions too."""
    body = route_body(7, [[2.32, 48.865, 40.0], [2.33, 48.866]])
    body["properties"]["name"] = "Bastille Day"
    route = RouteUpdateIn.model_validate(body)
    assert route.seq == 7
    assert route.model_dump(mode="json")["properties"] == {"seq": 7, "name": "Bastille Day"}


@pytest.mark.parametrize(
    ("path", "value", "field", "reason"),
    [
        (
            "geometry",
            {"type": "Point", "coordinates": [2.32, 48.86]},
            "geometry.type",
            "'LineString'",
        ),
        ("geometry.coordinates", [], "geometry.coordinates", "at least 2"),
        ("geometry.coordinates", [[2.32, 48.86]], "geometry.coordinates", "at least 2"),
        ("geometry.coordinates", [[2.32, 48.86]] * 3, "geometry.coordinates", "two distinct"),
        ("geometry.coordinates.1", [200.0, 48.86], "geometry.coordinates.1.0", "longitude 200.0"),
        ("geometry.coordinates.1", [2.32, -95.0], "geometry.coordinates.1.1", "latitude -95.0"),
        ("geometry.coordinates.0", [math.nan, 48.86], "geometry.coordinates.0", "finite"),
        ("geometry.coordinates.0", [2.32], "geometry.coordinates.0.1", "Field required"),
        ("geometry", None, "geometry", "valid dictionary"),
        ("properties", None, "properties", "valid dictionary"),
        ("properties", {}, "properties.seq", "Field required"),
        ("properties.seq", -1, "properties.seq", "greater than or equal to 0"),
        ("properties.seq", "3", "properties.seq", "integer"),
        ("properties.seq", True, "properties.seq", "integer"),
        ("properties.seq", 1.5, "properties.seq", "integer"),
        ("properties.seq", 2**63, "properties.seq", "less than or equal"),
        ("type", "FeatureCollection", "type", "'Feature'"),
    ],
)
def test_bad_route_names_the_field(
    route_body: Callable[..., Body], path: str, value: Any, field: str, reason: str
) -> None:
    """Each bad route member is rejected with its dotted path and a reason."""
    fields = _fields(RouteUpdateIn, _set(route_body(1), path, value))
    assert field in fields, fields
    assert reason in fields[field]


def test_too_many_route_points(route_body: Callable[..., Body]) -> None:
    """More than MAX_ROUTE_POINTS vertices is refused with the count."""
    coords = [[2.32, 48.86 + i * 1e-6] for i in range(MAX_ROUTE_POINTS + 1)]
    fields = _fields(RouteUpdateIn, route_body(1, coords))
    assert fields == {
        "geometry.coordinates": f"at most {MAX_ROUTE_POINTS} positions, got {MAX_ROUTE_POINTS + 1}"
    }


def test_swapped_route_is_caught_by_its_frame(route_body: Callable[..., Body]) -> None:
    """A lon/lat-swapped route validates alone but to_enu in the mission frame names it."""
    swapped = [[lat, lon] for lon, lat in [[2.3200, 48.8650], [2.3230, 48.8655]]]
    route = RouteUpdateIn.model_validate(route_body(1, swapped))
    frame = LocalFrame.at(48.8656, 2.3212)
    with pytest.raises(FieldError) as info:
        route.to_enu(frame)
    assert info.value.field == "body.geometry.coordinates.0"
    good = RouteUpdateIn.model_validate(route_body(1)).to_enu(frame)
    assert good.shape == (3, 2) and float(abs(good).max()) < 500.0


def _plan() -> Body:
    return {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [2.3215, 48.8657, 65.0]},
                "properties": {
                    "kind": "guard",
                    "vehicle": "d1",
                    "heading_deg": 90.0,
                    "coverage": 0.5,
                    "covers": [0, 1],
                },
            },
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [2.3200, 48.8650]},
                "properties": {
                    "kind": "route_point",
                    "index": 0,
                    "coverage": 1.0,
                    "covered_by": ["d1"],
                },
            },
        ],
        "properties": {
            "mission": 1,
            "seq": 3,
            "min_coverage": 1.0,
            "upper_bound": 1.5,
            "robots": 1,
            "compute_ms": 12.5,
            "paths": {"d1": [[2.3210, 48.8650, 65.0], [2.3215, 48.8657, 65.0]]},
        },
    }


def test_plan_is_geojson_with_guards_and_route_points() -> None:
    """A plan parses into guard and route-point features and dumps back as GeoJSON."""
    plan = PlanPublic.model_validate(_plan())
    kinds = [f.properties.kind for f in plan.features]
    assert kinds == ["guard", "route_point"]
    dumped = json.loads(plan.model_dump_json())
    assert dumped["type"] == "FeatureCollection"
    assert dumped["features"][0]["geometry"]["coordinates"] == [2.3215, 48.8657, 65.0]
    assert dumped["properties"]["revision"] == 0 and dumped["properties"]["trigger"] == "route"
    assert PlanPublic.model_validate(dumped) == plan


def test_plan_feature_with_unknown_kind_is_rejected() -> None:
    """A feature whose kind is neither guard nor route_point does not validate."""
    data = _plan()
    data["features"][0]["properties"]["kind"] = "tree"
    with pytest.raises(ValidationError):
        PlanPublic.model_validate(data)


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"command": "hold", "alt_rel_m": 10.0}, "alt_rel_m"),
        ({"command": "fly_away"}, "command"),
        ({"command": "takeoff", "alt_rel_m": 0.0}, "alt_rel_m"),
    ],
)
def test_bad_command_names_the_field(data: Body, field: str) -> None:
    """Unknown commands and a takeoff altitude on anything but takeoff are refused."""
    assert field in _fields(CommandIn, data)


def test_fleet_models_from_fleet_types() -> None:
    """VehiclePublic/CommandResultPublic mirror fleet values; an infinite age becomes null."""
    never = VehiclePublic.from_telemetry(Telemetry(vehicle_id="d1"), autopilot="px4")  # type: ignore[arg-type]
    assert never.heartbeat_age_s is None and never.health is HealthState.LOST
    seen = Telemetry(
        vehicle_id="d2",
        position=GeoPosition(48.0, 2.0, 80.0),
        heartbeat_age_s=0.4,
        health=HealthState.CONNECTED,
    )
    public = VehiclePublic.from_telemetry(seen, autopilot="ardupilot")  # type: ignore[arg-type]
    assert public.position is not None and public.position.alt_amsl_m == 80.0
    assert public.heartbeat_age_s == 0.4
    json.loads(public.model_dump_json())  # finite, JSON-serializable
    outcome = CommandOutcome("d3", "goto", ok=False, error="timed out", error_type="CommandTimeout")
    result = CommandResultPublic.from_outcome(outcome)
    assert (result.vehicle, result.ok, result.error_type) == ("d3", False, "CommandTimeout")
