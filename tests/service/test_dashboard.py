"""The dashboard's files, settings and scene over HTTP, without a browser: content types, no
external URL in the shipped page, the vendored map library as recorded, path traversal refused,
the Content-Security-Policy and ``GET /v1/dashboard/config`` with and without a basemap, and
``GET /v1/missions/{id}/scene``."""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import AsyncIterator
from importlib import resources
from pathlib import Path

import httpx
import pytest
from pydantic import SecretStr, ValidationError

from planner.scenarios import report_city
from service.api import dashboard, plans
from service.app import create_app
from service.assembly import build_app
from service.fleet_link import FleetOptions
from service.scenario_geojson import scenario_mission_body, scenario_route_bodies
from service.settings import Settings

OPERATOR = "op-7d1c2b9e8f4a6c3d5e0b1a2f"
OBSERVER = "ob-4e8a1c7d2b9f0e6a3c5d8b1f"
STATIC = Path(str(resources.files("service").joinpath("static")))
VENDOR = STATIC / "vendor"
JS = "text/javascript; charset=utf-8"
#: XML namespace names: identifiers that look like URLs, never fetched.
NAMESPACES = ("http://www.w3.org/2000/svg",)
TILES = "http://127.0.0.1:9/tiles/{z}/{x}/{y}.png"


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(
        db_path=tmp_path / "pg.db",
        tokens=SecretStr(f"{OPERATOR}:operator,{OBSERVER}:observer"),
    )


@pytest.fixture
async def client(settings: Settings) -> AsyncIterator[httpx.AsyncClient]:
    """The production app (no fleet file: an empty fleet), its static routes."""
    app = build_app(settings, fleet_options=FleetOptions(connect_timeout_s=1.0))
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
        yield c


def _strip_comments(text: str, suffix: str) -> str:
    if suffix == ".html":
        return re.sub(r"<!--.*?-->", "", text, flags=re.S)
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    if suffix == ".js":  # line comments: "//" then a space (a URL's "//" has none)
        text = re.sub(r"(?m)(?:^|\s)// .*$", "", text)
    return text


async def test_page_and_modules_are_served_with_their_content_types(
    client: httpx.AsyncClient,
) -> None:
    """``/`` is the HTML page; every module it loads (and those modules' imports) and the
    stylesheet come from ``/static`` with JavaScript / CSS content types, without a token."""
    r = await client.get("/")
    assert r.status_code == 200
    assert r.headers["content-type"] == "text/html; charset=utf-8"
    page = r.text
    scripts = re.findall(r'<script type="module" src="([^"]+)"', page)
    classic = re.findall(r'<script src="([^"]+)"', page)
    styles = re.findall(r'<link rel="stylesheet" href="([^"]+)"', page)
    assert scripts == ["/static/app.js"]
    assert classic == ["/static/vendor/leaflet/leaflet.js"]
    assert styles == ["/static/vendor/leaflet/leaflet.css", "/static/style.css"]
    for path in styles:
        r = await client.get(path)
        assert r.status_code == 200 and r.headers["content-type"] == "text/css; charset=utf-8"
        for image in re.findall(r"url\(([\w./-]+\.png)\)", r.text):  # Leaflet's images
            folder = path.rsplit("/", 1)[0]
            assert (await client.get(f"{folder}/{image}")).headers["content-type"] == "image/png"
    r = await client.get(classic[0])
    assert r.status_code == 200 and r.headers["content-type"] == JS
    seen: set[str] = set()
    todo = list(scripts)
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        r = await client.get(path)
        assert r.status_code == 200, path
        assert r.headers["content-type"] == JS, path
        for name in re.findall(r'from "\./([\w.-]+\.js)"', r.text):
            todo.append(f"/static/{name}")
    assert {"/static/app.js", "/static/api.js", "/static/map.js", "/static/panel.js"} <= seen


@pytest.mark.parametrize(
    "path",
    [
        "/static/../pyproject.toml",
        "/static/%2e%2e/assembly.py",
        "/static/..%2fassembly.py",
        "/static/nope.js",
        "/static/",
        "/static/.hidden.js",
        "/static/app.js/x",
        "/static/index",
    ],
)
async def test_only_the_shipped_files_are_served(client: httpx.AsyncClient, path: str) -> None:
    """Anything but a file of ``service/static`` with a known type is a 404."""
    r = await client.get(path)
    assert r.status_code == 404, (path, r.text[:200])


def test_the_page_loads_nothing_from_another_origin() -> None:
    """No ``http://`` / ``https://`` (nor protocol-relative ``//host``) outside comments, XML
    namespace names and licence files in any of the dashboard's own files: no tiles, no CDN,
    no fonts from the internet. (The vendored library names URLs in its messages; the
    browser test checks that the page requests nothing from another origin.)"""
    files = [p for p in STATIC.rglob("*") if p.is_file() and VENDOR not in p.parents]
    assert {p.name for p in files} >= {"index.html", "app.js", "style.css"}
    for path in files:
        if "licen" in path.name.lower() or path.name.lower().startswith("notice"):
            continue
        text = _strip_comments(path.read_text(encoding="utf-8"), path.suffix)
        for name in NAMESPACES:
            text = text.replace(f'"{name}"', '""')
        assert not re.search(r"https?://", text), f"{path.name} names an external URL"
        assert not re.search(r"""(?:src|href)\s*=\s*["']//""", text), path.name
        assert not re.search(r"""url\(\s*["']?(?:https?:)?//""", text), path.name


def test_the_vendored_library_is_the_recorded_release() -> None:
    """``static/vendor/leaflet`` holds exactly the files its README lists, with those
    checksums, and the library's licence."""
    folder = VENDOR / "leaflet"
    readme = (folder / "README.txt").read_text(encoding="utf-8")
    assert "Leaflet 1.9.4" in readme
    recorded = dict(
        (name, digest) for digest, name in re.findall(r"^([0-9a-f]{64})  (\S+)$", readme, re.M)
    )
    present = {
        p.relative_to(folder).as_posix()
        for p in folder.rglob("*")
        if p.is_file() and p.name not in ("README.txt", "LICENSE.txt")
    }
    assert present == set(recorded) and "leaflet.js" in present
    for name, digest in recorded.items():
        assert hashlib.sha256((folder / name).read_bytes()).hexdigest() == digest, name
    assert "BSD 2-Clause" in (folder / "LICENSE.txt").read_text(encoding="utf-8")


async def test_without_a_basemap_the_page_may_load_nothing_else(
    client: httpx.AsyncClient,
) -> None:
    """By default the page's Content-Security-Policy allows only the service itself (and
    ``data:`` images), and the dashboard's config says there is no basemap."""
    r = await client.get("/")
    csp = r.headers["content-security-policy"]
    assert "img-src 'self' data:;" in csp and "default-src 'self'" in csp
    assert not re.search(r"https?:", csp)
    assert (await client.get("/v1/dashboard/config")).status_code == 401
    r = await client.get("/v1/dashboard/config", headers={"Authorization": f"Bearer {OBSERVER}"})
    assert r.status_code == 200 and r.json() == {"basemap": None}


@pytest.mark.parametrize(
    ("template", "source"),
    [
        (TILES, "http://127.0.0.1:9"),
        ("https://{s}.tile.example.org/{z}/{x}/{y}{r}.png", "https://*.tile.example.org"),
        ("https://tiles.example.org/v1/{z}/{x}/{y}.png?key=abc", "https://tiles.example.org"),
    ],
)
async def test_a_basemap_is_given_to_signed_in_viewers_and_allowed_by_the_policy(
    tmp_path: Path, template: str, source: str
) -> None:
    """``PARADEGUARD_BASEMAP_URL``: the config names the template, its attribution and top
    zoom (to a token only: a template may carry the provider's key), and the page's policy
    lets images come from that tile server and nowhere else."""
    settings = Settings(
        db_path=tmp_path / "pg.db",
        tokens=SecretStr(f"{OPERATOR}:operator,{OBSERVER}:observer"),
        basemap_url=template,
        basemap_attribution="© OpenStreetMap contributors",
        basemap_max_zoom=18,
    )
    app = build_app(settings, fleet_options=FleetOptions(connect_timeout_s=1.0))
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
        csp = (await c.get("/")).headers["content-security-policy"]
        assert f"img-src 'self' data: {source};" in csp
        assert (await c.get("/v1/dashboard/config")).status_code == 401
        r = await c.get("/v1/dashboard/config", headers={"Authorization": f"Bearer {OBSERVER}"})
    assert r.json() == {
        "basemap": {"url": template, "attribution": "© OpenStreetMap contributors", "max_zoom": 18}
    }


@pytest.mark.parametrize(
    ("template", "reason"),
    [
        ("ftp://tiles.example.org/{z}/{x}/{y}.png", "not an http(s) URL"),
        ("https://tiles.example.org/{z}/{x}.png", "needs {y}"),
        ("https://tiles.example.org/{z}/{x}/{y}.png?style={style}", "unknown placeholders"),
        ("https://tiles.{s}.example.org/{z}/{x}/{y}.png", "host's first label"),
    ],
)
def test_a_bad_tile_template_is_refused_at_startup(template: str, reason: str) -> None:
    with pytest.raises(ValidationError, match=re.escape(reason)):
        Settings(insecure_dev=True, basemap_url=template, basemap_attribution="x")


def test_a_basemap_needs_its_attribution() -> None:
    with pytest.raises(ValidationError, match="attribution"):
        Settings(insecure_dev=True, basemap_url=TILES)
    assert Settings(insecure_dev=True, basemap_url="  ").basemap_url is None


async def test_scene_has_the_mission_geometry_and_route_so_far(settings: Settings) -> None:
    """The scene: buildings and geofence as stored, n candidates in lon/lat inside the
    geofence's box, the camera's horizontal reach, and one LineString per route update;
    401 without a token, readable by an observer."""
    scenario = report_city()
    app = create_app(settings, routers=[plans.router, dashboard.router])
    body = scenario_mission_body(scenario, vehicles=["d1", "d2", "d3"], robots=3, candidates=64)
    op = {"Authorization": f"Bearer {OPERATOR}"}
    ob = {"Authorization": f"Bearer {OBSERVER}"}
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            r = await c.post("/v1/missions", json=body, headers=op)
            assert r.status_code == 201, r.text
            mid = r.json()["id"]
            assert (await c.get(f"/v1/missions/{mid}/scene")).status_code == 401
            assert (await c.get("/v1/missions/99/scene", headers=ob)).status_code == 404
            r = await c.get(f"/v1/missions/{mid}/scene", headers=ob)
            assert r.status_code == 200, r.text
            scene = r.json()
            assert scene["mission"] == mid and scene["vehicles"] == ["d1", "d2", "d3"]
            assert len(scene["buildings"]["features"]) == len(scenario.buildings)
            assert scene["heights"] == [b.height_m for b in scenario.buildings]
            assert scene["unknown_height_m"] is None
            assert scene["geofence"]["coordinates"] == body["geofence"]["coordinates"]
            assert len(scene["candidates"]) == 64
            ring = body["geofence"]["coordinates"][0]
            lons, lats = [p[0] for p in ring], [p[1] for p in ring]
            for lon, lat in scene["candidates"]:
                assert min(lons) <= lon <= max(lons) and min(lats) <= lat <= max(lats)
            assert math.isclose(scene["camera"]["reach_m"], math.sqrt(150.0**2 - 30.0**2))
            assert scene["route_history"] == [] and scene["latest_seq"] is None
            routes = scenario_route_bodies(scenario, steps=[0, 1])
            for route in routes:
                r = await c.post(f"/v1/missions/{mid}/route", json=route, headers=op)
                assert r.status_code == 200, r.text
            scene = (await c.get(f"/v1/missions/{mid}/scene", headers=ob)).json()
            assert scene["latest_seq"] == routes[-1]["properties"]["seq"]
            assert len(scene["route_history"]) == 2
            for line, route in zip(scene["route_history"], routes, strict=True):
                for got, sent in zip(line, route["geometry"]["coordinates"], strict=True):
                    assert got == pytest.approx(sent[:2], abs=1e-12)


async def test_scene_heights_are_each_buildings_own(settings: Settings) -> None:
    """``heights``: a building's own height whatever tag gives it (``height`` with a unit,
    ``building:levels`` x the mission's storey height), ``null`` when it has none -- also when
    the mission assumes one for such buildings (``unknown_height_m``, given beside it)."""
    scenario = report_city()
    app = create_app(settings, routers=[plans.router, dashboard.router])
    body = scenario_mission_body(
        scenario,
        vehicles=["d1"],
        robots=1,
        candidates=16,
        unknown_height_m=12.0,
        storey_height_m=3.5,
    )
    features = body["buildings"]["features"]
    features[0]["properties"] = {"height": "40 ft"}
    features[1]["properties"] = {"building:levels": "4"}
    features[2]["properties"] = {"name": "no height"}
    op = {"Authorization": f"Bearer {OPERATOR}"}
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            r = await c.post("/v1/missions", json=body, headers=op)
            assert r.status_code == 201, r.text
            scene = (await c.get(f"/v1/missions/{r.json()['id']}/scene", headers=op)).json()
    assert scene["heights"][:3] == [pytest.approx(40 * 0.3048), 14.0, None]
    assert scene["heights"][3:] == [b.height_m for b in scenario.buildings[3:]]
    assert scene["unknown_height_m"] == 12.0
