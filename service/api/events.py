"""``GET /v1/events``: the event stream as a WebSocket (observer role or better).

Browsers cannot set headers on a WebSocket, so the token comes either as a subprotocol,
``bearer.<token>`` (``new WebSocket(url, ["bearer." + token])``; the server selects it), or as
the first message, ``{"token": "..."}``, within :data:`AUTH_TIMEOUT_S` seconds. A token in the
URL (``?token=...``) is refused: URLs end up in access logs and proxies' logs (and the
service's own log lines blank it out, :mod:`service.log_redaction`). The server then sends
``{"type": "hello", ...}`` and one JSON
message per :class:`service.events.Event`. Without a valid token it sends
``{"type": "error", "error": "unauthorized", ...}`` and closes with code 4401 (4403 for a
role that may not read). ``?types=plan,dispatch`` limits the kinds sent.

A slow client does not slow the service: its queue is bounded and its oldest events are
dropped (event ids then skip; ``hello`` and every event carry ``dropped`` counts on request
via the event ids).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from service.auth import ANONYMOUS_OPERATOR, Principal, TokenTable
from service.events import EventBus, EventKind
from service.tokens import Role

router = APIRouter(tags=["events"])

#: Seconds a client has to send its token as the first message.
AUTH_TIMEOUT_S = 5.0
CLOSE_UNAUTHORIZED = 4401
CLOSE_FORBIDDEN = 4403


#: Subprotocol prefix that carries the token.
BEARER_PROTOCOL = "bearer."


def _protocol_token(ws: WebSocket) -> str | None:
    """The token of a ``bearer.<token>`` subprotocol offered by the client, if any."""
    for protocol in ws.scope.get("subprotocols") or ():
        if isinstance(protocol, str) and protocol.startswith(BEARER_PROTOCOL):
            return protocol[len(BEARER_PROTOCOL) :]
    return None


async def _authenticate(ws: WebSocket, token: str | None) -> Principal | None:
    table = ws.app.state.tokens
    assert isinstance(table, TokenTable)
    if token is None:
        if table.allow_anonymous:
            return ANONYMOUS_OPERATOR
        try:
            async with asyncio.timeout(AUTH_TIMEOUT_S):
                text = await ws.receive_text()
        except (TimeoutError, WebSocketDisconnect, KeyError, RuntimeError):
            return None
        try:
            message = json.loads(text)
        except ValueError:
            return None
        token = message.get("token") if isinstance(message, dict) else None
        if not isinstance(token, str):
            return None
    return table.authenticate(token)


async def _refuse(ws: WebSocket, code: int, error: str, reason: str) -> None:
    # a close frame's reason holds at most 123 bytes: the whole reason goes in the message
    short = reason.encode()[:120].decode(errors="ignore")
    with contextlib.suppress(Exception):
        await ws.send_json({"type": "error", "error": error, "reason": reason})
        await ws.close(code=code, reason=short)


@router.websocket("/v1/events")
async def events(ws: WebSocket) -> None:
    """Stream events; see the module docstring for authentication and the message shapes."""
    token = _protocol_token(ws)
    await ws.accept(subprotocol=None if token is None else BEARER_PROTOCOL + token)
    if "token" in ws.query_params:
        await _refuse(
            ws,
            CLOSE_UNAUTHORIZED,
            "unauthorized",
            "a token in the URL is refused (URLs are logged): send it as the first message "
            '{"token": ...} or as the subprotocol "bearer.<token>"',
        )
        return
    principal = await _authenticate(ws, token)
    if principal is None:
        await _refuse(
            ws,
            CLOSE_UNAUTHORIZED,
            "unauthorized",
            'missing or invalid token (a first message {"token": ...} or the subprotocol'
            ' "bearer.<token>")',
        )
        return
    if not principal.role.allows(Role.OBSERVER):  # pragma: no cover - every role reads
        await _refuse(ws, CLOSE_FORBIDDEN, "forbidden", "role may not read events")
        return
    bus = getattr(ws.app.state, "events", None)
    if not isinstance(bus, EventBus):
        await _refuse(ws, 1011, "unavailable", "the event bus is not running")
        return
    kinds: set[EventKind] | None = None
    wanted = ws.query_params.get("types")
    if wanted:
        try:
            kinds = {EventKind(k.strip()) for k in wanted.split(",") if k.strip()}
        except ValueError as exc:
            await _refuse(ws, 1008, "validation_error", f"query.types: {exc}")
            return
    with bus.subscription(kinds=kinds) as sub:
        await ws.send_json(
            {
                "type": "hello",
                "role": principal.role.value,
                "types": sorted(kinds) if kinds else [k.value for k in EventKind],
            }
        )

        async def drain_client() -> None:
            while True:
                message: Any = await ws.receive()
                if message.get("type") == "websocket.disconnect":
                    return

        reader = asyncio.create_task(drain_client())
        try:
            while not reader.done():
                getter = asyncio.ensure_future(sub.get())
                done, _ = await asyncio.wait({getter, reader}, return_when=asyncio.FIRST_COMPLETED)
                if getter not in done:
                    getter.cancel()
                    break
                event = getter.result()
                await ws.send_text(event.model_dump_json())
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            reader.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await reader
