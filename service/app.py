"""The app factory: ``create_app(settings)`` builds a fresh FastAPI app; nothing at import time.

``create_app`` loads the bearer tokens at once (so a misconfigured service refuses to start
before it listens); the lifespan opens the SQLite store and closes it at shutdown. Every error
answer is an :class:`service.schemas.ErrorBody`:

========================================  ======  =====================
exception                                 status  ``error``
========================================  ======  =====================
request validation, ``ValueError``        422     ``validation_error``
:class:`~service.errors.AuthenticationError`  401     ``unauthorized``
:class:`~service.errors.PermissionDeniedError`  403     ``forbidden``
:class:`~service.errors.NotFoundError`    404     ``not_found``
:class:`~service.errors.ConflictError`    409     ``conflict``
:class:`~service.errors.UnavailableError`  503     ``unavailable``
anything else                             500     ``internal_error``
========================================  ======  =====================

``/healthz`` and ``/metrics`` need no token (probes and scrapers; they reveal counts only).
"""

from __future__ import annotations

import logging
import time
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import AbstractAsyncContextManager, AsyncExitStack, asynccontextmanager
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from fastapi import APIRouter, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Receive, Scope, Send

from service.api import commands, coverage, missions, reliefs
from service.auth import load_token_table
from service.auth_limits import AuthFailureLimiter
from service.deps import MetricsDep, StoreDep
from service.error_responses import error_response
from service.errors import (
    AuthenticationError,
    ConflictError,
    FieldError,
    NotFoundError,
    PermissionDeniedError,
    UnavailableError,
)
from service.metrics import CONTENT_TYPE, Metrics
from service.request_guard import RequestGuard, StatusSend
from service.schemas import ErrorBody, ErrorDetail, HealthPublic, error_details
from service.settings import Settings
from service.store import Store

logger = logging.getLogger(__name__)

VALIDATION_RESPONSES: dict[int | str, dict[str, Any]] = {
    422: {"model": ErrorBody, "description": "invalid input; every problem names its field"}
}

#: An app extension: entered at startup after the store is open, exited at shutdown in
#: reverse order (for example the fleet connection, the event bus).
Extension = Callable[[FastAPI], AbstractAsyncContextManager[None]]

API_DESCRIPTION = """
Keeps a moving parade under drone camera surveillance: event control posts the parade's route
as GeoJSON, the service places the drones and flies them there.

**Coordinates** are WGS84 in GeoJSON order, `[lon, lat]` or `[lon, lat, alt]`. Every
coordinate must lie within 50 km of the mission origin (a lon/lat swap is refused).

**Altitudes**: building `properties.height` and `camera.altitude_m` are metres above the
mission's ground, `origin.ground_alt_amsl_m`; every altitude the service returns (guards,
paths, vehicle positions) is metres above mean sea level: ground + camera altitude.

**Headings** are compass degrees: 0 = north, 90 = east, clockwise.

**Access**: `Authorization: Bearer <token>`. Observer tokens read; operator tokens do
everything, including anything that commands a drone. Missing/invalid token: 401; wrong role:
403. `/healthz` and `/metrics` need no token.

**Errors** are JSON `{"error": ..., "detail": [{"field", "reason", "type"}]}`; `field` is a
dotted path such as `body.geometry.coordinates.3` (422), `path.mission_id` (404) or
`body.properties.seq` (409).
"""


def _version() -> str:
    try:
        return version("parade-guard")
    except PackageNotFoundError:  # pragma: no cover - running from a bare checkout
        return "0+unknown"


def create_app(
    settings: Settings,
    *,
    routers: Sequence[APIRouter] = (),
    extensions: Sequence[Extension] = (),
    title: str = "parade-guard",
) -> FastAPI:
    """A new app for ``settings``: its own tokens, metrics and (at startup) store.

    Parameters
    ----------
    settings
        Where the database, fleet file and tokens are.
    routers
        Extra routers to mount, each with its full prefix (``/v1/fleet``); the mission,
        command log and coverage routers are always there.
    extensions
        Async context managers factories run by the lifespan after the store is open
        (``app.state.store`` is set), innermost last; they may put more on ``app.state``.

    Raises
    ------
    service.errors.ConfigError
        No token configured outside insecure-dev, or a bad tokens file / placeholder token.
    """
    tokens = load_token_table(settings)
    if settings.insecure_dev:
        logger.warning(
            "insecure-dev mode: %d tokens, anonymous=%s", len(tokens), tokens.allow_anonymous
        )

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        async with AsyncExitStack() as stack:
            store = Store(
                settings.db_path,
                # the store is called from the event loop: a lock held by another process
                # stalls every client for this long before the write is a 503
                timeout_s=1.0,
                on_fault=lambda kind: app.state.metrics.inc(
                    "paradeguard_store_errors_total", error=kind
                ),
            )
            stack.callback(store.close)
            app.state.store = store
            stack.callback(setattr, app.state, "store", None)
            logger.info("store open", extra={"db": str(settings.db_path)})
            for extension in extensions:
                await stack.enter_async_context(extension(app))
            yield

    app = FastAPI(
        title=title,
        version=_version(),
        description=API_DESCRIPTION,
        lifespan=lifespan,
        responses=VALIDATION_RESPONSES,
    )
    app.state.settings = settings
    app.state.tokens = tokens
    app.state.auth_limiter = AuthFailureLimiter(
        settings.auth_failures_allowed, settings.auth_failure_window_s
    )
    app.state.metrics = Metrics()
    app.state.store = None
    # the guard runs inside the metrics, so its refusals are counted too
    app.add_middleware(
        RequestGuard,
        tokens=tokens,
        limiter=app.state.auth_limiter,
        max_body_bytes=settings.max_body_bytes,
        max_in_flight=settings.max_requests_in_flight,
        metrics=app.state.metrics,
    )
    app.add_middleware(_RequestMetrics, metrics=app.state.metrics)
    _install_error_handlers(app)
    app.include_router(_meta_router())
    # Routers carry their full path (``/v1/...``), so the route template the metrics label
    # requests with is the public path.
    app.include_router(missions.router)
    app.include_router(commands.router)
    app.include_router(coverage.router)
    app.include_router(reliefs.router)
    for router in routers:
        app.include_router(router)
    return app


def _meta_router() -> APIRouter:
    router = APIRouter(tags=["service"])

    @router.get("/healthz", summary="liveness and database check")
    def healthz(store: StoreDep) -> HealthPublic:
        return HealthPublic(version=_version(), schema_version=store.schema_version)

    @router.get(
        "/metrics",
        summary="Prometheus metrics",
        response_class=PlainTextResponse,
        responses={200: {"content": {CONTENT_TYPE: {}}}},
    )
    def metrics(registry: MetricsDep) -> PlainTextResponse:
        return PlainTextResponse(registry.render(), media_type=CONTENT_TYPE)

    return router


# -- errors ---------------------------------------------------------------------------------


def _install_error_handlers(app: FastAPI) -> None:
    async def on_request_validation(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        return error_response(
            422, ErrorBody(error="validation_error", detail=error_details(exc.errors()))
        )

    async def on_pydantic_validation(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, ValidationError)
        return error_response(
            422, ErrorBody(error="validation_error", detail=error_details(exc.errors()))
        )

    async def on_value_error(request: Request, exc: Exception) -> JSONResponse:
        field = exc.field if isinstance(exc, FieldError) else str(getattr(exc, "field", "body"))
        reason = exc.reason if isinstance(exc, FieldError) else str(exc)
        detail = [ErrorDetail(field=field, reason=reason)]
        return error_response(422, ErrorBody(error="validation_error", detail=detail))

    async def on_auth(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, AuthenticationError)
        detail = [ErrorDetail(field=exc.field, reason=exc.reason, type="unauthorized")]
        return error_response(
            401,
            ErrorBody(error="unauthorized", detail=detail),
            headers={"WWW-Authenticate": "Bearer"},
        )

    async def on_forbidden(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, PermissionDeniedError)
        detail = [ErrorDetail(field=exc.field, reason=exc.reason, type="forbidden")]
        return error_response(403, ErrorBody(error="forbidden", detail=detail))

    async def on_not_found(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, NotFoundError)
        detail = [ErrorDetail(field=exc.field, reason=exc.reason, type="not_found")]
        return error_response(404, ErrorBody(error="not_found", detail=detail))

    async def on_conflict(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, ConflictError)
        detail = [ErrorDetail(field=exc.field, reason=exc.reason, type="conflict")]
        return error_response(409, ErrorBody(error="conflict", detail=detail))

    async def on_unavailable(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, UnavailableError)
        logger.error("503 on %s %s: %s", request.method, request.url.path, exc.reason)
        detail = [ErrorDetail(field=exc.field, reason=exc.reason, type="unavailable")]
        return error_response(
            503,
            ErrorBody(error="unavailable", detail=detail),
            headers={"Retry-After": str(exc.retry_after_s)},
        )

    async def on_http(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, StarletteHTTPException)
        kinds = {404: "not_found", 405: "method_not_allowed", 413: "payload_too_large"}
        kind: Any = kinds.get(exc.status_code, "http_error")
        field = {404: "path", 405: "method", 413: "body"}.get(exc.status_code, "")
        reason = str(exc.detail)
        detail = [ErrorDetail(field=field, reason=reason, type=kind)]
        headers = dict(exc.headers) if exc.headers else None
        return error_response(
            exc.status_code, ErrorBody(error=kind, detail=detail), headers=headers
        )

    async def on_internal(request: Request, exc: Exception) -> JSONResponse:
        logger.exception("unhandled error on %s %s", request.method, request.url.path)
        detail = [ErrorDetail(field="", reason=type(exc).__name__, type="internal_error")]
        return error_response(500, ErrorBody(error="internal_error", detail=detail))

    app.add_exception_handler(RequestValidationError, on_request_validation)
    app.add_exception_handler(ValidationError, on_pydantic_validation)
    app.add_exception_handler(ValueError, on_value_error)
    app.add_exception_handler(AuthenticationError, on_auth)
    app.add_exception_handler(PermissionDeniedError, on_forbidden)
    app.add_exception_handler(NotFoundError, on_not_found)
    app.add_exception_handler(ConflictError, on_conflict)
    app.add_exception_handler(UnavailableError, on_unavailable)
    app.add_exception_handler(StarletteHTTPException, on_http)
    app.add_exception_handler(Exception, on_internal)


# -- request metrics ------------------------------------------------------------------------


class _RequestMetrics:
    """Pure ASGI middleware: counts requests by method, route template and status."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        sent = StatusSend(send)
        try:
            await self.app(scope, receive, sent)
        finally:
            route = scope.get("route")
            template = str(getattr(route, "path", "unmatched"))
            method = str(scope.get("method", ""))
            self.metrics.inc(
                "paradeguard_http_requests_total",
                method=method,
                route=template,
                status=str(sent.status),
            )
            self.metrics.observe(
                "paradeguard_http_request_duration_seconds",
                time.perf_counter() - started,
                method=method,
                route=template,
            )
