"""``GET /v1/missions/{id}/coverage``: the coverage the parade gets, now and minute by minute.

``current`` is the latest sample of :class:`service.coverage_monitor.CoverageMonitor` (the
least coverage of the latest route from where the mission's vehicles really are, beside the
one the plan promised, with the totals since the first plan and the minute under way), null
before the first sample or without a fleet. ``minutes`` are the stored minutes, oldest first,
from ``since`` (default: all, at most ``limit``).
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request

from service.coverage_monitor import MONITOR_ATTR, CoverageMonitor, minutes_public
from service.deps import AUTH_RESPONSES, MissionDep, ObserverDep, StoreDep
from service.schemas import ErrorBody

router = APIRouter(prefix="/v1/missions", tags=["coverage"], responses=AUTH_RESPONSES)


def monitor_of(request: Request) -> CoverageMonitor | None:
    monitor = getattr(request.app.state, MONITOR_ATTR, None)
    return monitor if isinstance(monitor, CoverageMonitor) else None


@router.get(
    "/{mission_id}/coverage",
    summary="realized coverage: now (beside the plan's) and minute by minute",
    responses={404: {"model": ErrorBody, "description": "no such mission"}},
)
def read_coverage(
    _: ObserverDep,
    mission: MissionDep,
    store: StoreDep,
    request: Request,
    since: Annotated[datetime | None, Query(description="first minute, RFC 3339")] = None,
    limit: Annotated[int, Query(ge=1, le=10_080)] = 1440,
) -> dict[str, Any]:
    monitor = monitor_of(request)
    return {
        "mission": mission.id,
        "current": None if monitor is None else monitor.current(mission.id),
        "minutes": minutes_public(store.coverage_minutes(mission.id, since=since, limit=limit)),
    }
