"""The request edge: who is asking, from the headers, before a byte of the body is read.

:class:`RequestGuard` is pure ASGI middleware in front of every HTTP route:

1. **Authentication from the headers.** A request that changes anything (``POST``, ``PUT``,
   ``PATCH``, ``DELETE``; every one of them needs an operator) and any request carrying an
   ``Authorization`` header is checked here: no or a wrong token is 401, an observer's token
   on a mutating request is 403, an address past its failed-authentication allowance
   (:class:`service.auth_limits.AuthFailureLimiter`) is 429 with ``Retry-After``. FastAPI
   reads a body before it resolves a route's dependencies, so without this an anonymous
   client could make the service read and hold any body it sends. The principal is left in
   the scope for the routes' dependencies (:func:`principal_of`); reads without a header go
   on to them (``/healthz``, the dashboard page, or their 401).
2. **Bounded requests.** A ``Content-Length`` above ``max_body_bytes`` is 413 at once; a body
   streamed without one (chunked) is counted as it arrives and cut off with 413 the moment it
   passes the limit. Past ``max_in_flight`` requests being handled at once a new one is 503
   with ``Retry-After`` (so bodies in memory stay below ``max_in_flight x max_body_bytes``).
3. **Who did what.** The token's name is :data:`service.actor.current_actor` while the
   request runs (the command log records it) and every mutating request ends with an audit
   line on the ``service.audit`` logger: method, path (never the query), status, name, client
   address, duration. Refusals are logged there too. No token value is ever logged.

Every refusal is the service's JSON error body naming the field and the reason.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.actor import current_actor
from service.auth import ANONYMOUS_OPERATOR, Principal, TokenTable
from service.auth_limits import AuthFailureLimiter
from service.error_responses import error_response
from service.metrics import Metrics
from service.schemas import ErrorBody, ErrorDetail
from service.tokens import Role

audit = logging.getLogger("service.audit")

#: Where the guard leaves the request's principal in the ASGI scope.
PRINCIPAL_SCOPE_KEY = "paradeguard.principal"
MUTATING_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
_AUTH_FIELD = "header.Authorization"


class BodyTooLargeError(StarletteHTTPException):
    """Raised from ``receive`` when a streamed body passes the limit: FastAPI re-raises HTTP
    exceptions from its body reader, and the app's handler answers 413."""

    def __init__(self, limit: int) -> None:
        super().__init__(413, body_limit_reason(limit))


def body_limit_reason(limit: int) -> str:
    return (
        f"the request body is larger than the limit of {limit} bytes (PARADEGUARD_MAX_BODY_BYTES)"
    )


def principal_of(scope: Scope) -> Principal | None:
    """The principal the guard authenticated for this request, if it did."""
    principal = scope.get(PRINCIPAL_SCOPE_KEY)
    return principal if isinstance(principal, Principal) else None


class StatusSend:
    """An ASGI ``send`` that passes every message on and keeps the response's status (500
    until a response starts: what an app that raised before answering amounts to)."""

    def __init__(self, send: Send) -> None:
        self._send = send
        self.status = 500

    async def __call__(self, message: Message) -> None:
        if message["type"] == "http.response.start":
            self.status = int(message["status"])
        await self._send(message)


class _Refusal(Exception):
    def __init__(
        self, status: int, error: Any, field: str, reason: str, headers: dict[str, str] | None
    ) -> None:
        super().__init__(reason)
        self.status = status
        self.error = error
        self.field = field
        self.reason = reason
        self.headers = headers


class RequestGuard:
    """See the module docstring.

    Parameters
    ----------
    tokens
        The token table (reloaded in place, so this reference stays current).
    limiter
        Failed authentications per client address.
    max_body_bytes
        The largest request body read.
    max_in_flight
        Requests handled at once.
    metrics
        Where ``paradeguard_auth_failures_total{reason}`` is counted.
    """

    def __init__(
        self,
        app: ASGIApp,
        *,
        tokens: TokenTable,
        limiter: AuthFailureLimiter,
        max_body_bytes: int,
        max_in_flight: int,
        metrics: Metrics | None = None,
    ) -> None:
        self.app = app
        self.tokens = tokens
        self.limiter = limiter
        self.max_body_bytes = max_body_bytes
        self.max_in_flight = max_in_flight
        self.metrics = metrics
        self.in_flight = 0  # one event loop: no lock needed

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        method = str(scope.get("method", ""))
        path = str(scope.get("path", ""))
        client = scope.get("client")
        address = str(client[0]) if client else "unknown"
        try:
            if self.in_flight >= self.max_in_flight:
                raise _Refusal(
                    503,
                    "unavailable",
                    "request",
                    f"busy: {self.in_flight} requests are being handled, the limit is"
                    f" {self.max_in_flight} (PARADEGUARD_MAX_REQUESTS_IN_FLIGHT); retry shortly",
                    {"Retry-After": "1"},
                )
            principal = self._authenticate(scope, method, address)
            self._check_length(scope)
        except _Refusal as refusal:
            audit.warning(
                "%s %s -> %d refused from %s: %s",
                method,
                path,
                refusal.status,
                address,
                refusal.reason,
                extra={"client": address, "status": refusal.status},
            )
            body = ErrorBody(
                error=refusal.error,
                detail=[
                    ErrorDetail(field=refusal.field, reason=refusal.reason, type=refusal.error)
                ],
            )
            response = error_response(refusal.status, body, headers=refusal.headers)
            await response(scope, receive, send)
            return
        if principal is not None:
            scope[PRINCIPAL_SCOPE_KEY] = principal
        sent = StatusSend(send)
        token = current_actor.set(principal.name if principal is not None else None)
        self.in_flight += 1
        try:
            await self.app(scope, self._limited(receive), sent)
        finally:
            self.in_flight -= 1
            current_actor.reset(token)
            if method in MUTATING_METHODS:
                assert principal is not None
                audit.info(
                    "%s %s -> %d by %s (%s) from %s in %.0f ms",
                    method,
                    path,
                    sent.status,
                    principal.name,
                    principal.role.value,
                    address,
                    (time.perf_counter() - started) * 1e3,
                    extra={"actor": principal.name, "client": address, "status": sent.status},
                )

    # -- checks ---------------------------------------------------------------------------

    def _authenticate(self, scope: Scope, method: str, address: str) -> Principal | None:
        header = _header(scope, b"authorization")
        mutating = method in MUTATING_METHODS
        if header is None:
            if not mutating:
                return None  # a read: public, or the route's dependency answers 401
            if self.tokens.allow_anonymous:
                return ANONYMOUS_OPERATOR
            self._count("missing")
            raise _Refusal(
                401,
                "unauthorized",
                _AUTH_FIELD,
                "missing bearer token (Authorization: Bearer <token>)",
                {"WWW-Authenticate": "Bearer"},
            )
        retry = self.limiter.retry_after(address)
        if retry is not None:
            self._count("rate_limited")
            seconds = max(1, math.ceil(retry))
            raise _Refusal(
                429,
                "too_many_requests",
                _AUTH_FIELD,
                f"too many failed authentications from {address}: at most"
                f" {self.limiter.allowed} in {self.limiter.window_s:.0f} s; try again in"
                f" {seconds} s",
                {"Retry-After": str(seconds)},
            )
        scheme, _, credentials = header.partition(" ")
        credentials = credentials.strip()
        principal = (
            self.tokens.authenticate(credentials)
            if scheme.lower() == "bearer" and credentials
            else None
        )
        if principal is None:
            self.limiter.failed(address)
            self._count("invalid")
            reason = (
                "invalid bearer token"
                if scheme.lower() == "bearer"
                else "expected 'Authorization: Bearer <token>'"
            )
            raise _Refusal(401, "unauthorized", _AUTH_FIELD, reason, {"WWW-Authenticate": "Bearer"})
        if mutating and not principal.role.allows(Role.OPERATOR):
            self._count("forbidden")
            raise _Refusal(
                403,
                "forbidden",
                _AUTH_FIELD,
                f"role {principal.role} may not do this; operator required",
                None,
            )
        return principal

    def _check_length(self, scope: Scope) -> None:
        text = _header(scope, b"content-length")
        if text is None:
            return
        try:
            length = int(text)
        except ValueError:
            raise _Refusal(
                400, "http_error", "header.Content-Length", f"not a length: {text!r}", None
            ) from None
        if length > self.max_body_bytes:
            raise _Refusal(
                413,
                "payload_too_large",
                "body",
                body_limit_reason(self.max_body_bytes),
                {"Connection": "close"},
            )

    def _limited(self, receive: Receive) -> Receive:
        limit = self.max_body_bytes
        total = 0

        async def receive_limited() -> Message:
            nonlocal total
            message = await receive()
            if message["type"] == "http.request":
                total += len(message.get("body", b""))
                if total > limit:
                    raise BodyTooLargeError(limit)
            return message

        return receive_limited

    def _count(self, reason: str) -> None:
        if self.metrics is not None:
            self.metrics.inc("paradeguard_auth_failures_total", reason=reason)


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", ()):
        if key.lower() == name:
            return bytes(value).decode("latin-1")
    return None
