"""The event stream's limits over real WebSockets: slow clients dropped, others unhindered;
the client limit, failed-authentication limit and revoked tokens."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import pytest
import uvicorn
import websockets
from fastapi import FastAPI
from pydantic import SecretStr
from websockets.asyncio.client import ClientConnection
from websockets.exceptions import ConnectionClosed

import service.api.events as events_api
from service.app import create_app
from service.auth import TokenTable
from service.events import EventBus, EventKind
from service.settings import Settings

OPERATOR = "op-7d1c2b9e8f4a6c3d5e0b1a2f"
OBSERVER = "ob-4e8a1c7d2b9f0e6a3c5d8b1f"
TOKENS = f"{OPERATOR}:operator,{OBSERVER}:observer"


@asynccontextmanager
async def _bus(app: FastAPI) -> AsyncIterator[None]:
    # the fleet extension's bus without the fleet: only the test publishes, so every event
    # id is the test's to account for
    app.state.events = EventBus()
    try:
        yield
    finally:
        app.state.events = None


def events_app(settings: Settings) -> FastAPI:
    """The service's app factory with the event stream and a bus, no fleet."""
    return create_app(settings, routers=[events_api.router], extensions=[_bus])


@asynccontextmanager
async def serve(app: FastAPI) -> AsyncIterator[str]:
    """``app`` behind a real uvicorn on a free loopback port; yields ``host:port``."""
    config = uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="on")
    server = uvicorn.Server(config)
    task = asyncio.get_running_loop().create_task(server.serve())
    try:
        end = time.monotonic() + 30.0
        while not server.started:
            assert time.monotonic() < end, "uvicorn did not start"
            assert not task.done(), task
            await asyncio.sleep(0.02)
        port = server.servers[0].sockets[0].getsockname()[1]
        yield f"127.0.0.1:{port}"
    finally:
        server.should_exit = True
        await asyncio.wait_for(task, 30.0)


def bus_of(app: FastAPI) -> EventBus:
    bus = app.state.events
    assert isinstance(bus, EventBus)
    return bus


async def wait_for(predicate: Any, timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < end, f"not within {timeout_s} s: {what}"
        await asyncio.sleep(0.01)


async def open_stream(where: str, token: str = OBSERVER, **kwargs: Any) -> ClientConnection:
    """A stream authenticated by its subprotocol (nothing to send, so a client that never
    reads needs no recv at all)."""
    return await websockets.connect(
        f"ws://{where}/v1/events",
        subprotocols=[f"bearer.{token}"],  # type: ignore[list-item]
        ping_interval=None,
        **kwargs,
    )


async def refusal(ws: ClientConnection) -> tuple[dict[str, Any], int, str]:
    """The error message a closing server sends, its close code and reason."""
    message: dict[str, Any] = {}
    with pytest.raises(ConnectionClosed) as closed:
        while True:
            message = json.loads(await asyncio.wait_for(ws.recv(), 10.0))
    assert closed.value.rcvd is not None, "closed without a close frame"
    return message, closed.value.rcvd.code, closed.value.rcvd.reason


class Reader:
    """Reads a stream as fast as it comes, noting when each event arrived."""

    def __init__(self, ws: ClientConnection) -> None:
        self.ws = ws
        self.hello: dict[str, Any] = {}
        self.ids: list[int] = []
        self.arrived: dict[int, float] = {}
        self.task = asyncio.get_running_loop().create_task(self._run())

    async def _run(self) -> None:
        self.hello = json.loads(await self.ws.recv())
        async for text in self.ws:
            event = json.loads(text)
            self.ids.append(event["id"])
            self.arrived[event["id"]] = time.monotonic()

    async def stop(self) -> None:
        self.task.cancel()
        with contextlib.suppress(asyncio.CancelledError, ConnectionClosed):
            await self.task
        await self.ws.close()


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(db_path=tmp_path / "pg.db", tokens=SecretStr(TOKENS))


@pytest.mark.parametrize("cause", ["queue_overflow", "send_timeout"])
async def test_a_client_that_never_reads_is_dropped_and_the_others_get_everything(
    settings: Settings, monkeypatch: pytest.MonkeyPatch, cause: str
) -> None:
    """A client that stops reading (small receive buffer, no recv) is closed with 4008 and
    the count of events it lost, right after the gap-free prefix it got; three readers
    meanwhile get every event in order, never waiting as long as the stalled send did."""
    stall_s = 3.0
    if cause == "queue_overflow":
        monkeypatch.setattr(events_api, "QUEUE_SIZE", 20)
        monkeypatch.setattr(events_api, "SEND_TIMEOUT_S", 120.0)
    else:
        monkeypatch.setattr(events_api, "QUEUE_SIZE", 100_000)
        monkeypatch.setattr(events_api, "SEND_TIMEOUT_S", stall_s)
    app = events_app(settings)
    async with serve(app) as where:
        bus = bus_of(app)
        readers = [Reader(await open_stream(where)) for _ in range(3)]
        host, port = where.split(":")
        raw = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        # a tiny receive window: the server's buffers fill after a few events
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        raw.setblocking(False)
        await asyncio.get_running_loop().sock_connect(raw, (host, int(port)))
        # max_queue=1 and no compression: the client library stops reading from the socket
        # after one message, and the incompressible events fill the buffers
        slow = await open_stream(where, sock=raw, max_queue=1, compression=None)
        await wait_for(lambda: bus.clients == 4 and all(r.hello for r in readers), 10, "hello")
        published: dict[int, float] = {}
        dropped_after: int | None = None
        started = time.monotonic()
        while dropped_after is None or len(published) < dropped_after + 50:
            assert time.monotonic() - started < 60.0, "the slow client was never dropped"
            for _ in range(3):
                event = bus.publish(EventKind.STATUSTEXT, {"text": os.urandom(2_000).hex()})
                published[event.id] = time.monotonic()
                if dropped_after is None and bus.clients == 3:
                    dropped_after = event.id  # dropped by this very publish (overflow)
            await asyncio.sleep(0.01)
            if dropped_after is None and bus.clients == 3:
                dropped_after = bus.next_id - 1  # dropped between two publishes (timeout)
        stall_ended = time.monotonic()
        if cause == "send_timeout":
            assert stall_ended - started >= stall_s

        # the slow client now reads: a prefix without gaps, then why it was dropped
        hello = json.loads(await asyncio.wait_for(slow.recv(), 10.0))
        assert hello["type"] == "hello"
        got: list[int] = []
        message: dict[str, Any] = {}
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                message = json.loads(await asyncio.wait_for(slow.recv(), 10.0))
                if message["type"] != "error":
                    got.append(message["id"])
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 4008
        undelivered = message["undelivered"]
        assert message["error"] == "too_slow"
        assert closed.value.rcvd.reason == f"too slow: {undelivered} events undelivered"
        assert got == list(range(hello["next_id"], hello["next_id"] + len(got)))
        assert len(got) >= 1 and undelivered >= 1
        assert got[-1] + undelivered == dropped_after  # nothing lost without being counted
        if cause == "queue_overflow":
            assert undelivered == 20 + 2  # the queue, the one in the blocked send, the next

        last = max(published)
        await wait_for(lambda: all(r.ids and r.ids[-1] == last for r in readers), 20, "all")
        for r in readers:
            first = r.hello["next_id"]
            assert r.ids == list(range(first, last + 1))
            worst = max(r.arrived[i] - published[i] for i in r.ids)
            assert worst < stall_s, f"a reader waited {worst:.1f} s for an event"
        assert bus.clients == 3
        for r in readers:
            await r.stop()
        await slow.close()


async def test_past_max_event_clients_a_stream_is_refused_with_1013(tmp_path: Path) -> None:
    """With ``max_event_clients`` = 3 the fourth stream gets an error naming the limit and
    1013; unauthenticated sockets take no place, and a place freed is taken again."""
    settings = Settings(db_path=tmp_path / "pg.db", tokens=SecretStr(TOKENS), max_event_clients=3)
    app = events_app(settings)
    async with serve(app) as where:
        waiting = await websockets.connect(f"ws://{where}/v1/events")  # no token yet
        streams = [await open_stream(where) for _ in range(3)]
        for ws in streams:
            assert json.loads(await asyncio.wait_for(ws.recv(), 10.0))["type"] == "hello"
        extra = await open_stream(where, token=OPERATOR)
        message, code, reason = await refusal(extra)
        assert code == 1013
        assert message["error"] == "too_many_clients" and message["limit"] == 3
        assert "3 clients" in message["reason"] and "max_event_clients" in message["reason"]
        assert reason.startswith("the event stream serves at most 3 clients")
        await streams.pop().close()
        await wait_for(lambda: bus_of(app).clients == 2, 10, "a place freed")
        again = await open_stream(where)
        assert json.loads(await asyncio.wait_for(again.recv(), 10.0))["type"] == "hello"
        for ws in [*streams, again, waiting]:
            await ws.close()


async def test_failed_stream_authentications_are_rate_limited_per_address(
    tmp_path: Path,
) -> None:
    """Wrong tokens count against the address in the app's limiter (shared with HTTP);
    past the allowance even a valid token gets 4429 with the seconds to wait."""
    settings = Settings(
        db_path=tmp_path / "pg.db",
        tokens=SecretStr(TOKENS),
        auth_failures_allowed=3,
        auth_failure_window_s=60.0,
    )
    app = events_app(settings)
    async with serve(app) as where:
        for attempt in range(3):
            async with websockets.connect(f"ws://{where}/v1/events") as ws:
                first = json.dumps({"token": f"wrong-{attempt}-0123456789abcdef"})
                await ws.send(first if attempt else "not json")
                message, code, _ = await refusal(ws)
                assert (message["error"], code) == ("unauthorized", 4401)
        assert app.state.auth_limiter.retry_after("127.0.0.1") is not None
        for ws in (
            await open_stream(where),  # a valid token by subprotocol
            await websockets.connect(f"ws://{where}/v1/events"),  # or to come in a message
        ):
            message, code, reason = await refusal(ws)
            assert code == 4429 and message["error"] == "too_many_requests"
            assert 1 <= message["retry_after_s"] <= 60
            assert f"try again in {message['retry_after_s']} s" in message["reason"]
            assert "too many failed authentications from 127.0.0.1" in reason


async def test_a_client_that_sends_no_token_is_not_counted_as_a_failure(
    settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A socket that never presents a token is refused (4401) without counting against its
    address: only a wrong or malformed token is a failed authentication."""
    monkeypatch.setattr(events_api, "AUTH_TIMEOUT_S", 0.3)
    app = events_app(settings.model_copy(update={"auth_failures_allowed": 2}))
    async with serve(app) as where:
        for _ in range(3):
            async with websockets.connect(f"ws://{where}/v1/events") as ws:
                _, code, _ = await refusal(ws)
                assert code == 4401
        assert app.state.auth_limiter.retry_after("127.0.0.1") is None
        assert len(app.state.auth_limiter) == 0


async def test_a_revoked_token_closes_its_stream_with_4401(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """Once a reload of the tokens file leaves the observer's token out, its stream is
    closed with 4401 "token revoked" within a few re-check intervals, logged with the
    token's name (never the token); the operator's stream goes on."""
    monkeypatch.setattr(events_api, "REAUTH_INTERVAL_S", 0.5)
    caplog.set_level("WARNING", logger="service.api.events")
    tokens = tmp_path / "tokens.txt"
    tokens.write_text(f"{OPERATOR} operator control\n{OBSERVER} observer screen\n")
    app = events_app(Settings(db_path=tmp_path / "pg.db", tokens_file=tokens))
    async with serve(app) as where:
        watcher = Reader(await open_stream(where, token=OPERATOR))
        revoked = await open_stream(where, token=OBSERVER)
        assert json.loads(await asyncio.wait_for(revoked.recv(), 10.0))["role"] == "observer"
        await wait_for(lambda: bool(watcher.hello), 10, "hello")
        bus = bus_of(app)
        bus.publish(EventKind.HEALTH, {"n": 1})
        assert json.loads(await asyncio.wait_for(revoked.recv(), 10.0))["data"] == {"n": 1}
        tokens.write_text(f"{OPERATOR} operator control\n")
        table = app.state.tokens
        assert isinstance(table, TokenTable)
        table.reload()  # what SIGHUP or the file watcher does, in place
        started = time.monotonic()
        message, code, reason = await refusal(revoked)
        assert time.monotonic() - started < 10.0
        assert (code, reason) == (4401, "token revoked")
        assert message["error"] == "unauthorized"
        after = bus.publish(EventKind.HEALTH, {"n": 2})
        await wait_for(lambda: after.id in watcher.ids, 10, "the operator's stream goes on")
        assert bus.clients == 1
        await watcher.stop()
    closes = [r.getMessage() for r in caplog.records if "closed with 4401" in r.getMessage()]
    assert closes == ["event client 127.0.0.1 (screen) closed with 4401: token revoked"]
    assert OBSERVER not in caplog.text
