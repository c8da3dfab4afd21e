"""``GET /v1/missions/{id}/reliefs``: each vehicle's remaining time and the relief schedule.

The latest schedule of :class:`service.relief_monitor.ReliefMonitor`, computed every couple of
seconds from the mission's vehicles' telemetry with the planner's relief model
(:mod:`planner.relief`): who relieves whom at which guard, when each launches and arrives, the
gaps, and how many guards the fleet can keep when it cannot keep them all. ``relief`` is null
before the mission's first plan or without a fleet. The reliefs are shown, not flown yet.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request

from service.deps import AUTH_RESPONSES, MissionDep, ObserverDep
from service.relief_monitor import MAX_ORDERS, MONITOR_ATTR, ReliefMonitor
from service.relief_schemas import ReliefAnswer
from service.schemas import ErrorBody

router = APIRouter(prefix="/v1/missions", tags=["reliefs"], responses=AUTH_RESPONSES)


def monitor_of(request: Request) -> ReliefMonitor | None:
    monitor = getattr(request.app.state, MONITOR_ATTR, None)
    return monitor if isinstance(monitor, ReliefMonitor) else None


@router.get(
    "/{mission_id}/reliefs",
    summary="remaining time of each vehicle and the relief schedule (shown, not flown yet)",
    responses={
        404: {"model": ErrorBody, "description": "no such mission"},
        422: {"model": ErrorBody, "description": "a bad parameter, named in detail[].field"},
    },
)
def read_reliefs(
    _: ObserverDep,
    mission: MissionDep,
    request: Request,
    orders: Annotated[
        int, Query(ge=1, le=MAX_ORDERS, description="the next reliefs to list, at most")
    ] = 20,
) -> ReliefAnswer:
    monitor = monitor_of(request)
    current = None if monitor is None else monitor.current(mission.id)
    if current is not None and len(current.orders) > orders:
        current = current.model_copy(update={"orders": current.orders[:orders]})
    return ReliefAnswer(mission=mission.id, relief=current)
