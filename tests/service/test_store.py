"""Tests of service.store on a real SQLite file: durability, seq rules, atomicity, threads,
who did what, paging the command log, and the migration of a schema 1 file."""

from __future__ import annotations

import json
import sqlite3
import threading
from pathlib import Path
from typing import Any

import pytest

from service.errors import NotFoundError
from service.store import (
    SCHEMA_VERSION,
    SeqConflictError,
    SeqStatus,
    Store,
    StoreError,
    UnknownMissionError,
    body_hash,
)

SPEC = {"name": "parade", "robots": 2, "vehicles": ["d1", "d2"]}


def _route(seq: int, lon: float = 2.32) -> str:
    return json.dumps(
        {
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": [[lon, 48.86], [2.33, 48.87]]},
            "properties": {"seq": seq},
        }
    )


def _plan(min_coverage: float = 1.0) -> dict[str, Any]:
    return {
        "type": "FeatureCollection",
        "features": [],
        "properties": {"min_coverage": min_coverage},
    }


@pytest.fixture
def db(tmp_path: Path) -> Path:
    return tmp_path / "store.db"


@pytest.fixture
def store(db: Path) -> Any:
    with Store(db) as s:
        yield s


def test_schema_wal_and_foreign_keys(store: Store, db: Path) -> None:
    """A new file gets the schema version, WAL journal, and enforced foreign keys."""
    assert store.schema_version == SCHEMA_VERSION
    raw = sqlite3.connect(db)
    try:
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        raw.execute("PRAGMA foreign_keys = ON")
        with pytest.raises(sqlite3.IntegrityError):
            raw.execute(
                "INSERT INTO plans (mission_id, seq, revision, geojson, created_at)"
                " VALUES (99, 1, 0, '{}', 'now')"
            )
    finally:
        raw.close()


def test_database_refuses_a_seq_that_does_not_increase(store: Store, db: Path) -> None:
    """The ordering rule lives in the DB too: a raw insert of a lower seq is aborted."""
    mission = store.create_mission("m", SPEC)
    store.add_route_update(mission.id, 5, _route(5), body_hash(_route(5)))
    raw = sqlite3.connect(db)
    try:
        for seq in (5, 4):
            with pytest.raises(sqlite3.IntegrityError):
                raw.execute(
                    "INSERT INTO route_updates (mission_id, seq, body, body_hash, received_at)"
                    " VALUES (?, ?, '{}', 'h', 'now')",
                    (mission.id, seq),
                )
    finally:
        raw.close()


def test_restart_on_the_same_file_loses_nothing(db: Path) -> None:
    """Missions, route updates, plans and the command log survive a close/reopen; seq goes on."""
    with Store(db) as first:
        mission = first.create_mission("m", SPEC)
        for seq in (1, 2, 3):
            first.add_route_update(
                mission.id, seq, _route(seq), body_hash(_route(seq)), plan=_plan(seq / 10)
            )
        first.add_plan(mission.id, 3, _plan(0.25))
        command = first.log_command("d1", "goto", {"lat": 48.86}, mission_id=mission.id)
        first.finish_command(command.id, "ok")
    with Store(db) as second:
        again = second.require_mission(mission.id)
        assert again.spec == SPEC and again.latest_seq == 3
        assert [u.seq for u in second.route_updates(mission.id)] == [1, 2, 3]
        assert second.route_updates(mission.id)[0].body == _route(1)
        plans = second.plans_after(mission.id)
        assert [(p.seq, p.revision) for p in plans] == [(1, 0), (2, 0), (3, 0), (3, 1)]
        latest = second.latest_plan(mission.id)
        assert (
            latest is not None and json.loads(latest.geojson)["properties"]["min_coverage"] == 0.25
        )
        logged = second.commands(vehicle="d1")
        assert [(c.command, c.result) for c in logged] == [("goto", "ok")]
        assert json.loads(logged[0].payload) == {"lat": 48.86}
        with pytest.raises(SeqConflictError):
            second.add_route_update(mission.id, 3, _route(99), body_hash(_route(99)))
        assert second.add_route_update(mission.id, 4, _route(4), body_hash(_route(4))).created


def test_replay_returns_the_stored_plan_and_stores_nothing(store: Store) -> None:
    """Same seq, same body: the stored update and its latest plan, created=False."""
    mission = store.create_mission("m", SPEC)
    body = _route(1)
    first = store.add_route_update(mission.id, 1, body, body_hash(body), plan=_plan())
    assert first.created and first.plan is not None
    # same JSON, other spacing and key order: the canonical hash matches
    respaced = json.dumps(json.loads(body), indent=2, sort_keys=True)
    check = store.check_route_seq(mission.id, 1, body_hash(respaced))
    assert check.status is SeqStatus.REPLAY and check.plan == first.plan
    again = store.add_route_update(mission.id, 1, respaced, body_hash(respaced), plan=_plan(0.0))
    assert not again.created and again.plan == first.plan
    assert len(store.route_updates(mission.id)) == 1
    assert len(store.plans_after(mission.id)) == 1


@pytest.mark.parametrize(("seq", "lon"), [(2, 2.99), (1, 2.99), (0, 2.32)])
def test_stale_or_reused_seq_is_a_conflict(store: Store, seq: int, lon: float) -> None:
    """Seq 2 with another body, or a seq below the latest: CONFLICT, 409 error, no change."""
    mission = store.create_mission("m", SPEC)
    for s in (1, 2):
        store.add_route_update(mission.id, s, _route(s), body_hash(_route(s)), plan=_plan())
    body = _route(seq, lon)
    assert store.check_route_seq(mission.id, seq, body_hash(body)).status is SeqStatus.CONFLICT
    with pytest.raises(SeqConflictError) as info:
        store.add_route_update(mission.id, seq, body, body_hash(body), plan=_plan())
    assert info.value.latest_seq == 2 and info.value.field == "body.properties.seq"
    assert [u.seq for u in store.route_updates(mission.id)] == [1, 2]
    assert len(store.plans_after(mission.id)) == 2


def test_replay_of_an_older_seq_answers_its_own_plan(store: Store) -> None:
    """An exact replay of seq 1 after seq 2 is still idempotent: seq 1's plan, not a 409."""
    mission = store.create_mission("m", SPEC)
    first = store.add_route_update(mission.id, 1, _route(1), body_hash(_route(1)), plan=_plan(0.1))
    store.add_route_update(mission.id, 2, _route(2), body_hash(_route(2)), plan=_plan(0.2))
    again = store.add_route_update(mission.id, 1, _route(1), body_hash(_route(1)))
    assert not again.created and again.plan == first.plan and again.update.seq == 1


def test_a_failure_mid_transaction_leaves_nothing(store: Store) -> None:
    """A plan that cannot be stored rolls the route update back with it."""
    mission = store.create_mission("m", SPEC)
    with pytest.raises(ValueError):
        store.add_route_update(mission.id, 1, _route(1), body_hash(_route(1)), plan="{not json")
    assert store.route_updates(mission.id) == []
    assert store.require_mission(mission.id).latest_seq is None
    assert store.check_route_seq(mission.id, 1, body_hash(_route(1))).status is SeqStatus.NEW


def test_plan_properties_are_set_by_the_store(store: Store) -> None:
    """Stored plan GeoJSON carries the mission, seq and revision of its record."""
    mission = store.create_mission("m", SPEC)
    accepted = store.add_route_update(mission.id, 7, _route(7), body_hash(_route(7)), plan=_plan())
    assert accepted.plan is not None
    replan = store.add_plan(mission.id, 7, json.dumps(_plan(0.5)))
    for record, revision in ((accepted.plan, 0), (replan, 1)):
        props = json.loads(record.geojson)["properties"]
        assert (props["mission"], props["seq"], props["revision"]) == (mission.id, 7, revision)
        assert record.revision == revision
    assert store.plan_for_seq(mission.id, 7) == replan
    assert store.plans_after(mission.id, after_seq=7) == []


def test_unknown_mission_and_unknown_seq(store: Store) -> None:
    """Unknown mission -> UnknownMissionError (404); re-plan of a missing seq -> NotFoundError."""
    with pytest.raises(UnknownMissionError):
        store.add_route_update(42, 1, _route(1), body_hash(_route(1)))
    with pytest.raises(UnknownMissionError):
        store.check_route_seq(42, 1, "h")
    assert store.get_mission(42) is None
    mission = store.create_mission("m", SPEC)
    with pytest.raises(NotFoundError):
        store.add_plan(mission.id, 1, _plan())
    with pytest.raises(NotFoundError):
        store.finish_command(12345, "ok")


def test_command_log_filters_and_results(store: Store) -> None:
    """The log keeps order, filters by mission and vehicle, records results and errors."""
    a = store.create_mission("a", SPEC)
    sent = store.log_command("d1", "takeoff", {"alt_rel_m": 30}, mission_id=a.id)
    assert sent.result is None and sent.finished_at is None
    store.log_command("d2", "hold", None, result="refused", error="DENIED")
    done = store.finish_command(sent.id, "timeout", "no ack in 5 s")
    assert (done.result, done.error) == ("timeout", "no ack in 5 s")
    assert done.finished_at is not None and done.finished_at >= done.sent_at
    assert [c.vehicle for c in store.commands()] == ["d1", "d2"]
    assert [c.vehicle for c in store.commands(mission_id=a.id)] == ["d1"]
    assert [c.error for c in store.commands(vehicle="d2")] == ["DENIED"]


def test_concurrent_writers_on_one_store(store: Store) -> None:
    """Threads racing on one mission's seqs: each seq is stored exactly once, no other error."""
    mission = store.create_mission("m", SPEC)
    own = [store.create_mission(f"own{i}", SPEC) for i in range(4)]
    winners: list[int] = []
    errors: list[BaseException] = []
    lock = threading.Lock()
    barrier = threading.Barrier(8)

    def racer(worker: int) -> None:
        barrier.wait()
        for seq in range(1, 21):
            body = _route(seq, 2.32 + worker * 1e-4)  # every worker has its own body
            try:
                store.add_route_update(mission.id, seq, body, body_hash(body), plan=_plan())
                with lock:
                    winners.append(seq)
            except SeqConflictError:
                pass
            except BaseException as exc:  # pragma: no cover - reported below
                errors.append(exc)

    def owner(index: int) -> None:
        barrier.wait()
        target = own[index].id
        try:
            for seq in range(1, 21):
                store.add_route_update(target, seq, _route(seq), body_hash(_route(seq)))
                store.log_command(f"d{index}", "goto", {"seq": seq}, mission_id=target)
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=racer, args=(i,)) for i in range(4)]
    threads += [threading.Thread(target=owner, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert errors == []
    stored = [u.seq for u in store.route_updates(mission.id)]
    assert stored == sorted(set(winners)) and len(winners) == len(stored)
    assert stored == sorted(stored) and stored[-1] == max(winners)
    for m in own:
        assert len(store.route_updates(m.id)) == 20
        assert len(store.commands(mission_id=m.id)) == 20


def test_two_connections_on_one_file(db: Path) -> None:
    """Two Store objects (as two processes would) interleave writes without losing any."""
    with Store(db) as a, Store(db) as b:
        mission = a.create_mission("m", SPEC)

        def write(store: Store, vehicle: str) -> None:
            for i in range(25):
                store.log_command(vehicle, "goto", {"i": i}, mission_id=mission.id)

        threads = [
            threading.Thread(target=write, args=(a, "d1")),
            threading.Thread(target=write, args=(b, "d2")),
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30)
        assert len(a.commands(vehicle="d2")) == 25
        assert len(b.commands(vehicle="d1")) == 25


def test_refuses_a_newer_schema_and_a_non_database(tmp_path: Path) -> None:
    """A file from a newer service, or not SQLite at all, is a StoreError, not a crash later."""
    newer = tmp_path / "newer.db"
    raw = sqlite3.connect(newer)
    raw.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    raw.close()
    with pytest.raises(StoreError, match="schema version"):
        Store(newer)
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not a database at all" * 100)
    with pytest.raises(StoreError):
        Store(junk)


def test_actors_are_stored_with_what_they_did(db: Path) -> None:
    """Who created a mission, posted an update, sent a command is kept across a reopen;
    without an actor (the service's own commands) it is None."""
    with Store(db) as first:
        mission = first.create_mission("m", SPEC, actor="ops-alice")
        update = first.add_route_update(
            mission.id, 1, _route(1), body_hash(_route(1)), plan=_plan(), actor="control-post"
        )
        sent = first.log_command("d1", "hold", {}, mission_id=mission.id, actor="ops-bob")
        auto = first.log_command("d1", "goto", {"lat": 48.86}, mission_id=mission.id)
        assert (mission.created_by, update.update.actor) == ("ops-alice", "control-post")
        assert (sent.actor, auto.actor) == ("ops-bob", None)
        # a replay is not a new action: the update keeps its first poster
        again = first.add_route_update(
            mission.id, 1, _route(1), body_hash(_route(1)), actor="someone-else"
        )
        assert not again.created and again.update.actor == "control-post"
        assert first.create_mission("n", SPEC).created_by is None
    with Store(db) as second:
        assert second.require_mission(mission.id).created_by == "ops-alice"
        assert [m.created_by for m in second.list_missions()] == ["ops-alice", None]
        assert [u.actor for u in second.route_updates(mission.id)] == ["control-post"]
        latest = second.latest_route_update(mission.id)
        assert latest is not None and latest.actor == "control-post"
        done = second.finish_command(sent.id, "ok")
        assert done.actor == "ops-bob"
        assert [c.actor for c in second.commands(mission_id=mission.id)] == ["ops-bob", None]


def test_command_log_pages_both_ways(store: Store) -> None:
    """after_id/before_id/newest_first/limit walk the log without gaps or repeats, filters
    and counts agree."""
    a = store.create_mission("a", SPEC)
    b = store.create_mission("b", SPEC)
    for i in range(23):
        store.log_command(f"d{i % 3}", "goto", {"i": i}, mission_id=a.id if i % 2 else b.id)
    every = store.commands()
    assert [json.loads(c.payload)["i"] for c in every] == list(range(23))
    assert store.count_commands() == 23
    assert store.count_commands(mission_id=a.id) == 11
    assert store.count_commands(mission_id=a.id, vehicle="d1") == 4  # i = 1, 7, 13, 19
    assert store.count_commands(vehicle="nobody") == 0

    forward: list[int] = []
    after: int | None = None
    while page := store.commands(mission_id=a.id, after_id=after, limit=4):
        assert len(page) <= 4
        forward += [c.id for c in page]
        after = page[-1].id
    assert forward == [c.id for c in every if c.mission_id == a.id]

    backward: list[int] = []
    before: int | None = None
    while page := store.commands(mission_id=a.id, before_id=before, newest_first=True, limit=5):
        backward += [c.id for c in page]
        before = page[-1].id
    assert backward == forward[::-1]

    window = store.commands(after_id=every[4].id, before_id=every[9].id)
    assert [c.id for c in window] == [c.id for c in every[5:9]]
    newest = store.commands(vehicle="d2", newest_first=True, limit=2)
    assert [json.loads(c.payload)["i"] for c in newest] == [20, 17]
    assert store.commands(limit=0) == []
    with pytest.raises(ValueError, match="limit"):
        store.commands(limit=-1)


# The schema 1 DDL as released (service/store.py at 85565f2), frozen here: a file made
# with it is what a service upgraded in the field opens.
V1_DDL = (
    """CREATE TABLE missions (
    id INTEGER PRIMARY KEY AUTOINCREMENT, name TEXT NOT NULL,
    spec TEXT NOT NULL CHECK (json_valid(spec)), created_at TEXT NOT NULL)""",
    """CREATE TABLE route_updates (
    id INTEGER PRIMARY KEY AUTOINCREMENT, mission_id INTEGER NOT NULL REFERENCES missions(id),
    seq INTEGER NOT NULL CHECK (seq >= 0), body TEXT NOT NULL, body_hash TEXT NOT NULL,
    received_at TEXT NOT NULL, UNIQUE (mission_id, seq))""",
    """CREATE TRIGGER route_seq_increases BEFORE INSERT ON route_updates
WHEN NEW.seq <= (SELECT MAX(seq) FROM route_updates WHERE mission_id = NEW.mission_id)
BEGIN
    SELECT RAISE(ABORT, 'route seq must increase');
END""",
    """CREATE TABLE plans (
    id INTEGER PRIMARY KEY AUTOINCREMENT, mission_id INTEGER NOT NULL, seq INTEGER NOT NULL,
    revision INTEGER NOT NULL CHECK (revision >= 0),
    geojson TEXT NOT NULL CHECK (json_valid(geojson)), created_at TEXT NOT NULL,
    UNIQUE (mission_id, seq, revision),
    FOREIGN KEY (mission_id, seq) REFERENCES route_updates(mission_id, seq))""",
    """CREATE TABLE commands (
    id INTEGER PRIMARY KEY AUTOINCREMENT, mission_id INTEGER REFERENCES missions(id),
    vehicle TEXT NOT NULL, command TEXT NOT NULL,
    payload TEXT NOT NULL CHECK (json_valid(payload)), sent_at TEXT NOT NULL,
    result TEXT, error TEXT, finished_at TEXT)""",
    "CREATE INDEX commands_by_vehicle ON commands (vehicle, id)",
    "CREATE INDEX commands_by_mission ON commands (mission_id, id)",
)
NOW = "2024-07-14T10:00:00+00:00"


def _v1_file(path: Path, *extra_ddl: str) -> None:
    """A schema 1 database with one mission, two route updates with plans, one command."""
    raw = sqlite3.connect(path, isolation_level=None)
    try:
        raw.execute("PRAGMA journal_mode = WAL")
        for statement in (*V1_DDL, *extra_ddl):
            raw.execute(statement)
        raw.execute(
            "INSERT INTO missions (name, spec, created_at) VALUES ('old', ?, ?)",
            (json.dumps(SPEC), NOW),
        )
        for seq in (1, 2):
            raw.execute(
                "INSERT INTO route_updates (mission_id, seq, body, body_hash, received_at)"
                " VALUES (1, ?, ?, ?, ?)",
                (seq, _route(seq), body_hash(_route(seq)), NOW),
            )
            raw.execute(
                "INSERT INTO plans (mission_id, seq, revision, geojson, created_at)"
                " VALUES (1, ?, 0, ?, ?)",
                (seq, json.dumps(_plan(seq / 10)), NOW),
            )
        raw.execute(
            "INSERT INTO commands (mission_id, vehicle, command, payload, sent_at, result,"
            " finished_at) VALUES (1, 'd1', 'goto', '{}', ?, 'ok', ?)",
            (NOW, NOW),
        )
        raw.execute("PRAGMA user_version = 1")
    finally:
        raw.close()


def _columns(path: Path, table: str) -> list[str]:
    raw = sqlite3.connect(path)
    try:
        return [row[1] for row in raw.execute(f"PRAGMA table_info({table})")]
    finally:
        raw.close()


def test_a_schema_1_file_is_migrated_in_place(db: Path) -> None:
    """Opening a v1 file adds the actor columns (v2) and the coverage minutes (v3), keeps
    every row, and the rules go on."""
    _v1_file(db)
    with Store(db) as store:
        assert store.schema_version == SCHEMA_VERSION == 3
        mission = store.require_mission(1)
        assert (mission.name, mission.spec, mission.latest_seq) == ("old", SPEC, 2)
        assert mission.created_by is None
        assert [(u.seq, u.actor) for u in store.route_updates(1)] == [(1, None), (2, None)]
        assert [(p.seq, p.revision) for p in store.plans_after(1)] == [(1, 0), (2, 0)]
        assert [(c.command, c.result, c.actor) for c in store.commands()] == [("goto", "ok", None)]
        check = store.check_route_seq(1, 2, body_hash(_route(2)))
        assert check.status is SeqStatus.REPLAY and check.plan is not None
        with pytest.raises(SeqConflictError):
            store.add_route_update(1, 2, _route(9), body_hash(_route(9)))
        added = store.add_route_update(1, 3, _route(3), body_hash(_route(3)), actor="post-2")
        assert added.created and added.update.actor == "post-2"
        assert store.log_command("d1", "hold", mission_id=1, actor="ops").actor == "ops"
    # same columns, same order, as a file made at the current version
    fresh = db.with_name("fresh.db")
    Store(fresh).close()
    for table in ("missions", "route_updates", "plans", "commands", "coverage_minutes"):
        assert _columns(db, table) == _columns(fresh, table)
    with Store(db) as again:  # opened once more: nothing to migrate, nothing lost
        assert again.schema_version == SCHEMA_VERSION
        assert [u.actor for u in again.route_updates(1)] == [None, None, "post-2"]


def test_a_failed_migration_leaves_the_v1_file_as_it_was(db: Path) -> None:
    """A migration step that fails (here a v1 file someone already gave commands.actor) rolls
    the whole migration back: still v1, the columns added before the failure are gone."""
    _v1_file(db, "ALTER TABLE commands ADD COLUMN actor TEXT")
    before = {t: _columns(db, t) for t in ("missions", "route_updates", "commands")}
    with pytest.raises(StoreError, match="duplicate column"):
        Store(db)
    raw = sqlite3.connect(db)
    try:
        assert raw.execute("PRAGMA user_version").fetchone()[0] == 1
        assert raw.execute("SELECT COUNT(*) FROM route_updates").fetchone()[0] == 2
    finally:
        raw.close()
    assert {t: _columns(db, t) for t in before} == before
    assert "created_by" not in before["missions"]


def test_body_hash_is_canonical() -> None:
    """Key order and whitespace do not change the hash; content does; bad JSON is ValueError."""
    assert body_hash('{"a": 1, "b": [1, 2]}') == body_hash(b'{"b":[1,2],"a":1}')
    assert body_hash({"a": 1}) == body_hash('{"a":1}')
    assert body_hash('{"a": 1}') != body_hash('{"a": 2}')
    with pytest.raises(ValueError):
        body_hash("{nope")
