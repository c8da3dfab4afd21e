"""``GET /v1/missions/{id}/commands``: the mission's command log, page by page (observer).

Every command the service sent (or refused to send) to a vehicle of the mission: the goto,
take-off and hold of its plans, an operator's per-vehicle commands while the vehicle flies for
it, with the result and **who** asked (``actor``: the name of the token behind the request,
``(service)`` for what the service decided itself, such as a hold after a failed re-plan).

Paging is by command id, which only grows: ``?after=<id>`` pages forward (oldest first, the
default, for a reader that follows the log), ``?order=desc&before=<id>`` pages back from the
newest (the dashboard's view). ``next`` is the cursor of the following page, null at the end.
"""

from __future__ import annotations

import json
from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query
from pydantic import BaseModel, Field

from service.deps import AUTH_RESPONSES, MissionDep, ObserverDep, StoreDep
from service.schemas import MAX_INT64, ErrorBody
from service.store import CommandRecord

router = APIRouter(prefix="/v1/missions", tags=["commands"], responses=AUTH_RESPONSES)

#: Rows a page holds at most.
MAX_PAGE = 1000


class CommandPublic(BaseModel):
    """One row of the command log."""

    id: int
    vehicle: str
    command: str
    payload: dict[str, Any]
    actor: str | None = Field(
        description="who asked: a token's name, '(service)' for the service's own decisions,"
        " null for rows written before the log recorded it"
    )
    sent_at: datetime
    result: str | None = Field(description="ok, refused, timeout, lost, ...; null while pending")
    error: str | None
    finished_at: datetime | None

    @classmethod
    def from_record(cls, record: CommandRecord) -> CommandPublic:
        payload = json.loads(record.payload)
        return cls(
            id=record.id,
            vehicle=record.vehicle,
            command=record.command,
            payload=payload if isinstance(payload, dict) else {"value": payload},
            actor=record.actor,
            sent_at=record.sent_at,
            result=record.result,
            error=record.error,
            finished_at=record.finished_at,
        )


class CommandsPublic(BaseModel):
    """A page of the command log."""

    data: list[CommandPublic]
    count: int = Field(description="rows of the mission's whole log")
    next: int | None = Field(
        description="the cursor of the next page (as ``after`` or ``before``), null at the end"
    )


CommandId = Annotated[int, Query(ge=0, le=MAX_INT64)]


@router.get(
    "/{mission_id}/commands",
    summary="the mission's command log, with who asked for each command",
    responses={404: {"model": ErrorBody, "description": "no such mission"}},
)
def list_commands(
    _: ObserverDep,
    mission: MissionDep,
    store: StoreDep,
    after: CommandId | None = None,
    before: CommandId | None = None,
    order: Literal["asc", "desc"] = "asc",
    vehicle: Annotated[str | None, Query(min_length=1, max_length=64)] = None,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE)] = 100,
) -> CommandsPublic:
    records = store.commands(
        mission_id=mission.id,
        vehicle=vehicle,
        after_id=after,
        before_id=before,
        newest_first=order == "desc",
        limit=limit + 1,  # one more than asked: is there a next page?
    )
    page = records[:limit]
    more = len(records) > limit
    return CommandsPublic(
        data=[CommandPublic.from_record(r) for r in page],
        count=store.count_commands(mission_id=mission.id, vehicle=vehicle),
        next=page[-1].id if more and page else None,
    )
