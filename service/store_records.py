"""What :class:`service.store.Store` hands out: frozen records of its rows, and the result of
classifying a route update's ``seq``.

JSON columns are returned as text (``body``, ``geojson``, ``payload``) or parsed
(``MissionRecord.spec``); timestamps are timezone-aware UTC. Who did it (``created_by``,
``actor``) is a token's name, None for rows from before schema 2 and for what the service
decided itself.
"""

from __future__ import annotations

import json
import sqlite3
from collections import OrderedDict
from dataclasses import dataclass
from datetime import datetime
from enum import StrEnum
from typing import Any

#: Parsed mission specs kept in memory.
SPEC_CACHE = 32


@dataclass(frozen=True)
class MissionRecord:
    id: int
    name: str
    spec: dict[str, Any]
    created_at: datetime
    latest_seq: int | None
    created_by: str | None = None


@dataclass(frozen=True)
class RouteUpdateRecord:
    id: int
    mission_id: int
    seq: int
    body: str
    body_hash: str
    received_at: datetime
    actor: str | None = None


@dataclass(frozen=True)
class PlanRecord:
    id: int
    mission_id: int
    seq: int
    revision: int
    geojson: str
    created_at: datetime


@dataclass(frozen=True)
class CommandRecord:
    id: int
    mission_id: int | None
    vehicle: str
    command: str
    payload: str
    sent_at: datetime
    result: str | None
    error: str | None
    finished_at: datetime | None
    actor: str | None = None


class SeqStatus(StrEnum):
    """What a route update's ``seq`` means for its mission."""

    NEW = "new"  # above the latest: plan it
    REPLAY = "replay"  # same seq, same body: answer the stored plan
    CONFLICT = "conflict"  # not above the latest, another body (or an old seq): 409


@dataclass(frozen=True)
class SeqCheck:
    status: SeqStatus
    latest_seq: int | None
    update: RouteUpdateRecord | None = None  # the stored update, for REPLAY
    plan: PlanRecord | None = None  # its latest plan, for REPLAY (None if planning failed)


@dataclass(frozen=True)
class RouteAccepted:
    """Result of :meth:`Store.add_route_update`; ``created`` is False for a replay."""

    update: RouteUpdateRecord
    plan: PlanRecord | None
    created: bool


def mission_of(row: sqlite3.Row, specs: OrderedDict[int, dict[str, Any]]) -> MissionRecord:
    """The record of a mission row; its spec parsed once (a mission's spec never changes, and
    a real city's is megabytes of JSON) and handed out as a shallow copy."""
    latest = row["latest_seq"]
    key = int(row["id"])
    spec = specs.get(key)
    if spec is None:
        spec = specs[key] = json.loads(row["spec"])
        while len(specs) > SPEC_CACHE:
            specs.popitem(last=False)
    specs.move_to_end(key)
    return MissionRecord(
        id=key,
        name=str(row["name"]),
        spec=dict(spec),
        created_at=datetime.fromisoformat(row["created_at"]),
        latest_seq=None if latest is None else int(latest),
        created_by=row["created_by"],
    )


def update_of(row: sqlite3.Row) -> RouteUpdateRecord:
    return RouteUpdateRecord(
        id=int(row["id"]),
        mission_id=int(row["mission_id"]),
        seq=int(row["seq"]),
        body=str(row["body"]),
        body_hash=str(row["body_hash"]),
        received_at=datetime.fromisoformat(row["received_at"]),
        actor=row["actor"],
    )


def plan_of(row: sqlite3.Row) -> PlanRecord:
    return PlanRecord(
        id=int(row["id"]),
        mission_id=int(row["mission_id"]),
        seq=int(row["seq"]),
        revision=int(row["revision"]),
        geojson=str(row["geojson"]),
        created_at=datetime.fromisoformat(row["created_at"]),
    )


def command_of(row: sqlite3.Row) -> CommandRecord:
    mission = row["mission_id"]
    return CommandRecord(
        id=int(row["id"]),
        mission_id=None if mission is None else int(mission),
        vehicle=str(row["vehicle"]),
        command=str(row["command"]),
        payload=str(row["payload"]),
        sent_at=datetime.fromisoformat(row["sent_at"]),
        result=row["result"],
        error=row["error"],
        finished_at=_dt(row["finished_at"]),
        actor=row["actor"],
    )


def _dt(text: str | None) -> datetime | None:
    return None if text is None else datetime.fromisoformat(text)
