"""Tests of the app factory: healthz, metrics, error bodies, fresh apps, missions persistence."""

from __future__ import annotations

import re
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Annotated, Any

import httpx
import pytest
from fastapi import APIRouter, FastAPI, Query

from service.app import create_app
from service.errors import FieldError
from service.metrics import CONTENT_TYPE, METRICS, Metrics
from service.settings import Settings
from service.store import SCHEMA_VERSION

SAMPLE = re.compile(r'^([a-z_]+)(\{[a-z_]+="[^"]*"(,[a-z_]+="[^"]*")*\})? [0-9.e+-]+$')


def _sample(text: str, name: str, **labels: str) -> float:
    """The value of one sample in a Prometheus exposition (0 if absent)."""
    want = ",".join(f'{k}="{v}"' for k, v in sorted(labels.items()))
    for line in text.splitlines():
        if line.startswith(f"{name}{{{want}}} ") or (not labels and line.startswith(f"{name} ")):
            return float(line.rsplit(" ", 1)[1])
    return 0.0


async def test_healthz(client: httpx.AsyncClient) -> None:
    """/healthz answers without a token, with the version and the database schema version."""
    response = await client.get("/healthz")
    assert response.status_code == 200
    body = response.json()
    assert body["status"] == "ok" and body["schema_version"] == SCHEMA_VERSION
    assert body["version"]


async def test_metrics_exposition(
    client: httpx.AsyncClient,
    operator: dict[str, str],
    mission_body: Callable[..., dict[str, Any]],
) -> None:
    """/metrics is Prometheus text; request counters count by route template and status."""
    first = await client.get("/metrics")
    assert first.status_code == 200
    assert first.headers["content-type"] == CONTENT_TYPE
    for spec in METRICS:
        assert f"# TYPE {spec.name} {spec.kind}" in first.text
    for line in first.text.splitlines():
        assert line.startswith("# ") or SAMPLE.match(line), line
    for _ in range(2):
        await client.post("/v1/missions", json=mission_body(), headers=operator)
    await client.get("/v1/missions/999", headers=operator)
    await client.get("/no/such/path")
    text = (await client.get("/metrics")).text
    name = "paradeguard_http_requests_total"
    assert _sample(text, name, method="POST", route="/v1/missions", status="201") == 2
    assert _sample(text, name, method="GET", route="/v1/missions/{mission_id}", status="404") == 1
    assert _sample(text, name, method="GET", route="unmatched", status="404") == 1
    assert _sample(text, name, method="GET", route="/metrics", status="200") == 1
    duration = "paradeguard_http_request_duration_seconds_count"
    assert _sample(text, duration, method="POST", route="/v1/missions") == 2


def test_metrics_registry_rules() -> None:
    """Counters only go up, undeclared names are refused, label values are escaped."""
    metrics = Metrics()
    metrics.inc("paradeguard_plans_total", trigger='vehicle "d1"\nlost')
    metrics.inc("paradeguard_plans_total", 2, trigger='vehicle "d1"\nlost')
    assert metrics.value("paradeguard_plans_total", trigger='vehicle "d1"\nlost') == 3
    assert 'trigger="vehicle \\"d1\\"\\nlost"} 3' in metrics.render()
    with pytest.raises(ValueError):
        metrics.inc("paradeguard_plans_total", -1)
    with pytest.raises(KeyError):
        metrics.inc("paradeguard_nope_total")
    with pytest.raises(KeyError):
        metrics.observe("paradeguard_plans_total", 1.0)


async def test_each_app_is_fresh(settings: Settings, tmp_path: Any) -> None:
    """Two apps from create_app share no metrics or store: nothing is built at import time."""
    other = Settings(db_path=tmp_path / "other.db", tokens=settings.tokens)
    a, b = create_app(settings), create_app(other)
    assert a.state.metrics is not b.state.metrics
    async with a.router.lifespan_context(a), b.router.lifespan_context(b):
        assert a.state.store is not b.state.store
        assert a.state.store.path != b.state.store.path
        transport = httpx.ASGITransport(app=a)
        async with httpx.AsyncClient(transport=transport, base_url="http://a") as c:
            await c.get("/healthz")
        assert (
            a.state.metrics.value(
                "paradeguard_http_requests_total", method="GET", route="/healthz", status="200"
            )
            == 1
        )
        assert (
            b.state.metrics.value(
                "paradeguard_http_requests_total", method="GET", route="/healthz", status="200"
            )
            == 0
        )
    assert a.state.store is None  # closed and dropped at shutdown


def _raising_router() -> APIRouter:
    router = APIRouter(prefix="/v1/test")

    @router.get("/field-error")
    def field_error(x: Annotated[int, Query()] = 0) -> dict[str, str]:
        raise FieldError("query.x", "x is odd")

    @router.get("/value-error")
    def value_error() -> dict[str, str]:
        raise ValueError("plain value error")

    @router.get("/boom")
    def boom() -> dict[str, str]:
        raise RuntimeError("secret internals")

    return router


@pytest.mark.parametrize(
    ("path", "status", "error", "field", "reason"),
    [
        ("/v1/test/field-error", 422, "validation_error", "query.x", "x is odd"),
        ("/v1/test/value-error", 422, "validation_error", "body", "plain value error"),
        ("/v1/test/field-error?x=abc", 422, "validation_error", "query.x", "valid integer"),
        ("/v1/test/boom", 500, "internal_error", "", "RuntimeError"),
        ("/v1/nowhere", 404, "not_found", "path", "Not Found"),
    ],
)
async def test_errors_become_error_bodies(
    settings: Settings, path: str, status: int, error: str, field: str, reason: str
) -> None:
    """FieldError/ValueError -> 422 naming the field; unknown path 404; a crash 500, no leak."""
    app = create_app(settings, routers=[_raising_router()])
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            response = await c.get(path)
    assert response.status_code == status
    body = response.json()
    assert body["error"] == error
    assert body["detail"][0]["field"] == field
    assert reason in body["detail"][0]["reason"]
    assert "secret internals" not in response.text


async def test_method_not_allowed_is_an_error_body(
    client: httpx.AsyncClient, operator: dict[str, str]
) -> None:
    """405 keeps the ErrorBody shape; without a token a mutating method is 401 first (the
    guard answers before routing, so an anonymous client learns nothing of the routes)."""
    response = await client.delete("/healthz", headers=operator)
    assert response.status_code == 405
    assert response.json()["error"] == "method_not_allowed"
    anonymous = await client.delete("/healthz")
    assert anonymous.status_code == 401
    assert anonymous.json()["detail"][0]["field"] == "header.Authorization"


async def test_bad_mission_is_422_and_stores_nothing(
    client: httpx.AsyncClient,
    operator: dict[str, str],
    mission_body: Callable[..., dict[str, Any]],
) -> None:
    """robots > vehicles, malformed JSON, a swapped building: 422 naming the field; no mission."""
    too_many = await client.post("/v1/missions", json=mission_body(robots=5), headers=operator)
    assert too_many.status_code == 422
    assert too_many.json()["detail"][0]["field"] == "body.robots"
    malformed = await client.post(
        "/v1/missions",
        content=b'{"name": "x", ',
        headers={**operator, "content-type": "application/json"},
    )
    assert malformed.status_code == 422
    assert malformed.json()["detail"] == [
        {"field": "body", "reason": malformed.json()["detail"][0]["reason"], "type": "json_invalid"}
    ]
    assert "malformed JSON" in malformed.json()["detail"][0]["reason"]
    body = mission_body()
    ring = body["buildings"]["features"][0]["geometry"]["coordinates"][0]
    body["buildings"]["features"][0]["geometry"]["coordinates"][0] = [[b, a] for a, b in ring]
    swapped = await client.post("/v1/missions", json=body, headers=operator)
    assert swapped.status_code == 422
    detail = swapped.json()["detail"][0]
    assert detail["field"] == "body.buildings.features.0.geometry.coordinates.0.0"
    assert "swapped" in detail["reason"]
    listing = await client.get("/v1/missions", headers=operator)
    assert listing.json()["count"] == 0


async def test_mission_defaults_and_restart(
    settings: Settings,
    operator: dict[str, str],
    mission_body: Callable[..., dict[str, Any]],
) -> None:
    """Created missions get the service's default candidates and survive an app restart."""
    body = mission_body()
    del body["candidates"]

    async def session(run: Callable[[httpx.AsyncClient], Any]) -> Any:
        app = create_app(settings)
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
                return await run(c)

    async def create(c: httpx.AsyncClient) -> dict[str, Any]:
        response = await c.post("/v1/missions", json=body, headers=operator)
        assert response.status_code == 201
        data: dict[str, Any] = response.json()
        return data

    created = await session(create)
    assert created["candidates"] == settings.default_candidates
    assert created["latest_seq"] is None

    async def read(c: httpx.AsyncClient) -> dict[str, Any]:
        response = await c.get(f"/v1/missions/{created['id']}", headers=operator)
        assert response.status_code == 200
        data: dict[str, Any] = response.json()
        return data

    assert await session(read) == created


async def test_openapi_lists_schemas_and_error_bodies(client: httpx.AsyncClient) -> None:
    """The OpenAPI document builds and names the request/response/error models."""
    doc = (await client.get("/openapi.json")).json()
    schemas = doc["components"]["schemas"]
    for name in ("MissionCreate", "MissionPublic", "ErrorBody", "HealthPublic"):
        assert name in schemas
    post = doc["paths"]["/v1/missions"]["post"]
    assert {"201", "401", "403", "422"} <= set(post["responses"])
    assert "401" not in doc["paths"]["/healthz"]["get"]["responses"]
    assert "altitude" in doc["info"]["description"].lower()
    assert doc["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"


async def test_extensions_run_inside_the_store_lifetime(settings: Settings) -> None:
    """Extensions enter after the store opens and exit, in reverse order, before it closes."""
    events: list[str] = []

    def extension(name: str) -> Any:
        @asynccontextmanager
        async def run(app: FastAPI) -> AsyncIterator[None]:
            assert app.state.store is not None
            events.append(f"enter {name}")
            setattr(app.state, name, True)
            yield
            assert app.state.store is not None
            events.append(f"exit {name}")

        return run

    app = create_app(settings, extensions=[extension("fleet"), extension("events")])
    async with app.router.lifespan_context(app):
        assert app.state.fleet and app.state.events
    assert events == ["enter fleet", "enter events", "exit events", "exit fleet"]
    assert app.state.store is None
