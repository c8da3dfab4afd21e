"""``/v1/missions/{id}/route`` and ``/v1/missions/{id}/plans``: route updates in, plans out.

Plans are answered as the stored GeoJSON text (serialized once, when stored); the OpenAPI
schema still documents them as :class:`~service.schemas.PlanPublic`.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response, status

from service.deps import (
    AUTH_RESPONSES,
    MissionDep,
    MissionServiceDep,
    ObserverDep,
    OperatorDep,
    SettingsDep,
)
from service.errors import ConflictError, NotFoundError
from service.schemas import MAX_INT64, ErrorBody, PlanPublic, PlansPublic, RouteUpdateIn

router = APIRouter(prefix="/v1/missions", tags=["plans"], responses=AUTH_RESPONSES)

_JSON = "application/json"
_NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorBody, "description": "no such mission (or no plan yet)"}
}


@router.post(
    "/{mission_id}/route",
    summary="post a route update; answers with its plan",
    responses={
        **_NOT_FOUND,
        409: {"model": ErrorBody, "description": "seq not above the latest, or reused"},
    },
)
async def post_route(
    _: OperatorDep,
    mission: MissionDep,
    body: RouteUpdateIn,
    request: Request,
    service: MissionServiceDep,
) -> PlanPublic:
    """A route update: a GeoJSON Feature with a LineString of ``[lon, lat]`` positions and
    ``properties.seq``, strictly increasing per mission.

    The same ``seq`` with the same body again answers the same plan (idempotent); a lower or
    equal ``seq`` with another body is a 409. A route through a building, one that
    discretizes into too many points, or one leaving fewer than ``robots`` candidates outside
    the standoff is a 422 on ``body.geometry.coordinates``; nothing is stored then.

    Plans use the vehicles available now: ``robots = min(mission robots, available)``.
    Guards and paths are ``[lon, lat, alt AMSL]``; headings are compass degrees.
    """
    raw = await request.body()
    return await service.update_route(mission.id, body, raw=raw.decode("utf-8"))


@router.post(
    "/{mission_id}/plans",
    status_code=status.HTTP_201_CREATED,
    summary="re-plan the latest route with the vehicles available now",
    responses={
        **_NOT_FOUND,
        409: {"model": ErrorBody, "description": "no route yet, or the planner failed"},
    },
)
async def replan(_: OperatorDep, mission: MissionDep, service: MissionServiceDep) -> PlanPublic:
    """Plan the latest route update again (trigger ``manual``), stored as its next revision."""
    plan = await service.replan(mission.id, trigger="manual")
    if plan is None:
        raise ConflictError(
            "path.mission_id", f"mission {mission.id} has no route to re-plan (or planning failed)"
        )
    return plan


@router.get(
    "/{mission_id}/plans/latest",
    summary="the newest plan",
    response_model=PlanPublic,
    responses={200: {"content": {_JSON: {}}}, **_NOT_FOUND},
)
def latest_plan(_: ObserverDep, mission: MissionDep, service: MissionServiceDep) -> Response:
    """The newest plan: highest ``seq``, then highest ``revision`` (re-plans count up)."""
    text = service.latest_plan_json(mission.id)
    if text is None:
        raise NotFoundError("path.mission_id", f"mission {mission.id} has no plan yet")
    return Response(content=text, media_type=_JSON)


@router.get(
    "/{mission_id}/plans",
    summary="plans after a seq",
    response_model=PlansPublic,
    responses={200: {"content": {_JSON: {}}}, **_NOT_FOUND},
)
def list_plans(
    _: ObserverDep,
    mission: MissionDep,
    service: MissionServiceDep,
    settings: SettingsDep,
    after_seq: Annotated[int, Query(ge=-1, le=MAX_INT64, description="only seq > this")] = -1,
    limit: Annotated[int | None, Query(ge=1, le=10_000, description="page size")] = None,
) -> Response:
    """Plans with ``seq > after_seq``, every revision, oldest first (``seq``, ``revision``);
    at most ``limit`` (default and cap: the service's page size)."""
    size = min(limit or settings.plans_page_size, settings.plans_page_size)
    texts = service.plans_json(mission.id, after_seq, limit=size)
    content = '{"data":[' + ",".join(texts) + '],"count":' + str(len(texts)) + "}"
    return Response(content=content, media_type=_JSON)


def mission_routers() -> list[APIRouter]:
    """The routers of the mission part beyond what :func:`service.app.create_app` always
    mounts (``/v1/missions`` create/read): route updates, plans and re-plans."""
    return [router]
