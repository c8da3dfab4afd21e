"""Durable state in one SQLite file: missions, route updates, plans and the command log.

Design
------
- stdlib :mod:`sqlite3`, WAL journal (readers never block the writer), ``foreign_keys=ON``,
  ``synchronous=NORMAL`` (in WAL mode a committed transaction survives a crash of the process;
  only a power loss may drop the last few), ``PRAGMA user_version`` as the schema version.
- One connection shared by all threads behind a lock: FastAPI runs sync routes in a thread
  pool, every operation here is a few hundred microseconds, and one connection keeps
  "read, check, write" sequences trivially atomic. Write sequences run in
  ``BEGIN IMMEDIATE`` ... ``COMMIT`` so nothing is ever half-applied.
- The database enforces the invariants itself: ``UNIQUE (mission_id, seq)`` on route
  updates, a trigger refusing a ``seq`` that does not increase, plans referencing the route
  update they answer through ``FOREIGN KEY (mission_id, seq)``, JSON columns ``json_valid``.

Records are frozen dataclasses; JSON columns are returned as text (``body``, ``geojson``,
``payload``) or parsed (``MissionRecord.spec``). Timestamps are timezone-aware UTC.
"""

from __future__ import annotations

import hashlib
import json
import logging
import sqlite3
import threading
from collections import OrderedDict
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from service.errors import ConflictError, NotFoundError, ServiceError

logger = logging.getLogger(__name__)

#: Version of the schema below, kept in ``PRAGMA user_version``.
SCHEMA_VERSION = 1
#: Parsed mission specs kept in memory.
_SPEC_CACHE = 32

_SCHEMA: tuple[str, ...] = (
    """
CREATE TABLE missions (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    name        TEXT NOT NULL,
    spec        TEXT NOT NULL CHECK (json_valid(spec)),
    created_at  TEXT NOT NULL
)
""",
    """
CREATE TABLE route_updates (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    mission_id  INTEGER NOT NULL REFERENCES missions(id),
    seq         INTEGER NOT NULL CHECK (seq >= 0),
    body        TEXT NOT NULL,
    body_hash   TEXT NOT NULL,
    received_at TEXT NOT NULL,
    UNIQUE (mission_id, seq)
)
""",
    """
CREATE TRIGGER route_seq_increases BEFORE INSERT ON route_updates
WHEN NEW.seq <= (SELECT MAX(seq) FROM route_updates WHERE mission_id = NEW.mission_id)
BEGIN
    SELECT RAISE(ABORT, 'route seq must increase');
END
""",
    """
CREATE TABLE plans (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    mission_id  INTEGER NOT NULL,
    seq         INTEGER NOT NULL,
    revision    INTEGER NOT NULL CHECK (revision >= 0),
    geojson     TEXT NOT NULL CHECK (json_valid(geojson)),
    created_at  TEXT NOT NULL,
    UNIQUE (mission_id, seq, revision),
    FOREIGN KEY (mission_id, seq) REFERENCES route_updates(mission_id, seq)
)
""",
    """
CREATE TABLE commands (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    mission_id  INTEGER REFERENCES missions(id),
    vehicle     TEXT NOT NULL,
    command     TEXT NOT NULL,
    payload     TEXT NOT NULL CHECK (json_valid(payload)),
    sent_at     TEXT NOT NULL,
    result      TEXT,
    error       TEXT,
    finished_at TEXT
)
""",
    "CREATE INDEX commands_by_vehicle ON commands (vehicle, id)",
    "CREATE INDEX commands_by_mission ON commands (mission_id, id)",
)


class StoreError(ServiceError):
    """The database cannot be used (unreadable, newer schema, corrupt)."""


class UnknownMissionError(NotFoundError):
    """No mission has this id."""

    def __init__(self, mission_id: int) -> None:
        super().__init__("path.mission_id", f"no mission {mission_id}")
        self.mission_id = mission_id


class SeqConflictError(ConflictError):
    """A route update's ``seq`` is not above the mission's latest (and is no exact replay)."""

    def __init__(self, mission_id: int, seq: int, latest_seq: int | None) -> None:
        super().__init__(
            "body.properties.seq",
            f"seq {seq} is not above mission {mission_id}'s latest seq {latest_seq} "
            "(or it was used with another body)",
        )
        self.mission_id = mission_id
        self.seq = seq
        self.latest_seq = latest_seq


@dataclass(frozen=True)
class MissionRecord:
    id: int
    name: str
    spec: dict[str, Any]
    created_at: datetime
    latest_seq: int | None


@dataclass(frozen=True)
class RouteUpdateRecord:
    id: int
    mission_id: int
    seq: int
    body: str
    body_hash: str
    received_at: datetime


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


def body_hash(body: bytes | str | Mapping[str, Any]) -> str:
    """SHA-256 of a JSON body in canonical form (sorted keys, no spaces), hex.

    ``bytes``/``str`` are parsed first, so whitespace and key order do not matter.

    Raises
    ------
    ValueError
        ``body`` is not valid JSON.
    """
    data = json.loads(body) if isinstance(body, bytes | str) else body
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _now() -> datetime:
    return datetime.now(UTC)


def _ts(value: datetime | None) -> str:
    moment = _now() if value is None else value
    if moment.tzinfo is None:
        raise ValueError("timestamps must be timezone-aware")
    return moment.astimezone(UTC).isoformat()


def _dt(text: str | None) -> datetime | None:
    return None if text is None else datetime.fromisoformat(text)


def _json_text(value: str | Mapping[str, Any] | None) -> str:
    if value is None:
        return "{}"
    if isinstance(value, str):
        json.loads(value)  # ValueError if not JSON
        return value
    return json.dumps(value, separators=(",", ":"), ensure_ascii=False)


class Store:
    """The service's SQLite database. Thread-safe; open once per process, close at exit.

    Parameters
    ----------
    path
        The database file; created (with its schema) if missing.
    timeout_s
        How long to wait for another process holding the write lock.

    Raises
    ------
    StoreError
        The file is not a database, or its schema is newer than this code.
    """

    def __init__(self, path: str | Path, *, timeout_s: float = 5.0) -> None:
        self.path = Path(path)
        self._lock = threading.RLock()
        self._specs: OrderedDict[int, dict[str, Any]] = OrderedDict()
        try:
            self._conn = sqlite3.connect(
                self.path, timeout=timeout_s, isolation_level=None, check_same_thread=False
            )
            self._conn.row_factory = sqlite3.Row
            self._setup()
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path}: cannot open database: {exc}") from exc

    # -- lifecycle ------------------------------------------------------------------------

    def _setup(self) -> None:
        conn = self._conn
        conn.execute("PRAGMA foreign_keys = ON")
        conn.execute("PRAGMA busy_timeout = 5000")
        mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            raise StoreError(f"{self.path}: cannot switch to WAL journal (got {mode})")
        conn.execute("PRAGMA synchronous = NORMAL")
        with self._write():  # BEGIN IMMEDIATE: two processes never both create the schema
            version = int(conn.execute("PRAGMA user_version").fetchone()[0])
            if version == 0:
                for statement in _SCHEMA:
                    conn.execute(statement)
                conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                logger.info(
                    "created database schema v%d", SCHEMA_VERSION, extra={"db": str(self.path)}
                )
            elif version != SCHEMA_VERSION:
                raise StoreError(
                    f"{self.path}: schema version {version}, this service knows {SCHEMA_VERSION}"
                )

    @property
    def schema_version(self) -> int:
        with self._lock:
            return int(self._conn.execute("PRAGMA user_version").fetchone()[0])

    def close(self) -> None:
        """Close the connection (a WAL checkpoint happens on the last close)."""
        with self._lock:
            self._conn.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """One write transaction: everything inside commits together or not at all."""
        with self._lock:
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield self._conn
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    def _read(self, sql: str, params: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        with self._lock:
            return self._conn.execute(sql, params).fetchall()

    # -- missions -------------------------------------------------------------------------

    def create_mission(
        self, name: str, spec: str | Mapping[str, Any], *, created_at: datetime | None = None
    ) -> MissionRecord:
        """Store a new mission; ``spec`` is its validated :class:`MissionCreate` as JSON."""
        text = _json_text(spec)
        with self._write() as conn:
            cur = conn.execute(
                "INSERT INTO missions (name, spec, created_at) VALUES (?, ?, ?)",
                (name, text, _ts(created_at)),
            )
            mission_id = int(cur.lastrowid or 0)
        record = self.get_mission(mission_id)
        assert record is not None
        logger.info("mission created", extra={"mission": mission_id})
        return record

    def get_mission(self, mission_id: int) -> MissionRecord | None:
        with self._lock:
            rows = self._read(
                "SELECT m.*, (SELECT MAX(seq) FROM route_updates r WHERE r.mission_id = m.id)"
                " AS latest_seq FROM missions m WHERE m.id = ?",
                (mission_id,),
            )
            return _mission(rows[0], self._specs) if rows else None

    def _mission_exists(self, mission_id: int) -> bool:
        # without reading the spec: a real city's is megabytes of JSON
        row = self._conn.execute("SELECT 1 FROM missions WHERE id = ?", (mission_id,)).fetchone()
        return row is not None

    def require_mission(self, mission_id: int) -> MissionRecord:
        """Like :meth:`get_mission`, but an unknown id raises :class:`UnknownMissionError`."""
        record = self.get_mission(mission_id)
        if record is None:
            raise UnknownMissionError(mission_id)
        return record

    def list_missions(self, *, limit: int = 100, offset: int = 0) -> list[MissionRecord]:
        rows = self._read(
            "SELECT m.*, (SELECT MAX(seq) FROM route_updates r WHERE r.mission_id = m.id)"
            " AS latest_seq FROM missions m ORDER BY m.id LIMIT ? OFFSET ?",
            (limit, offset),
        )
        with self._lock:
            return [_mission(row, self._specs) for row in rows]

    def count_missions(self) -> int:
        return int(self._read("SELECT COUNT(*) FROM missions")[0][0])

    # -- route updates --------------------------------------------------------------------

    def check_route_seq(self, mission_id: int, seq: int, body_hash: str) -> SeqCheck:
        """Classify an incoming update before planning it (see :class:`SeqStatus`).

        Raises :class:`UnknownMissionError` for an unknown mission.
        """
        with self._lock:
            if not self._mission_exists(mission_id):
                raise UnknownMissionError(mission_id)
            return self._check_seq(mission_id, seq, body_hash)

    def _check_seq(self, mission_id: int, seq: int, digest: str) -> SeqCheck:
        latest = self._latest_seq(mission_id)
        rows = self._conn.execute(
            "SELECT * FROM route_updates WHERE mission_id = ? AND seq = ?", (mission_id, seq)
        ).fetchall()
        if rows:
            update = _update(rows[0])
            if update.body_hash == digest:
                plan = self.plan_for_seq(mission_id, seq)
                return SeqCheck(SeqStatus.REPLAY, latest, update=update, plan=plan)
            return SeqCheck(SeqStatus.CONFLICT, latest)
        if latest is not None and seq <= latest:
            return SeqCheck(SeqStatus.CONFLICT, latest)
        return SeqCheck(SeqStatus.NEW, latest)

    def latest_seq(self, mission_id: int) -> int | None:
        """The highest seq of the mission's route updates, or None."""
        with self._lock:
            return self._latest_seq(mission_id)

    def _latest_seq(self, mission_id: int) -> int | None:
        row = self._conn.execute(
            "SELECT MAX(seq) FROM route_updates WHERE mission_id = ?", (mission_id,)
        ).fetchone()
        return None if row[0] is None else int(row[0])

    def add_route_update(
        self,
        mission_id: int,
        seq: int,
        body: str | bytes,
        body_hash: str,
        *,
        plan: str | Mapping[str, Any] | None = None,
        received_at: datetime | None = None,
    ) -> RouteAccepted:
        """Store a route update as received and (optionally) its plan, in one transaction.

        An exact replay (same seq, same ``body_hash``) stores nothing and returns the stored
        update and its latest plan with ``created=False``. ``plan`` is stored as revision 0
        with ``properties.mission``/``seq``/``revision`` set by the store.

        Raises
        ------
        UnknownMissionError
            No such mission.
        SeqConflictError
            ``seq`` is not above the latest one, and this is not an exact replay.
        """
        text = body.decode("utf-8") if isinstance(body, bytes) else body
        with self._write() as conn:
            if not self._mission_exists(mission_id):
                raise UnknownMissionError(mission_id)
            check = self._check_seq(mission_id, seq, body_hash)
            if check.status is SeqStatus.REPLAY:
                assert check.update is not None
                return RouteAccepted(check.update, check.plan, created=False)
            if check.status is SeqStatus.CONFLICT:
                raise SeqConflictError(mission_id, seq, check.latest_seq)
            cur = conn.execute(
                "INSERT INTO route_updates (mission_id, seq, body, body_hash, received_at)"
                " VALUES (?, ?, ?, ?, ?)",
                (mission_id, seq, text, body_hash, _ts(received_at)),
            )
            update = self._update_by_id(int(cur.lastrowid or 0))
            record = None if plan is None else self._insert_plan(mission_id, seq, plan)
        logger.info("route update stored", extra={"mission": mission_id, "seq": seq})
        return RouteAccepted(update, record, created=True)

    def route_updates(self, mission_id: int, *, after_seq: int = -1) -> list[RouteUpdateRecord]:
        rows = self._read(
            "SELECT * FROM route_updates WHERE mission_id = ? AND seq > ? ORDER BY seq",
            (mission_id, after_seq),
        )
        return [_update(row) for row in rows]

    def latest_route_update(self, mission_id: int) -> RouteUpdateRecord | None:
        rows = self._read(
            "SELECT * FROM route_updates WHERE mission_id = ? ORDER BY seq DESC LIMIT 1",
            (mission_id,),
        )
        return _update(rows[0]) if rows else None

    def _update_by_id(self, update_id: int) -> RouteUpdateRecord:
        row = self._conn.execute("SELECT * FROM route_updates WHERE id = ?", (update_id,))
        return _update(row.fetchone())

    # -- plans ----------------------------------------------------------------------------

    def add_plan(
        self,
        mission_id: int,
        seq: int,
        plan: str | Mapping[str, Any],
        *,
        created_at: datetime | None = None,
    ) -> PlanRecord:
        """Store another plan for route update ``seq`` (a re-plan): the next revision.

        Raises
        ------
        NotFoundError
            The mission has no route update ``seq``.
        """
        with self._write() as conn:
            exists = conn.execute(
                "SELECT 1 FROM route_updates WHERE mission_id = ? AND seq = ?", (mission_id, seq)
            ).fetchone()
            if exists is None:
                raise NotFoundError("seq", f"mission {mission_id} has no route update {seq}")
            return self._insert_plan(mission_id, seq, plan, created_at=created_at)

    def _insert_plan(
        self,
        mission_id: int,
        seq: int,
        plan: str | Mapping[str, Any],
        *,
        created_at: datetime | None = None,
    ) -> PlanRecord:
        row = self._conn.execute(
            "SELECT COALESCE(MAX(revision) + 1, 0) FROM plans WHERE mission_id = ? AND seq = ?",
            (mission_id, seq),
        ).fetchone()
        revision = int(row[0])
        data: dict[str, Any] = dict(json.loads(plan) if isinstance(plan, str) else plan)
        properties = dict(data.get("properties") or {})
        properties.update(mission=mission_id, seq=seq, revision=revision)
        data["properties"] = properties
        text = json.dumps(data, separators=(",", ":"), ensure_ascii=False)
        cur = self._conn.execute(
            "INSERT INTO plans (mission_id, seq, revision, geojson, created_at)"
            " VALUES (?, ?, ?, ?, ?)",
            (mission_id, seq, revision, text, _ts(created_at)),
        )
        found = self._conn.execute("SELECT * FROM plans WHERE id = ?", (cur.lastrowid,))
        return _plan(found.fetchone())

    def latest_plan(self, mission_id: int) -> PlanRecord | None:
        """The newest plan of the mission (highest seq, then highest revision)."""
        rows = self._read(
            "SELECT * FROM plans WHERE mission_id = ? ORDER BY seq DESC, revision DESC LIMIT 1",
            (mission_id,),
        )
        return _plan(rows[0]) if rows else None

    def plan_for_seq(self, mission_id: int, seq: int) -> PlanRecord | None:
        """The latest revision of the plan answering route update ``seq``."""
        rows = self._read(
            "SELECT * FROM plans WHERE mission_id = ? AND seq = ? ORDER BY revision DESC LIMIT 1",
            (mission_id, seq),
        )
        return _plan(rows[0]) if rows else None

    def plans_after(
        self, mission_id: int, after_seq: int = -1, *, limit: int = 100
    ) -> list[PlanRecord]:
        """Plans with ``seq > after_seq``, every revision, oldest first, at most ``limit``."""
        rows = self._read(
            "SELECT * FROM plans WHERE mission_id = ? AND seq > ? ORDER BY seq, revision LIMIT ?",
            (mission_id, after_seq, limit),
        )
        return [_plan(row) for row in rows]

    # -- command log ----------------------------------------------------------------------

    def log_command(
        self,
        vehicle: str,
        command: str,
        payload: str | Mapping[str, Any] | None = None,
        *,
        mission_id: int | None = None,
        result: str | None = None,
        error: str | None = None,
        sent_at: datetime | None = None,
    ) -> CommandRecord:
        """Record a command as sent; give ``result`` now or later (:meth:`finish_command`)."""
        finished = _ts(None) if result is not None else None
        with self._write() as conn:
            cur = conn.execute(
                "INSERT INTO commands (mission_id, vehicle, command, payload, sent_at,"
                " result, error, finished_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    mission_id,
                    vehicle,
                    command,
                    _json_text(payload),
                    _ts(sent_at),
                    result,
                    error,
                    finished,
                ),
            )
            return self._command_by_id(int(cur.lastrowid or 0))

    def finish_command(
        self,
        command_id: int,
        result: str,
        error: str | None = None,
        *,
        finished_at: datetime | None = None,
    ) -> CommandRecord:
        """Set a logged command's result (``"ok"``, ``"refused"``, ``"timeout"``, ...)."""
        with self._write() as conn:
            cur = conn.execute(
                "UPDATE commands SET result = ?, error = ?, finished_at = ? WHERE id = ?",
                (result, error, _ts(finished_at), command_id),
            )
            if cur.rowcount != 1:
                raise NotFoundError("command_id", f"no command {command_id}")
            return self._command_by_id(command_id)

    def commands(
        self, *, mission_id: int | None = None, vehicle: str | None = None, limit: int = 1000
    ) -> list[CommandRecord]:
        """The command log, oldest first, optionally for one mission and/or vehicle."""
        rows = self._read(
            "SELECT * FROM commands WHERE (? IS NULL OR mission_id = ?)"
            " AND (? IS NULL OR vehicle = ?) ORDER BY id LIMIT ?",
            (mission_id, mission_id, vehicle, vehicle, limit),
        )
        return [_command(row) for row in rows]

    def _command_by_id(self, command_id: int) -> CommandRecord:
        row = self._conn.execute("SELECT * FROM commands WHERE id = ?", (command_id,))
        return _command(row.fetchone())


def _mission(row: sqlite3.Row, specs: OrderedDict[int, dict[str, Any]]) -> MissionRecord:
    """The record of a mission row; its spec parsed once (a mission's spec never changes, and
    a real city's is megabytes of JSON) and handed out as a shallow copy."""
    latest = row["latest_seq"]
    key = int(row["id"])
    spec = specs.get(key)
    if spec is None:
        spec = specs[key] = json.loads(row["spec"])
        while len(specs) > _SPEC_CACHE:
            specs.popitem(last=False)
    specs.move_to_end(key)
    return MissionRecord(
        id=key,
        name=str(row["name"]),
        spec=dict(spec),
        created_at=datetime.fromisoformat(row["created_at"]),
        latest_seq=None if latest is None else int(latest),
    )


def _update(row: sqlite3.Row) -> RouteUpdateRecord:
    return RouteUpdateRecord(
        id=int(row["id"]),
        mission_id=int(row["mission_id"]),
        seq=int(row["seq"]),
        body=str(row["body"]),
        body_hash=str(row["body_hash"]),
        received_at=datetime.fromisoformat(row["received_at"]),
    )


def _plan(row: sqlite3.Row) -> PlanRecord:
    return PlanRecord(
        id=int(row["id"]),
        mission_id=int(row["mission_id"]),
        seq=int(row["seq"]),
        revision=int(row["revision"]),
        geojson=str(row["geojson"]),
        created_at=datetime.fromisoformat(row["created_at"]),
    )


def _command(row: sqlite3.Row) -> CommandRecord:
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
    )
