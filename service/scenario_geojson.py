"""The planner's scenarios (ENU data) as API bodies: a mission and its route updates in WGS84.

The scenario's ``geodetic_origin`` is the mission origin, so ENU coordinates survive the
round trip through :mod:`service.frames` (to ~1e-9 m). Buildings become a FeatureCollection of
closed Polygons with ``properties.height`` (absent when unknown); the scene bounds (or the
scenario's own geofence) become the mission's geofence, so the service samples candidates in
the same area as the planner's studies. Used by the demo, the benchmarks and the tests.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from planner.scenarios import ParadeScenario
from service.frames import LocalFrame

FloatArray = npt.NDArray[np.float64]

#: The camera of the studies (the planner's defaults).
SCENARIO_CAMERA: dict[str, float] = {"fov_deg": 175.0, "range_m": 150.0, "altitude_m": 30.0}


def scenario_frame(scenario: ParadeScenario) -> LocalFrame:
    """The local frame at the scenario's geodetic origin."""
    lat, lon, alt = scenario.geodetic_origin
    return LocalFrame.at(lat, lon, alt)


def _ring(frame: LocalFrame, vertices: npt.ArrayLike) -> list[list[float]]:
    enu = np.asarray(vertices, dtype=np.float64)
    closed = np.vstack([enu, enu[:1]])
    lonlat: list[list[float]] = frame.to_lonlat(closed).tolist()
    return lonlat


def buildings_geojson(scenario: ParadeScenario, frame: LocalFrame) -> dict[str, Any]:
    """The scenario's footprints as a GeoJSON FeatureCollection of Polygons."""
    features = []
    for b in scenario.buildings:
        properties: dict[str, Any] = {"name": b.name}
        if b.height_m is not None:
            properties["height"] = b.height_m
        rings = [_ring(frame, b.footprint), *(_ring(frame, h) for h in b.holes)]
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Polygon", "coordinates": rings},
                "properties": properties,
            }
        )
    return {"type": "FeatureCollection", "features": features}


def geofence_geojson(scenario: ParadeScenario, frame: LocalFrame) -> dict[str, Any]:
    """The scenario's geofence, or its bounds as a rectangle, as a GeoJSON Polygon."""
    if scenario.geofence is not None:
        ring = np.asarray(scenario.geofence, dtype=np.float64)
    else:
        x0, y0, x1, y1 = scenario.bounds
        ring = np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
    return {"type": "Polygon", "coordinates": [_ring(frame, ring)]}


def scenario_mission_body(
    scenario: ParadeScenario,
    *,
    vehicles: Sequence[str],
    robots: int,
    candidates: int,
    seed: int = 0,
    name: str | None = None,
    camera: dict[str, float] | None = None,
    planned: bool = True,
    **extra: Any,
) -> dict[str, Any]:
    """A ``POST /v1/missions`` body for ``scenario`` (``extra`` members are added as is);
    with ``planned``, the scenario's whole route is the mission's ``planned_route``."""
    lat, lon, alt = scenario.geodetic_origin
    frame = scenario_frame(scenario)
    body: dict[str, Any] = {
        "name": name or scenario.description,
        "origin": {"lat": lat, "lon": lon, "ground_alt_amsl_m": alt},
        "buildings": buildings_geojson(scenario, frame),
        "geofence": geofence_geojson(scenario, frame),
        "vehicles": list(vehicles),
        "robots": robots,
        "candidates": candidates,
        "camera": dict(camera or SCENARIO_CAMERA),
        "seed": seed,
    }
    if planned:
        body["planned_route"] = route_feature(scenario.route, frame, 0)["geometry"]
    body.update(extra)
    return body


def route_feature(
    instance: npt.ArrayLike, frame: LocalFrame, seq: int, **properties: Any
) -> dict[str, Any]:
    """A ``POST /v1/missions/{id}/route`` body: the ENU polyline ``instance`` in WGS84."""
    coords: list[list[float]] = frame.to_lonlat(np.asarray(instance, dtype=np.float64)).tolist()
    return {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": coords},
        "properties": {"seq": seq, **properties},
    }


def scenario_route_bodies(
    scenario: ParadeScenario, *, first_seq: int = 1, steps: Sequence[int] | None = None
) -> list[dict[str, Any]]:
    """One route update per parade step (or per step in ``steps``), seq counting up."""
    frame = scenario_frame(scenario)
    chosen = range(scenario.steps) if steps is None else steps
    return [
        route_feature(scenario.instances[k], frame, first_seq + i, step=int(k))
        for i, k in enumerate(chosen)
    ]
