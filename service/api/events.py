"""``GET /v1/events``: the event stream as a WebSocket (observer role or better).

Browsers cannot set headers on a WebSocket, so the token comes either as a subprotocol,
``bearer.<token>`` (``new WebSocket(url, ["bearer." + token])``; the server selects it), or as
the first message, ``{"token": "..."}``, within :data:`AUTH_TIMEOUT_S` seconds. A token in the
URL (``?token=...``) is refused: URLs end up in access logs and proxies' logs (and the
service's own log lines blank it out, :mod:`service.log_redaction`). ``?types=plan,dispatch``
limits the kinds sent.

The server then sends ``{"type": "hello", "role", "types", "next_id", "next_type_seq"}`` and
one JSON message per :class:`service.events.Event`. **Every client gets every event, in
order, or is closed**: with all types, event ids increase by exactly one from ``next_id``;
with ``?types=``, ids increase and each type's ``type_seq`` increases by exactly one from
``next_type_seq[type]`` (see :mod:`service.events`). A client that does not keep up is
never skipped ahead: it is closed with 4008, and what it received before is a gap-free
prefix (reconnect and re-read the state, as the dashboard does).

Each client has its own sender, so a client that stops reading (its TCP buffers full, a send
blocked) delays neither the other clients nor the publisher. It is dropped when its queue of
:data:`QUEUE_SIZE` events overflows or one send has been blocked :data:`SEND_TIMEOUT_S`.

Every refusal or close is a JSON message ``{"type": "error", "error", "reason", ...}`` and
then a close code (the close frame's reason is the message's, cut to 120 bytes):

======  =====================  ==========================================================
code    ``error``              when (extra members)
======  =====================  ==========================================================
4401    ``unauthorized``       no valid token: missing, wrong, in the URL; or the stream's
                               token no longer authenticates (``"token revoked"``, checked
                               every :data:`REAUTH_INTERVAL_S` while streaming)
4403    ``forbidden``          the token's role may not read events
4429    ``too_many_requests``  the client address is past its failed-authentication
                               allowance (``retry_after_s``); refused whatever it presents
1013    ``too_many_clients``   ``max_event_clients`` streams are open (``limit``); try again
                               later
4008    ``too_slow``           the client did not keep up (``undelivered``: events it will
                               not get); reason ``"too slow: N events undelivered"``
1008    ``validation_error``   ``?types=`` names an unknown type
1011    ``unavailable``        the event bus is not running
======  =====================  ==========================================================

4008 and not 1008 (policy violation): 1008 already means "fix the request", while a client
that was too slow should simply reconnect. A wrong or malformed token counts against the
address in ``app.state.auth_limiter`` (as on HTTP); no token at all (a timeout, a client
gone) does not. The limit of streams counts authenticated streams only, so clients without
a token cannot take the places of those with one.

A dropped client that never reads may not even get its close frame (the send of it is given
:data:`CLOSE_TIMEOUT_S`); its socket is then left to the server to close once the peer reads
or goes, while its queue and sender are freed at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from service.auth import ANONYMOUS_OPERATOR, Principal, TokenTable
from service.auth_limits import AuthFailureLimiter
from service.events import (
    DEFAULT_QUEUE_SIZE,
    EventBus,
    EventKind,
    SlowSubscriberError,
    Subscription,
    SubscriptionClosedError,
)
from service.settings import Settings
from service.tokens import Role

logger = logging.getLogger(__name__)

router = APIRouter(tags=["events"])

#: Seconds a client has to send its token as the first message.
AUTH_TIMEOUT_S = 5.0
#: Events a client's queue holds; one more and the client is dropped as too slow.
QUEUE_SIZE = DEFAULT_QUEUE_SIZE
#: Seconds one send may stay blocked (the client not reading) before it is dropped.
SEND_TIMEOUT_S = 10.0
#: Seconds given to the error message and close frame of a refusal.
CLOSE_TIMEOUT_S = 5.0
#: Seconds between checks that a streaming client's token still authenticates.
REAUTH_INTERVAL_S = 2.0

CLOSE_UNAUTHORIZED = 4401
CLOSE_FORBIDDEN = 4403
CLOSE_RATE_LIMITED = 4429
CLOSE_TOO_SLOW = 4008
CLOSE_TRY_AGAIN_LATER = 1013
CLOSE_POLICY = 1008
CLOSE_INTERNAL = 1011

#: Subprotocol prefix that carries the token.
BEARER_PROTOCOL = "bearer."


@dataclass(frozen=True)
class _Close:
    """Why the server ends a stream: the error message and the close code."""

    code: int
    error: str
    reason: str
    extra: dict[str, Any] = field(default_factory=dict)


_UNAUTHORIZED = _Close(
    CLOSE_UNAUTHORIZED,
    "unauthorized",
    'missing or invalid token (a first message {"token": ...} or the subprotocol "bearer.<token>")',
)


def _protocol_token(ws: WebSocket) -> str | None:
    """The token of a ``bearer.<token>`` subprotocol offered by the client, if any."""
    for protocol in ws.scope.get("subprotocols") or ():
        if isinstance(protocol, str) and protocol.startswith(BEARER_PROTOCOL):
            return protocol[len(BEARER_PROTOCOL) :]
    return None


def _tokens(ws: WebSocket) -> TokenTable:
    # read from app.state each time: a reload may replace the table, not only refill it
    table = ws.app.state.tokens
    assert isinstance(table, TokenTable)
    return table


class _NoToken(Exception):
    """The client presented nothing (timeout, disconnect): not a failed authentication."""


async def _first_message_token(ws: WebSocket) -> str | None:
    """The token of the first message; None for a malformed one; :class:`_NoToken` when
    nothing came."""
    try:
        async with asyncio.timeout(AUTH_TIMEOUT_S):
            text = await ws.receive_text()
    except (TimeoutError, WebSocketDisconnect, RuntimeError):
        raise _NoToken from None
    except KeyError:  # a binary message
        return None
    try:
        message = json.loads(text)
    except ValueError:
        return None
    token = message.get("token") if isinstance(message, dict) else None
    return token if isinstance(token, str) else None


async def _refuse(ws: WebSocket, close: _Close) -> None:
    # a close frame's reason holds at most 123 bytes: the whole reason goes in the message
    short = close.reason.encode()[:120].decode(errors="ignore")
    message = {"type": "error", "error": close.error, "reason": close.reason, **close.extra}
    # bounded: a client that does not read must not keep this handler alive
    with contextlib.suppress(Exception):
        async with asyncio.timeout(CLOSE_TIMEOUT_S):
            await ws.send_json(message)
            await ws.close(code=close.code, reason=short)


@dataclass(frozen=True)
class _Admitted:
    """A client that may subscribe: its token (None: anonymous access) and what it wants."""

    bus: EventBus
    principal: Principal
    token: str | None
    kinds: set[EventKind] | None


@router.websocket("/v1/events")
async def events(ws: WebSocket) -> None:
    """Stream events; see the module docstring for authentication, limits and messages."""
    token = _protocol_token(ws)
    await ws.accept(subprotocol=None if token is None else BEARER_PROTOCOL + token)
    address = ws.client.host if ws.client is not None else "unknown"
    admitted = await _admit(ws, token, address)
    if isinstance(admitted, _Close):
        await _refuse(ws, admitted)
        return
    bus = admitted.bus
    settings = ws.app.state.settings
    assert isinstance(settings, Settings)
    # no await between the count and the subscription: two clients cannot both take the
    # last place
    if bus.clients >= settings.max_event_clients:
        limit = settings.max_event_clients
        logger.warning(
            "event client %s (%s) refused: %d streams open (max_event_clients)",
            address,
            admitted.principal.name,
            limit,
            extra={"client": address, "actor": admitted.principal.name},
        )
        await _refuse(
            ws,
            _Close(
                CLOSE_TRY_AGAIN_LATER,
                "too_many_clients",
                f"the event stream serves at most {limit} clients (max_event_clients);"
                " try again later",
                {"limit": limit},
            ),
        )
        return
    sub = bus.subscribe(maxsize=QUEUE_SIZE, kinds=admitted.kinds, client=address)
    try:
        wanted = sorted(admitted.kinds) if admitted.kinds else list(EventKind)
        hello = {
            "type": "hello",
            "role": admitted.principal.role.value,
            "types": [k.value for k in wanted],
            "next_id": bus.next_id,
            "next_type_seq": {k.value: bus.next_type_seq(k) for k in wanted},
        }
        try:
            async with asyncio.timeout(SEND_TIMEOUT_S):
                await ws.send_json(hello)
        except (TimeoutError, WebSocketDisconnect, RuntimeError):
            return
        close = await _Stream(ws, sub, admitted.token).run()
    finally:
        sub.close()
    if close is not None:
        logger.warning(
            "event client %s (%s) closed with %d: %s",
            address,
            admitted.principal.name,
            close.code,
            close.reason,
            extra={"client": address, "actor": admitted.principal.name},
        )
        await _refuse(ws, close)


async def _admit(ws: WebSocket, token: str | None, address: str) -> _Admitted | _Close:
    """The checks before a client may subscribe, in order (a refusal says which failed)."""
    if "token" in ws.query_params:
        return _Close(
            CLOSE_UNAUTHORIZED,
            "unauthorized",
            "a token in the URL is refused (URLs are logged): send it as the first message "
            '{"token": ...} or as the subprotocol "bearer.<token>"',
        )
    limiter = ws.app.state.auth_limiter
    assert isinstance(limiter, AuthFailureLimiter)
    # before the token is read: a right guess during the block must look like a wrong one
    retry = limiter.retry_after(address)
    if retry is not None:
        seconds = max(1, math.ceil(retry))
        return _Close(
            CLOSE_RATE_LIMITED,
            "too_many_requests",
            f"too many failed authentications from {address}: at most {limiter.allowed} in"
            f" {limiter.window_s:.0f} s; try again in {seconds} s",
            {"retry_after_s": seconds},
        )
    table = _tokens(ws)
    principal: Principal | None
    if token is None and table.allow_anonymous:
        principal = ANONYMOUS_OPERATOR
    else:
        if token is None:
            try:
                token = await _first_message_token(ws)
            except _NoToken:
                return _UNAUTHORIZED
        principal = None if token is None else table.authenticate(token)
        if principal is None:
            limiter.failed(address)
            return _UNAUTHORIZED
    if not principal.role.allows(Role.OBSERVER):  # pragma: no cover - every role reads
        return _Close(CLOSE_FORBIDDEN, "forbidden", "role may not read events")
    bus = getattr(ws.app.state, "events", None)
    if not isinstance(bus, EventBus):
        return _Close(CLOSE_INTERNAL, "unavailable", "the event bus is not running")
    kinds: set[EventKind] | None = None
    wanted = ws.query_params.get("types")
    if wanted:
        try:
            kinds = {EventKind(k.strip()) for k in wanted.split(",") if k.strip()}
        except ValueError as exc:
            return _Close(CLOSE_POLICY, "validation_error", f"query.types: {exc}")
    return _Admitted(bus, principal, token, kinds or None)


class _Stream:
    """One client's stream: its sender (the pump), a reader that notices the client leave,
    and a watch on its subscription (dropped by the bus when its queue overflows).

    :meth:`run` returns why the server ends the stream, or None when the client left.
    """

    def __init__(self, ws: WebSocket, sub: Subscription, token: str | None) -> None:
        self.ws = ws
        self.sub = sub
        self.token = token
        # an event taken from the queue whose send has not completed
        self.in_flight = False

    async def run(self) -> _Close | None:
        pump = asyncio.create_task(self._pump())
        reader = asyncio.create_task(self._until_disconnect())
        dropped = asyncio.create_task(self.sub.wait_closed())
        tasks = {pump, reader, dropped}
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            if reader in done:
                return None
            if self.sub.overflowed:
                # the pump may be blocked in a send: what it holds is undelivered too
                return self._too_slow(self.sub.undelivered)
            if pump in done:
                return pump.result()
            return None  # closed from elsewhere (the service stopping): nothing to say
        except (WebSocketDisconnect, RuntimeError):
            return None
        finally:
            for task in tasks:
                task.cancel()
            for task in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task

    def _too_slow(self, undelivered: int) -> _Close:
        count = undelivered + (1 if self.in_flight else 0)
        self.in_flight = False
        return _Close(
            CLOSE_TOO_SLOW,
            "too_slow",
            f"too slow: {count} events undelivered",
            {"undelivered": count},
        )

    async def _pump(self) -> _Close | None:
        next_check = time.monotonic() + REAUTH_INTERVAL_S
        while True:
            wait = next_check - time.monotonic()
            if wait <= 0:
                if not self._authorized():
                    return _Close(CLOSE_UNAUTHORIZED, "unauthorized", "token revoked")
                next_check = time.monotonic() + REAUTH_INTERVAL_S
                continue
            try:
                event = await self.sub.get(wait)
            except TimeoutError:
                continue
            except SlowSubscriberError as exc:
                return self._too_slow(exc.undelivered)
            except SubscriptionClosedError:
                return None
            self.in_flight = True
            try:
                async with asyncio.timeout(SEND_TIMEOUT_S):
                    await self.ws.send_text(event.json_text())
            except TimeoutError:
                # closed first, so nothing more queues while the error is being sent
                undelivered = self.sub.pending
                self.sub.close()
                return self._too_slow(undelivered)
            self.in_flight = False

    def _authorized(self) -> bool:
        """Whether the stream's token (or anonymous access) is still accepted."""
        table = _tokens(self.ws)
        if self.token is None:
            return table.allow_anonymous
        principal = table.authenticate(self.token)
        return principal is not None and principal.role.allows(Role.OBSERVER)

    async def _until_disconnect(self) -> None:
        while True:
            message: Any = await self.ws.receive()
            if message.get("type") == "websocket.disconnect":
                return
