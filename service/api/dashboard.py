"""The operator dashboard: ``GET /`` (the page), ``GET /static/...`` (its files), the
read-only scene it draws, ``GET /v1/missions/{id}/scene``, and its settings,
``GET /v1/dashboard/config`` (the basemap).

The page and its files are public (they hold no data; every number on the page comes from the
API with the operator's or observer's bearer token, kept in the browser's sessionStorage). The
page asks for the token; ``http://HOST:PORT/#token=TOKEN`` signs in directly (the fragment never
reaches the server and is removed from the address bar). An observer token watches; commands
(dispatch, hold all, return all to launch, per-vehicle hold / RTL / land, each confirmed in a
dialog) need an operator token, and the service's 401/403 is shown with its reason. The
files ship inside the package (``service/static``, with the map library Leaflet vendored in
``static/vendor/leaflet``) and are read through :mod:`importlib.resources`, so an installed
wheel serves them as a checkout does. The map is drawn from the mission's own geometry; the
page loads nothing from another origin unless a basemap is configured
(``PARADEGUARD_BASEMAP_URL``, a ``{z}/{x}/{y}`` tile URL template, off by default): then its
tiles, and only those (the page's Content-Security-Policy names the tile server and nothing
else).

The scene is what the API does not already say about a mission in one place: its buildings
and geofence (as stored, lon/lat) with each building's own height (the map colours them by
it), the candidate guard positions the planner chooses from (lon/lat), the camera's
horizontal reach, and the parade's route so far (the LineStrings of the newest route
updates, oldest first).
"""

from __future__ import annotations

import json
from importlib import resources
from importlib.resources.abc import Traversable
from typing import Any
from urllib.parse import urlsplit

import numpy as np
from fastapi import APIRouter, Response
from geojson_pydantic import Polygon
from pydantic import BaseModel, Field

from service.deps import (
    AUTH_RESPONSES,
    MissionDep,
    MissionServiceDep,
    ObserverDep,
    SettingsDep,
    StoreDep,
)
from service.errors import NotFoundError
from service.geojson_schemas import BuildingCollection
from service.missions import mission_public
from service.schemas import CameraIn, ErrorBody, OriginIn
from service.settings import Settings

router = APIRouter(tags=["dashboard"])

#: Route updates whose LineStrings the scene returns (the newest ones).
MAX_ROUTE_HISTORY = 500
#: Decimal places of the scene's candidate coordinates (1e-7 degrees is about 1 cm).
_CANDIDATE_DIGITS = 7

_CONTENT_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
    ".png": "image/png",
    ".txt": "text/plain; charset=utf-8",
    ".json": "application/json",
}
#: The browser revalidates every file, so a new service version's page is used at once.
_CACHE = "no-cache"
#: The page's Content-Security-Policy; ``{img}`` is ``'self' data:`` plus the basemap's
#: tile server when one is configured.
_CSP = "default-src 'self'; connect-src 'self'; img-src {img}; style-src 'self'; script-src 'self'"


def tile_source(url: str | None) -> str | None:
    """The CSP source of a tile URL template: its scheme, host and port (``{s}.host`` ->
    ``*.host``); ``None`` without a template."""
    if url is None:
        return None
    parts = urlsplit(url)
    host = parts.netloc.rsplit("@", 1)[-1]
    first, dot, rest = host.partition(".")
    if "{s}" in first:
        host = f"*{dot}{rest}"
    return f"{parts.scheme}://{host}"


def content_security_policy(settings: Settings) -> str:
    """The dashboard page's policy: everything from the service, tiles from the basemap."""
    source = tile_source(settings.basemap_url)
    return _CSP.format(img="'self' data:" + (f" {source}" if source else ""))


def _static_root() -> Traversable:
    return resources.files("service").joinpath("static")


def _static_file(path: str) -> tuple[bytes, str]:
    """The bytes and content type of ``service/static/<path>``; 404 for anything else."""
    parts = path.split("/")
    if not path or any(p in ("", ".", "..") or p.startswith(".") or "\\" in p for p in parts):
        raise NotFoundError("path.path", f"no static file {path!r}")
    suffix = "." + parts[-1].rsplit(".", 1)[-1] if "." in parts[-1] else ""
    content_type = _CONTENT_TYPES.get(suffix)
    node = _static_root()
    for part in parts:
        node = node.joinpath(part)
    if content_type is None or not node.is_file():
        raise NotFoundError("path.path", f"no static file {path!r}")
    return node.read_bytes(), content_type


@router.get("/", include_in_schema=False)
def index(settings: SettingsDep) -> Response:
    """The dashboard page (public: it asks for a token before it reads anything)."""
    body, content_type = _static_file("index.html")
    headers = {
        "Cache-Control": _CACHE,
        "Content-Security-Policy": content_security_policy(settings),
    }
    return Response(body, media_type=content_type, headers=headers)


@router.get("/static/{path:path}", include_in_schema=False)
def static_file(path: str) -> Response:
    """One of the dashboard's files (HTML, CSS, JavaScript modules, licences)."""
    body, content_type = _static_file(path)
    return Response(
        body,
        media_type=content_type,
        headers={"Cache-Control": _CACHE, "X-Content-Type-Options": "nosniff"},
    )


class BasemapPublic(BaseModel):
    """The dashboard's basemap: a tile URL template and what the map must credit."""

    url: str = Field(description="tile URL template with {z}/{x}/{y} (and maybe {s}, {r})")
    attribution: str = Field(description="the tiles' attribution, shown on the map")
    max_zoom: int = Field(description="the tile server's highest zoom level")


class DashboardConfig(BaseModel):
    """What the dashboard takes from the service's settings."""

    basemap: BasemapPublic | None = Field(
        description="the basemap under the map; null = none (the page loads no tiles)"
    )


@router.get(
    "/v1/dashboard/config",
    summary="the dashboard's settings: its basemap, if any",
    responses=AUTH_RESPONSES,
)
def dashboard_config(_: ObserverDep, settings: SettingsDep) -> DashboardConfig:
    """The basemap (``PARADEGUARD_BASEMAP_URL`` and its attribution), or ``null``. Read with
    a token: a tile URL may carry the tile provider's key, shown to signed-in viewers only."""
    basemap = None
    if settings.basemap_url is not None:
        basemap = BasemapPublic(
            url=settings.basemap_url,
            attribution=settings.basemap_attribution,
            max_zoom=settings.basemap_max_zoom,
        )
    return DashboardConfig(basemap=basemap)


class CameraScene(CameraIn):
    """The mission's camera and its horizontal reach on the ground."""

    reach_m: float = Field(description="horizontal reach, sqrt(range_m^2 - altitude_m^2), m")


class ScenePublic(BaseModel):
    """What the dashboard's map draws of a mission besides its plans and vehicles."""

    mission: int
    name: str
    origin: OriginIn
    camera: CameraScene
    vehicles: list[str]
    robots: int
    min_separation_m: float
    auto_dispatch: bool
    buildings: BuildingCollection
    heights: list[float | None] = Field(
        description="each building's own height above ground, m, in feature order (from"
        " height, building:height or levels x storey_height_m); null = unknown"
    )
    unknown_height_m: float | None = Field(
        description="the height the planner assumes for the unknown ones; null = they block"
        " every sight line"
    )
    geofence: Polygon | None
    candidates: list[tuple[float, float]] = Field(
        description="the candidate guard positions the planner chooses from, (lon, lat)"
    )
    route_history: list[list[tuple[float, float]]] = Field(
        description=f"the LineStrings (lon, lat) of the newest {MAX_ROUTE_HISTORY} route"
        " updates, oldest first: the parade's route so far"
    )
    latest_seq: int | None


def _line(body: str) -> list[tuple[float, float]] | None:
    try:
        coords: Any = json.loads(body)["geometry"]["coordinates"]
        return [(float(p[0]), float(p[1])) for p in coords]
    except (ValueError, KeyError, TypeError, IndexError):
        return None


@router.get(
    "/v1/missions/{mission_id}/scene",
    summary="the mission's map: buildings, geofence, candidates, route so far",
    responses={**AUTH_RESPONSES, 404: {"model": ErrorBody, "description": "no such mission"}},
)
async def mission_scene(
    _: ObserverDep, mission: MissionDep, service: MissionServiceDep, store: StoreDep
) -> ScenePublic:
    """Everything the dashboard draws that is not a plan or a vehicle, in WGS84 ``[lon, lat]``.

    ``candidates`` are the mission's fixed candidate guard positions (sampled once from its
    seed); ``route_history`` the LineStrings of its newest route updates, oldest first.
    """
    spec = mission_public(mission)
    state = await service.planning_state(mission.id)
    candidates: list[tuple[float, float]] = []
    if state.n:
        lonlat = np.round(state.frame.to_lonlat(state.candidates[:, :2]), _CANDIDATE_DIGITS)
        candidates = [(float(lon), float(lat)) for lon, lat in lonlat]
    updates = store.route_updates(mission.id)[-MAX_ROUTE_HISTORY:]
    history = [line for line in (_line(u.body) for u in updates) if line]
    heights = [
        None if f.properties is None else f.properties.resolved_height_m(spec.storey_height_m)
        for f in spec.buildings.features
    ]
    return ScenePublic(
        mission=spec.id,
        name=spec.name,
        origin=spec.origin,
        camera=CameraScene(**spec.camera.model_dump(), reach_m=state.camera.reach_m),
        vehicles=spec.vehicles,
        robots=spec.robots,
        min_separation_m=spec.min_separation_m,
        auto_dispatch=spec.auto_dispatch,
        buildings=spec.buildings,
        heights=heights,
        unknown_height_m=spec.unknown_height_m,
        geofence=spec.geofence,
        candidates=candidates,
        route_history=history,
        latest_seq=spec.latest_seq,
    )
