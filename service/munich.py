"""The Munich scenario: a parade through the real Altstadt of the OpenStreetMap extract.

``service/data/munich/`` ships the extract (© OpenStreetMap contributors, ODbL 1.0; see the
README there) and the procession route built from its street centrelines. The scenario is the
same kind of :class:`planner.scenarios.ParadeScenario` as the report's city, so the demo, the
benchmarks and the tests play it the same way:

* origin: the route's middle, ground 519 m AMSL (Marienplatz);
* geofence: the route grown by :data:`FENCE_M` (the airspace an event would be granted),
  simplified to a ring of a few dozen vertices;
* buildings: every OSM building and building part that meets the geofence, one
  :class:`~planner.scenarios.BuildingData` per polygon with its courtyards; heights as
  ``paradeguard buildings`` resolves them (``height``, ``building:height``, levels x 3 m),
  unknown otherwise (they occlude every sight line: the mission's default policy);
* the parade: its head advances 40 m a step (an update every ~30 s at a walking 1.3 m/s),
  400 m long at most.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon
from shapely.geometry.polygon import orient

from planner.scenarios import BuildingData, ParadeScenario, city_scenario
from service.frames import LocalFrame
from service.osm import read_buildings

__all__ = ["MUNICH_DIR", "munich_scenario"]

MUNICH_DIR = Path(__file__).resolve().parent / "data" / "munich"
PBF = MUNICH_DIR / "munich-altstadt-2020.osm.pbf"
ROUTE = MUNICH_DIR / "parade-route.geojson"
#: Ground altitude of the Altstadt, m AMSL.
GROUND_AMSL_M = 519.0
#: How far the geofence reaches from the route, metres.
FENCE_M = 250.0


@cache
def munich_scenario() -> ParadeScenario:
    """The Munich Altstadt parade (module docstring); built once per process (~1 s)."""
    route_lonlat = np.array(json.loads(ROUTE.read_text())["geometry"]["coordinates"])[:, :2]
    lo, hi = route_lonlat.min(axis=0), route_lonlat.max(axis=0)
    lon0, lat0 = (lo + hi) / 2
    frame = LocalFrame.at(float(lat0), float(lon0), GROUND_AMSL_M)
    route = frame.to_enu(route_lonlat)
    fence = orient(LineString(route).buffer(FENCE_M).simplify(5.0), 1.0)
    fence_ring = np.asarray(fence.exterior.coords)[:-1]
    box_lonlat = frame.to_lonlat(np.asarray(fence.envelope.exterior.coords))
    bbox = (*box_lonlat.min(axis=0), *box_lonlat.max(axis=0))
    collection = read_buildings(PBF, bbox=bbox).collection
    shapely.prepare(fence)
    buildings: list[BuildingData] = []
    for feature in collection["features"]:
        geometry = feature["geometry"]
        props = feature["properties"]
        parts = geometry["coordinates"]
        polygons = [parts] if geometry["type"] == "Polygon" else parts
        for k, rings in enumerate(polygons):
            enu = [frame.to_enu(np.asarray(r)[:, :2]) for r in rings]
            poly = orient(Polygon(enu[0], enu[1:]), 1.0)
            if not fence.intersects(poly):
                continue
            name = props["osm_id"] if len(polygons) == 1 else f"{props['osm_id']}#{k}"
            buildings.append(
                BuildingData(
                    name,
                    _points(np.asarray(poly.exterior.coords)[:-1]),
                    props.get("height"),
                    tuple(_points(np.asarray(h.coords)[:-1]) for h in poly.interiors),
                )
            )
    return city_scenario(
        "munich",
        "Munich Altstadt, OpenStreetMap: a procession through the old town's streets",
        buildings,
        route,
        geodetic_origin=(float(lat0), float(lon0), GROUND_AMSL_M),
        geofence=[(float(x), float(y)) for x, y in fence_ring],
        tags=("openstreetmap", "real city"),
    )


def _points(ring: np.ndarray) -> tuple[tuple[float, float], ...]:
    return tuple((float(x), float(y)) for x, y in ring)
