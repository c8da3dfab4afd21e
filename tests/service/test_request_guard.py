"""The request edge: authentication from the headers before the body, bounded bodies, 429 for
guessing clients, 503 past the in-flight limit, and an audit line per mutating request.

The body tests talk raw HTTP/1.1 to a real uvicorn on loopback, so "answered before the body
was read" is checked the only way it can be: the client never sends the body it declared.
"""

from __future__ import annotations

import asyncio
import json
import logging
import resource
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
from pydantic import SecretStr

from service.app import create_app
from service.geojson_schemas import MAX_BUILDING_VERTICES, MAX_BUILDINGS
from service.settings import Settings
from tests.service.conftest import OBSERVER_TOKEN, OPERATOR_TOKEN
from tests.service.fleet_support import uvicorn_server

DECLARED = 400_000_000  # what the client sent; never sent here


def _settings(tmp_path: Path, **overrides: Any) -> Settings:
    values: dict[str, Any] = {
        "db_path": tmp_path / "guard.db",
        "tokens": SecretStr(f"{OPERATOR_TOKEN}:operator,{OBSERVER_TOKEN}:observer"),
        "max_body_bytes": 64 * 1024,
    }
    values.update(overrides)
    return Settings(**values)


async def _raw_post(
    address: str, headers: dict[str, str], first_body: bytes, *, timeout_s: float = 10.0
) -> tuple[int, dict[str, Any]]:
    """POST with the given headers and only ``first_body`` of the body; the answer."""
    host, port = address.split(":")
    reader, writer = await asyncio.open_connection(host, int(port))
    try:
        lines = ["POST /v1/missions HTTP/1.1", f"Host: {address}"]
        lines += [f"{k}: {v}" for k, v in headers.items()]
        writer.write(("\r\n".join(lines) + "\r\n\r\n").encode() + first_body)
        await writer.drain()
        return await _read_response(reader, timeout_s)
    finally:
        writer.close()


async def _read_response(
    reader: asyncio.StreamReader, timeout_s: float
) -> tuple[int, dict[str, Any]]:
    async with asyncio.timeout(timeout_s):
        head = await reader.readuntil(b"\r\n\r\n")
        status = int(head.split(b" ", 2)[1])
        length = 0
        for line in head.split(b"\r\n"):
            if line.lower().startswith(b"content-length:"):
                length = int(line.split(b":", 1)[1])
        body = await reader.readexactly(length)
    return status, json.loads(body)


@pytest.fixture
async def live(tmp_path: Path) -> AsyncIterator[str]:
    async with uvicorn_server(_settings(tmp_path)) as address:
        yield address


async def test_anonymous_huge_body_is_401_before_it_is_read(live: str) -> None:
    """No token, 400 MB declared, 1 KB sent: 401 comes back at once, and the process did not
    grow by what the body would have taken."""
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    headers = {"Content-Type": "application/json", "Content-Length": str(DECLARED)}
    status, body = await _raw_post(live, headers, b"{" * 1024)
    assert status == 401
    assert body["error"] == "unauthorized"
    assert body["detail"][0]["field"] == "header.Authorization"
    # a bad token: the same, before the body
    headers["Authorization"] = "Bearer not-a-token-of-this-service"
    status, body = await _raw_post(live, headers, b"{" * 1024)
    assert status == 401 and body["detail"][0]["reason"] == "invalid bearer token"
    grown_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    assert grown_kib < 50 * 1024


async def test_observer_cannot_make_it_read_a_body(live: str) -> None:
    headers = {
        "Authorization": f"Bearer {OBSERVER_TOKEN}",
        "Content-Type": "application/json",
        "Content-Length": str(DECLARED),
    }
    status, body = await _raw_post(live, headers, b"")
    assert status == 403
    assert "operator required" in body["detail"][0]["reason"]


async def test_declared_length_past_the_limit_is_413_at_once(live: str) -> None:
    headers = {
        "Authorization": f"Bearer {OPERATOR_TOKEN}",
        "Content-Type": "application/json",
        "Content-Length": str(DECLARED),
    }
    status, body = await _raw_post(live, headers, b"")
    assert status == 413
    assert body["error"] == "payload_too_large"
    assert body["detail"][0]["field"] == "body"
    assert str(64 * 1024) in body["detail"][0]["reason"]


async def test_chunked_body_is_cut_off_at_the_limit(live: str) -> None:
    """No Content-Length: the body is counted as it streams in and refused past the limit,
    long before the 400 MB the client would send."""
    host, port = live.split(":")
    reader, writer = await asyncio.open_connection(host, int(port))
    head = (
        f"POST /v1/missions HTTP/1.1\r\nHost: {live}\r\nAuthorization: Bearer {OPERATOR_TOKEN}\r\n"
        "Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n"
    )
    writer.write(head.encode())
    chunk = b"[" * 16_384
    framed = f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n"
    sent = 0
    answer: asyncio.Task[tuple[int, dict[str, Any]]] = asyncio.ensure_future(
        _read_response(reader, 20.0)
    )
    try:
        while not answer.done() and sent < DECLARED:
            writer.write(framed)
            sent += len(chunk)
            try:
                await asyncio.wait_for(writer.drain(), 5.0)
            except (ConnectionError, TimeoutError):
                break
            await asyncio.sleep(0)
        status, body = await answer
    finally:
        writer.close()
    assert status == 413
    assert body["error"] == "payload_too_large"
    assert sent < 64 * 1024 * 1024  # kernel buffers take some; nowhere near the 400 MB


async def test_a_body_under_the_limit_reaches_validation(live: str) -> None:
    """The limit is the body's size, not a guess: just under it, the request is parsed (and
    refused for what it says)."""
    payload = json.dumps({"name": "x" * (60 * 1024)}).encode()
    assert len(payload) < 64 * 1024
    headers = {
        "Authorization": f"Bearer {OPERATOR_TOKEN}",
        "Content-Type": "application/json",
        "Content-Length": str(len(payload)),
    }
    status, body = await _raw_post(live, headers, payload)
    assert status == 422
    assert body["error"] == "validation_error"


def test_the_largest_mission_the_api_accepts_fits_the_default_limit() -> None:
    """MAX_BUILDINGS features with MAX_BUILDING_VERTICES vertices in all, written like
    ``paradeguard buildings`` writes them (full-precision coordinates, OSM properties), plus
    the longest planned route and fence: under the default body limit, with room."""
    per_ring = MAX_BUILDING_VERTICES // MAX_BUILDINGS
    lon, lat = 11.575_512_345_678_9, 48.137_212_345_678_9
    features = []
    for i in range(MAX_BUILDINGS):
        ring = [[lon + i * 1e-5 + k * 1.1e-6, lat + k * 1.3e-6] for k in range(per_ring - 1)]
        features.append(
            {
                "type": "Feature",
                "properties": {
                    "height": 21.5,
                    "height_source": "levels",
                    "osm_id": f"way/{400_000_000 + i}",
                    "part": False,
                    "name": "Neues Rathaus, Ostflügel",
                },
                "geometry": {"type": "Polygon", "coordinates": [[*ring, ring[0]]]},
            }
        )
    line = [[lon + k * 1.7e-6, lat - k * 1.1e-6] for k in range(10_000)]
    body = {
        "name": "largest",
        "origin": {"lat": lat, "lon": lon, "ground_alt_amsl_m": 519.0},
        "buildings": {"type": "FeatureCollection", "features": features},
        "planned_route": {"type": "LineString", "coordinates": line},
        "geofence": {"type": "Polygon", "coordinates": [line[:1999] + line[:1]]},
    }
    size = len(json.dumps(body, ensure_ascii=False, separators=(",", ":")).encode())
    default = Settings.model_fields["max_body_bytes"].default
    assert 4_000_000 < size < 0.8 * default, (size, default)


# -- failed authentication, in flight, audit ---------------------------------------------


def _client(app: Any, address: str) -> httpx.AsyncClient:
    transport = httpx.ASGITransport(app=app, client=(address, 40_000))
    return httpx.AsyncClient(transport=transport, base_url="http://test")


async def test_guessing_clients_get_429_and_others_do_not(tmp_path: Path) -> None:
    settings = _settings(tmp_path, auth_failures_allowed=5, auth_failure_window_s=0.6)
    app = create_app(settings)
    bad = {"Authorization": "Bearer guess-guess-guess-guess"}
    good = {"Authorization": f"Bearer {OPERATOR_TOKEN}"}
    async with (
        app.router.lifespan_context(app),
        _client(app, "10.0.0.7") as guesser,
        _client(app, "10.0.0.8") as other,
    ):
        for _ in range(5):
            assert (await guesser.get("/v1/missions", headers=bad)).status_code == 401
        blocked = await guesser.get("/v1/missions", headers=bad)
        assert blocked.status_code == 429
        assert blocked.json()["error"] == "too_many_requests"
        assert int(blocked.headers["Retry-After"]) >= 1
        assert "10.0.0.7" in blocked.json()["detail"][0]["reason"]
        # blocked whatever it presents: a right guess is not told apart from a wrong one
        assert (await guesser.get("/v1/missions", headers=good)).status_code == 429
        # another address is not affected
        assert (await other.get("/v1/missions", headers=good)).status_code == 200
        await asyncio.sleep(0.7)  # the window passes
        assert (await guesser.get("/v1/missions", headers=good)).status_code == 200
        metrics = (await other.get("/metrics")).text
    assert 'paradeguard_auth_failures_total{reason="invalid"} 5' in metrics
    assert 'paradeguard_auth_failures_total{reason="rate_limited"} 2' in metrics


async def test_requests_past_the_in_flight_limit_are_503(
    tmp_path: Path, mission_body: Callable[..., dict[str, Any]]
) -> None:
    """Two requests at once with a limit of one: the second is refused at once, with a body
    naming the limit, while the first completes."""
    app = create_app(_settings(tmp_path, max_requests_in_flight=1, max_body_bytes=1024 * 1024))
    op = {"Authorization": f"Bearer {OPERATOR_TOKEN}"}
    async with app.router.lifespan_context(app), _client(app, "10.0.0.9") as client:
        slow = asyncio.ensure_future(client.post("/v1/missions", json=mission_body(), headers=op))
        await asyncio.sleep(0)  # the creation (planning state) is under way
        busy = await client.get("/v1/missions", headers=op)
        created = await slow
    assert created.status_code == 201
    assert busy.status_code == 503
    assert busy.json()["error"] == "unavailable"
    assert "MAX_REQUESTS_IN_FLIGHT" in busy.json()["detail"][0]["reason"]
    assert busy.headers["Retry-After"] == "1"


async def test_every_mutating_request_has_an_audit_line_without_the_token(
    tmp_path: Path, mission_body: Callable[..., dict[str, Any]], caplog: pytest.LogCaptureFixture
) -> None:
    app = create_app(_settings(tmp_path, max_body_bytes=1024 * 1024))
    op = {"Authorization": f"Bearer {OPERATOR_TOKEN}"}
    ob = {"Authorization": f"Bearer {OBSERVER_TOKEN}"}
    with caplog.at_level(logging.INFO, logger="service.audit"):
        async with app.router.lifespan_context(app), _client(app, "10.0.0.10") as client:
            created = await client.post("/v1/missions", json=mission_body(), headers=op)
            refused = await client.post("/v1/missions", json=mission_body(), headers=ob)
            await client.get("/v1/missions", headers=op)  # a read: no audit line
    assert created.status_code == 201 and refused.status_code == 403
    lines = [r.getMessage() for r in caplog.records if r.name == "service.audit"]
    assert len(lines) == 2, lines
    assert lines[0].startswith("POST /v1/missions -> 201 by ")
    assert "(operator) from 10.0.0.10" in lines[0]
    assert lines[1].startswith("POST /v1/missions -> 403 refused from 10.0.0.10")
    for line in lines:
        assert OPERATOR_TOKEN not in line and OBSERVER_TOKEN not in line
