"""The SQLite schema of :mod:`service.store` and its migrations, by ``PRAGMA user_version``.

A new file gets :data:`SCHEMA` at :data:`SCHEMA_VERSION`. An older file is brought up to it
by :data:`MIGRATIONS`, one step per version, all inside the store's opening transaction
(``BEGIN IMMEDIATE``): a migration that fails half-way leaves the file exactly as it was, and
two processes opening the same old file never both migrate it. A newer file is refused.

Versions
--------
1. missions, route updates, plans, the command log.
2. who did what: ``missions.created_by``, ``route_updates.actor``, ``commands.actor`` (a
   token's name; NULL for rows from before, and for commands the service decided itself).
3. ``coverage_minutes``: realized coverage per mission per minute
   (:mod:`service.store_coverage`).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Mapping

#: Version of :data:`SCHEMA`, kept in ``PRAGMA user_version``.
SCHEMA_VERSION = 3

#: Realized coverage per mission per minute (version 3).
COVERAGE_TABLE: tuple[str, ...] = (
    """
CREATE TABLE coverage_minutes (
    id                INTEGER PRIMARY KEY AUTOINCREMENT,
    mission_id        INTEGER NOT NULL REFERENCES missions(id),
    minute            TEXT NOT NULL,
    observed_s        REAL NOT NULL CHECK (observed_s >= 0),
    realized_min_mean REAL NOT NULL,
    realized_min_low  REAL NOT NULL,
    planned_min_mean  REAL NOT NULL,
    ratio_mean        REAL,
    below_plan_s      REAL NOT NULL CHECK (below_plan_s >= 0),
    unseen_s          REAL NOT NULL CHECK (unseen_s >= 0)
)
""",
    "CREATE INDEX coverage_by_mission ON coverage_minutes (mission_id, minute)",
)

SCHEMA: tuple[str, ...] = (
    """
CREATE TABLE missions (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    name        TEXT NOT NULL,
    spec        TEXT NOT NULL CHECK (json_valid(spec)),
    created_at  TEXT NOT NULL,
    created_by  TEXT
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
    actor       TEXT,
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
    finished_at TEXT,
    actor       TEXT
)
""",
    "CREATE INDEX commands_by_vehicle ON commands (vehicle, id)",
    "CREATE INDEX commands_by_mission ON commands (mission_id, id)",
    *COVERAGE_TABLE,
)

#: ``MIGRATIONS[v]`` takes a file from version ``v`` to ``v + 1``. Columns are appended
#: (``ALTER TABLE ... ADD COLUMN``), so a migrated table ends up with the columns of a new one,
#: in the same order.
MIGRATIONS: Mapping[int, tuple[str, ...]] = {
    1: (
        "ALTER TABLE missions ADD COLUMN created_by TEXT",
        "ALTER TABLE route_updates ADD COLUMN actor TEXT",
        "ALTER TABLE commands ADD COLUMN actor TEXT",
    ),
    2: COVERAGE_TABLE,
}


class SchemaVersionError(Exception):
    """The file's schema is newer than this code (or from no known version)."""


def install(conn: sqlite3.Connection) -> tuple[int, int]:
    """Create or migrate the schema; call inside a write transaction.

    Returns
    -------
    tuple[int, int]
        The version the file was at and the one it is at now (:data:`SCHEMA_VERSION`).

    Raises
    ------
    SchemaVersionError
        The file's version is newer than :data:`SCHEMA_VERSION`.
    sqlite3.Error
        A statement failed (the caller rolls back: nothing changed).
    """
    found = int(conn.execute("PRAGMA user_version").fetchone()[0])
    if found > SCHEMA_VERSION or found < 0:
        raise SchemaVersionError(f"schema version {found}, this service knows {SCHEMA_VERSION}")
    if found == 0:
        for statement in SCHEMA:
            conn.execute(statement)
    else:
        for version in range(found, SCHEMA_VERSION):
            for statement in MIGRATIONS[version]:
                conn.execute(statement)
    if found != SCHEMA_VERSION:
        # user_version is part of the database header: it commits or rolls back with the rest
        conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
    return found, SCHEMA_VERSION
