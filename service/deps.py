"""FastAPI dependencies, as ``Annotated`` aliases; the shared checks live here, once.

- ``SettingsDep``, ``StoreDep``, ``MetricsDep``: what the app factory put on ``app.state``.
- ``PrincipalDep``: the caller (401 without a valid bearer token).
- ``ObserverDep`` (read) and ``OperatorDep`` (everything, 403 for an observer).
- ``MissionDep``: the ``{mission_id}`` path parameter resolved to its stored record (404).
- ``MissionServiceDep``: the app's mission service (route updates, plans).

A route states what it needs in its signature, the role first (FastAPI resolves in order,
so a caller without a token gets 401 before learning whether a mission exists)::

    @router.post("/{mission_id}/route")
    def post_route(_: OperatorDep, mission: MissionDep, store: StoreDep, ...) -> PlanPublic:
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.auth import ANONYMOUS_OPERATOR, Principal, TokenTable
from service.errors import AuthenticationError, PermissionDeniedError, ServiceError
from service.metrics import Metrics
from service.missions import MissionService, mission_service_of
from service.request_guard import principal_of
from service.schemas import MAX_INT64, ErrorBody
from service.settings import Settings
from service.store import MissionRecord, Store, UnknownMissionError
from service.tokens import Role

#: OpenAPI responses of a router whose routes need a token.
AUTH_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorBody, "description": "missing or invalid bearer token"},
    403: {"model": ErrorBody, "description": "the token's role may not do this"},
    413: {"model": ErrorBody, "description": "the request body is larger than max_body_bytes"},
    429: {
        "model": ErrorBody,
        "description": "too many failed authentications from this address (Retry-After)",
    },
    503: {
        "model": ErrorBody,
        "description": "too many requests in flight, or the database cannot be written now"
        " (Retry-After; nothing was applied)",
    },
}

_bearer = HTTPBearer(
    auto_error=False,
    description="A bearer token; observer tokens read, operator tokens do everything.",
)


def _state(request: Request, name: str) -> object:
    value = getattr(request.app.state, name, None)
    if value is None:
        raise ServiceError(f"app.state.{name} is not set: was the app started (lifespan)?")
    return value


def get_settings(request: Request) -> Settings:
    settings = _state(request, "settings")
    assert isinstance(settings, Settings)
    return settings


def get_store(request: Request) -> Store:
    store = _state(request, "store")
    assert isinstance(store, Store)
    return store


def get_metrics(request: Request) -> Metrics:
    metrics = _state(request, "metrics")
    assert isinstance(metrics, Metrics)
    return metrics


def get_principal(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Principal:
    """The caller; raises :class:`AuthenticationError` (401) without a valid token.

    A presented token was already checked by :class:`service.request_guard.RequestGuard`
    (before the body was read, rate-limited per address); this only reads its result.
    ``credentials`` is there for the OpenAPI security scheme."""
    principal = principal_of(request.scope)
    if principal is not None:
        return principal
    table = _state(request, "tokens")
    assert isinstance(table, TokenTable)
    if table.allow_anonymous:
        return ANONYMOUS_OPERATOR
    raise AuthenticationError("missing bearer token (Authorization: Bearer <token>)")


PrincipalDep = Annotated[Principal, Depends(get_principal)]


def require_observer(principal: PrincipalDep) -> Principal:
    """Any authenticated caller may read."""
    return principal


def require_operator(principal: PrincipalDep) -> Principal:
    """Only an operator may change state or command a vehicle (403 otherwise)."""
    if not principal.role.allows(Role.OPERATOR):
        raise PermissionDeniedError(f"role {principal.role} may not do this; operator required")
    return principal


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[Store, Depends(get_store)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]
ObserverDep = Annotated[Principal, Depends(require_observer)]
OperatorDep = Annotated[Principal, Depends(require_operator)]

MissionId = Annotated[int, Path(ge=1, le=MAX_INT64, description="mission id")]


def get_mission(mission_id: MissionId, store: StoreDep) -> MissionRecord:
    """The mission named by the path, or :class:`UnknownMissionError` (404)."""
    record = store.get_mission(mission_id)
    if record is None:
        raise UnknownMissionError(mission_id)
    return record


MissionDep = Annotated[MissionRecord, Depends(get_mission)]


def get_mission_service(request: Request) -> MissionService:
    """The app's :class:`~service.missions.MissionService` (see
    :func:`service.missions.mission_service_of`)."""
    return mission_service_of(request.app)


MissionServiceDep = Annotated[MissionService, Depends(get_mission_service)]
