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
  The schema and its migrations are in :mod:`service.store_schema`; an older file is migrated
  in place when it is opened.
- Who did what: missions, route updates and commands carry the name of the token that asked
  for them (``created_by`` / ``actor``; None for the service's own commands and for rows
  from before schema 2). A name, never a secret: the store keeps whatever string it is given.

Faults
------
A write the database cannot take now -- disk full, read-only file, I/O error, a file that
cannot be opened, the write lock held by another process past ``timeout_s`` -- raises
:class:`~service.errors.UnavailableError` (``field="store"``, HTTP 503) after rolling the
transaction back: nothing of the request is stored. The connection stays open and usable;
reads go on working, and the first write after the condition clears succeeds (no restart).
Each such failure adds one to :attr:`Store.store_errors` and calls the ``on_fault`` hook with
the SQLite error name (for example ``"SQLITE_FULL"``), which the app can count as a metric.
Every other SQLite error (a constraint, a bug) propagates as it is.

Records (:mod:`service.store_records`) are frozen dataclasses; JSON columns are returned as
text (``body``, ``geojson``, ``payload``) or parsed (``MissionRecord.spec``). Timestamps are
timezone-aware UTC.
"""

from __future__ import annotations

import hashlib
import json
import logging
import sqlite3
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from service.errors import ConflictError, NotFoundError, ServiceError, UnavailableError
from service.store_coverage import CoverageHistory, CoverageMinute
from service.store_records import (
    CommandRecord,
    MissionRecord,
    PlanRecord,
    RouteAccepted,
    RouteUpdateRecord,
    SeqCheck,
    SeqStatus,
    command_of,
    mission_of,
    plan_of,
    update_of,
)
from service.store_schema import SCHEMA_VERSION, SchemaVersionError, install

# the records are part of the store's interface: callers import them from here
__all__ = [
    "SCHEMA_VERSION",
    "CommandRecord",
    "CoverageMinute",
    "MissionRecord",
    "PlanRecord",
    "RouteAccepted",
    "RouteUpdateRecord",
    "SeqCheck",
    "SeqConflictError",
    "SeqStatus",
    "Store",
    "StoreError",
    "UnknownMissionError",
    "body_hash",
]

logger = logging.getLogger(__name__)

#: Primary SQLite result codes meaning "the database cannot be used now", with what to say
#: and when to retry; extended codes (``SQLITE_IOERR_WRITE``, ``SQLITE_READONLY_DBMOVED``)
#: share their primary code's low byte.
_FAULTS: dict[int, tuple[str, int]] = {
    sqlite3.SQLITE_FULL: ("the disk is full", 5),
    sqlite3.SQLITE_READONLY: ("the database file is read-only", 5),
    sqlite3.SQLITE_IOERR: ("an I/O error", 5),
    sqlite3.SQLITE_CANTOPEN: ("the database file cannot be opened", 5),
    sqlite3.SQLITE_BUSY: ("another process held the database's write lock too long", 1),
    sqlite3.SQLITE_LOCKED: ("the database is locked", 1),
}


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


def _json_text(value: str | Mapping[str, Any] | None) -> str:
    if value is None:
        return "{}"
    if isinstance(value, str):
        json.loads(value)  # ValueError if not JSON
        return value
    return json.dumps(value, separators=(",", ":"), ensure_ascii=False)


class Store(CoverageHistory):
    """The service's SQLite database. Thread-safe; open once per process, close at exit.

    Parameters
    ----------
    path
        The database file; created (with its schema) if missing, migrated if older.
    timeout_s
        How long a write waits for another process holding the write lock before it fails
        with :class:`~service.errors.UnavailableError`.
    on_fault
        Called with the SQLite error name (``"SQLITE_FULL"``, ``"SQLITE_READONLY"``, ...) each
        time an operation fails with :class:`~service.errors.UnavailableError`; an exception
        it raises is logged and ignored.

    Attributes
    ----------
    store_errors
        How many operations failed that way since the store was opened.

    Raises
    ------
    StoreError
        The file is not a database, its schema is newer than this code, or it cannot be
        created or migrated (nothing of a failed migration is kept).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        timeout_s: float = 5.0,
        on_fault: Callable[[str], None] | None = None,
    ) -> None:
        self.path = Path(path)
        self.timeout_s = timeout_s
        self.on_fault = on_fault
        self.store_errors = 0
        self._lock = threading.RLock()
        self._specs: OrderedDict[int, dict[str, Any]] = OrderedDict()
        try:
            self._conn = sqlite3.connect(
                self.path, timeout=timeout_s, isolation_level=None, check_same_thread=False
            )
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: cannot open database: {exc}") from exc
        self._conn.row_factory = sqlite3.Row
        try:
            self._setup()
        except BaseException as exc:
            self._conn.close()
            if isinstance(exc, sqlite3.Error | UnavailableError | SchemaVersionError):
                raise StoreError(f"{self.path}: cannot open database: {exc}") from exc
            raise

    # -- lifecycle ------------------------------------------------------------------------

    def _setup(self) -> None:
        conn = self._conn
        conn.execute("PRAGMA foreign_keys = ON")
        conn.execute(f"PRAGMA busy_timeout = {max(0, round(self.timeout_s * 1000))}")
        mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            raise StoreError(f"{self.path}: cannot switch to WAL journal (got {mode})")
        conn.execute("PRAGMA synchronous = NORMAL")
        with self._write():  # BEGIN IMMEDIATE: two processes never both create or migrate
            found, version = install(conn)
        if found != version:
            logger.info(
                "database schema v%d %s",
                version,
                "created" if found == 0 else f"migrated from v{found}",
                extra={"db": str(self.path)},
            )

    @property
    def schema_version(self) -> int:
        with self._reading():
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
        """One write transaction: everything inside commits together or not at all.

        Raises :class:`~service.errors.UnavailableError` when the database cannot be written
        now (see the module docstring), after the rollback.
        """
        with self._lock:
            try:
                if self._conn.in_transaction:  # a rollback that failed last time
                    self._rollback()
                self._conn.execute("BEGIN IMMEDIATE")
                try:
                    yield self._conn
                    self._conn.execute("COMMIT")
                except BaseException:
                    self._rollback()
                    raise
            except sqlite3.Error as exc:
                fault = self._fault(exc, "written")
                if fault is None:
                    raise
                raise fault from exc

    def _rollback(self) -> None:
        # SQLite rolls the whole transaction back by itself after some errors (SQLITE_FULL,
        # SQLITE_IOERR): then there is nothing left to roll back
        if not self._conn.in_transaction:
            return
        try:
            self._conn.execute("ROLLBACK")
        except sqlite3.Error:
            # the next _write tries again before it begins; the error that brought us here
            # is what the caller must see
            logger.exception("rollback failed", extra={"db": str(self.path)})

    @contextmanager
    def _reading(self) -> Iterator[sqlite3.Connection]:
        """Hold the lock for reads; a database that cannot be read now is a 503 too."""
        with self._lock:
            try:
                yield self._conn
            except sqlite3.Error as exc:
                fault = self._fault(exc, "read")
                if fault is None:
                    raise
                raise fault from exc

    def _read(self, sql: str, params: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        with self._reading() as conn:
            return conn.execute(sql, params).fetchall()

    def _fault(self, exc: sqlite3.Error, done: str) -> UnavailableError | None:
        """The 503 for an SQLite error meaning "cannot be used now", else None; counted."""
        code = getattr(exc, "sqlite_errorcode", None)
        if not isinstance(code, int) or code & 0xFF not in _FAULTS:
            return None
        what, retry_s = _FAULTS[code & 0xFF]
        name = str(getattr(exc, "sqlite_errorname", code))
        self.store_errors += 1
        logger.error(
            "database cannot be %s: %s (%s: %s)",
            done,
            what,
            name,
            exc,
            extra={"db": str(self.path), "sqlite_error": name},
        )
        if self.on_fault is not None:
            try:
                self.on_fault(name)
            except Exception:
                logger.exception("store fault hook failed")
        applied = "nothing of this request was stored" if done == "written" else "nothing changed"
        return UnavailableError(
            "store",
            f"the database cannot be {done} now: {what} ({name}); {applied}, retry in {retry_s} s",
            retry_after_s=retry_s,
        )

    # -- missions -------------------------------------------------------------------------

    def create_mission(
        self,
        name: str,
        spec: str | Mapping[str, Any],
        *,
        created_at: datetime | None = None,
        actor: str | None = None,
    ) -> MissionRecord:
        """Store a new mission; ``spec`` is its validated :class:`MissionCreate` as JSON,
        ``actor`` the name of the token that created it."""
        text = _json_text(spec)
        with self._write() as conn:
            cur = conn.execute(
                "INSERT INTO missions (name, spec, created_at, created_by) VALUES (?, ?, ?, ?)",
                (name, text, _ts(created_at), actor),
            )
            mission_id = int(cur.lastrowid or 0)
        record = self.get_mission(mission_id)
        assert record is not None
        logger.info("mission created", extra={"mission": mission_id})
        return record

    def get_mission(self, mission_id: int) -> MissionRecord | None:
        with self._reading():
            rows = self._read(
                "SELECT m.*, (SELECT MAX(seq) FROM route_updates r WHERE r.mission_id = m.id)"
                " AS latest_seq FROM missions m WHERE m.id = ?",
                (mission_id,),
            )
            return mission_of(rows[0], self._specs) if rows else None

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
        with self._reading():
            return [mission_of(row, self._specs) for row in rows]

    def count_missions(self) -> int:
        return int(self._read("SELECT COUNT(*) FROM missions")[0][0])

    # -- route updates --------------------------------------------------------------------

    def check_route_seq(self, mission_id: int, seq: int, body_hash: str) -> SeqCheck:
        """Classify an incoming update before planning it (see :class:`SeqStatus`).

        Raises :class:`UnknownMissionError` for an unknown mission.
        """
        with self._reading():
            if not self._mission_exists(mission_id):
                raise UnknownMissionError(mission_id)
            return self._check_seq(mission_id, seq, body_hash)

    def _check_seq(self, mission_id: int, seq: int, digest: str) -> SeqCheck:
        latest = self._latest_seq(mission_id)
        rows = self._conn.execute(
            "SELECT * FROM route_updates WHERE mission_id = ? AND seq = ?", (mission_id, seq)
        ).fetchall()
        if rows:
            update = update_of(rows[0])
            if update.body_hash == digest:
                plan = self.plan_for_seq(mission_id, seq)
                return SeqCheck(SeqStatus.REPLAY, latest, update=update, plan=plan)
            return SeqCheck(SeqStatus.CONFLICT, latest)
        if latest is not None and seq <= latest:
            return SeqCheck(SeqStatus.CONFLICT, latest)
        return SeqCheck(SeqStatus.NEW, latest)

    def latest_seq(self, mission_id: int) -> int | None:
        """The highest seq of the mission's route updates, or None."""
        with self._reading():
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
        actor: str | None = None,
    ) -> RouteAccepted:
        """Store a route update as received and (optionally) its plan, in one transaction.

        An exact replay (same seq, same ``body_hash``) stores nothing and returns the stored
        update and its latest plan with ``created=False``. ``plan`` is stored as revision 0
        with ``properties.mission``/``seq``/``revision`` set by the store. ``actor`` is the
        name of the token that posted the update.

        Raises
        ------
        UnknownMissionError
            No such mission.
        SeqConflictError
            ``seq`` is not above the latest one, and this is not an exact replay.
        service.errors.UnavailableError
            The database cannot be written now; neither the update nor its plan is stored.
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
                "INSERT INTO route_updates (mission_id, seq, body, body_hash, received_at, actor)"
                " VALUES (?, ?, ?, ?, ?, ?)",
                (mission_id, seq, text, body_hash, _ts(received_at), actor),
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
        return [update_of(row) for row in rows]

    def latest_route_update(self, mission_id: int) -> RouteUpdateRecord | None:
        rows = self._read(
            "SELECT * FROM route_updates WHERE mission_id = ? ORDER BY seq DESC LIMIT 1",
            (mission_id,),
        )
        return update_of(rows[0]) if rows else None

    def _update_by_id(self, update_id: int) -> RouteUpdateRecord:
        row = self._conn.execute("SELECT * FROM route_updates WHERE id = ?", (update_id,))
        return update_of(row.fetchone())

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
        return plan_of(found.fetchone())

    def latest_plan(self, mission_id: int) -> PlanRecord | None:
        """The newest plan of the mission (highest seq, then highest revision)."""
        rows = self._read(
            "SELECT * FROM plans WHERE mission_id = ? ORDER BY seq DESC, revision DESC LIMIT 1",
            (mission_id,),
        )
        return plan_of(rows[0]) if rows else None

    def plan_for_seq(self, mission_id: int, seq: int) -> PlanRecord | None:
        """The latest revision of the plan answering route update ``seq``."""
        rows = self._read(
            "SELECT * FROM plans WHERE mission_id = ? AND seq = ? ORDER BY revision DESC LIMIT 1",
            (mission_id, seq),
        )
        return plan_of(rows[0]) if rows else None

    def plans_after(
        self, mission_id: int, after_seq: int = -1, *, limit: int = 100
    ) -> list[PlanRecord]:
        """Plans with ``seq > after_seq``, every revision, oldest first, at most ``limit``."""
        rows = self._read(
            "SELECT * FROM plans WHERE mission_id = ? AND seq > ? ORDER BY seq, revision LIMIT ?",
            (mission_id, after_seq, limit),
        )
        return [plan_of(row) for row in rows]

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
        actor: str | None = None,
    ) -> CommandRecord:
        """Record a command as sent; give ``result`` now or later (:meth:`finish_command`).

        ``actor`` is the name of the token whose request sent it; None for a command the
        service decided itself (a plan's dispatch, a failsafe hold).
        """
        finished = _ts(None) if result is not None else None
        with self._write() as conn:
            cur = conn.execute(
                "INSERT INTO commands (mission_id, vehicle, command, payload, sent_at,"
                " result, error, finished_at, actor) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    mission_id,
                    vehicle,
                    command,
                    _json_text(payload),
                    _ts(sent_at),
                    result,
                    error,
                    finished,
                    actor,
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
        self,
        *,
        mission_id: int | None = None,
        vehicle: str | None = None,
        after_id: int | None = None,
        before_id: int | None = None,
        newest_first: bool = False,
        limit: int = 1000,
    ) -> list[CommandRecord]:
        """A page of the command log, optionally for one mission and/or vehicle.

        Oldest first (``newest_first=False``) or newest first; only ids above ``after_id``
        and below ``before_id``, at most ``limit``. To page forward pass the last id seen as
        ``after_id``; backward (newest first), as ``before_id``.

        Raises
        ------
        ValueError
            ``limit`` is negative.
        """
        if limit < 0:
            raise ValueError(f"limit must be >= 0, got {limit}")
        where, params = _command_filter(mission_id, vehicle)
        if after_id is not None:
            where.append("id > ?")
            params.append(after_id)
        if before_id is not None:
            where.append("id < ?")
            params.append(before_id)
        # only the conditions given: a "? IS NULL OR ..." form would keep SQLite from the
        # (mission_id, id) and (vehicle, id) indexes, and the log grows all event long
        sql = "SELECT * FROM commands"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += f" ORDER BY id {'DESC' if newest_first else 'ASC'} LIMIT ?"
        rows = self._read(sql, (*params, limit))
        return [command_of(row) for row in rows]

    def count_commands(self, mission_id: int | None = None, vehicle: str | None = None) -> int:
        """How many commands the log holds, optionally for one mission and/or vehicle."""
        where, params = _command_filter(mission_id, vehicle)
        sql = "SELECT COUNT(*) FROM commands"
        if where:
            sql += " WHERE " + " AND ".join(where)
        return int(self._read(sql, tuple(params))[0][0])

    def _command_by_id(self, command_id: int) -> CommandRecord:
        row = self._conn.execute("SELECT * FROM commands WHERE id = ?", (command_id,))
        return command_of(row.fetchone())


def _command_filter(mission_id: int | None, vehicle: str | None) -> tuple[list[str], list[Any]]:
    where: list[str] = []
    params: list[Any] = []
    if mission_id is not None:
        where.append("mission_id = ?")
        params.append(mission_id)
    if vehicle is not None:
        where.append("vehicle = ?")
        params.append(vehicle)
    return where, params
