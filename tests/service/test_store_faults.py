"""A database that cannot be written (disk full, read-only, locked by another process): the
store answers UnavailableError with nothing applied, reads go on, the next write after the
condition clears succeeds; through the API that is a 503 and no planning state advances.

The conditions are SQLite's own, on real files:

- **disk full**: ``PRAGMA max_page_count`` at (or just above) the current page count, on
  the store's connection. SQLite then fails the write with ``SQLITE_FULL``, the code and the
  automatic rollback a full file system gives (checked once on a 512 kB tmpfs filled up:
  ``SQLITE_FULL``, transaction rolled back); raising the limit again is freeing space.
- **read-only**: ``PRAGMA query_only = ON`` on the store's connection, which fails every
  write with ``SQLITE_READONLY``. Of the ways to make the file read-only under a running
  service it is the one that reaches the service's own, already-open connection:
  ``chmod`` does not affect an open descriptor (nor root), a ``mode=ro`` URI is another
  connection (the service's stays writable), and remounting the file system read-only is
  refused while files on it are open for writing (and needs privileges CI lacks).
- **locked**: another process holds the write lock (``BEGIN IMMEDIATE``) past the store's
  ``timeout_s``: ``SQLITE_BUSY``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from pydantic import SecretStr

from service.errors import UnavailableError
from service.settings import Settings
from service.store import SCHEMA_VERSION, SeqConflictError, SeqStatus, Store, body_hash
from tests.service.mission_helpers import mission_app

SPEC = {"name": "parade", "robots": 2, "vehicles": ["d1", "d2"]}
NOTHING_STORED = "nothing of this request was stored"


def _route(seq: int) -> str:
    return json.dumps(
        {
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": [[2.32, 48.86], [2.33, 48.87]]},
            "properties": {"seq": seq},
        }
    )


def _plan(size: int = 0) -> dict[str, Any]:
    # ``size`` bytes of guards: a real plan of a few vehicles is 5-50 kB, more than a page
    features = [{"type": "Feature", "geometry": None, "properties": {"pad": "x" * size}}]
    return {"type": "FeatureCollection", "features": features, "properties": {}}


def _pragma(store: Store, sql: str) -> Any:
    """Run a PRAGMA on the store's own connection (the faults are per connection)."""
    with store._lock:
        return store._conn.execute(sql).fetchone()


def _disk_full(store: Store, spare_pages: int = 0) -> None:
    limit = int(_pragma(store, "PRAGMA page_count")[0]) + spare_pages
    assert int(_pragma(store, f"PRAGMA max_page_count = {limit}")[0]) == limit


def _space_freed(store: Store) -> None:
    _pragma(store, "PRAGMA max_page_count = 4294967294")


def _stored(path: Path, mission_id: int) -> tuple[list[int], list[tuple[int, int]]]:
    """Seqs and (seq, revision) of plans as another connection sees them on disk."""
    with Store(path) as other:
        seqs = [u.seq for u in other.route_updates(mission_id)]
        plans = [(p.seq, p.revision) for p in other.plans_after(mission_id)]
    return seqs, plans


@pytest.fixture
def faults() -> list[str]:
    return []


@pytest.fixture
def store(tmp_path: Path, faults: list[str]) -> Iterator[Store]:
    with Store(tmp_path / "store.db", on_fault=faults.append) as s:
        yield s


def test_disk_full_mid_transaction_stores_nothing_and_recovers(
    store: Store, tmp_path: Path, faults: list[str]
) -> None:
    """The route update row fits, its plan does not: SQLITE_FULL, both rolled back, reads
    answer; once space is back the same update is stored with its plan."""
    mission = store.create_mission("m", SPEC)
    store.add_route_update(mission.id, 1, _route(1), body_hash(_route(1)), plan=_plan(100))
    statements: list[str] = []
    store._conn.set_trace_callback(statements.append)
    _disk_full(store, spare_pages=1)
    with pytest.raises(UnavailableError) as info:
        store.add_route_update(mission.id, 2, _route(2), body_hash(_route(2)), plan=_plan(40_000))
    store._conn.set_trace_callback(None)
    error = info.value
    assert error.field == "store" and error.retry_after_s == 5
    assert "disk is full" in error.reason and "SQLITE_FULL" in error.reason
    assert NOTHING_STORED in error.reason
    assert isinstance(error.__cause__, Exception)
    # the update's own row went in before the plan failed: a half-applied write, undone
    # (SQLite traces a statement again when it re-prepares it, hence the dict)
    inserts = dict.fromkeys(s.split(" (")[0] for s in statements if s.startswith("INSERT"))
    assert list(inserts) == ["INSERT INTO route_updates", "INSERT INTO plans"]
    assert (store.store_errors, faults) == (1, ["SQLITE_FULL"])

    assert store.require_mission(mission.id).latest_seq == 1
    assert store.check_route_seq(mission.id, 2, body_hash(_route(2))).status is SeqStatus.NEW
    assert [p.seq for p in store.plans_after(mission.id)] == [1]
    assert _stored(tmp_path / "store.db", mission.id) == ([1], [(1, 0)])
    assert store.count_commands() == 0 and store.schema_version == SCHEMA_VERSION
    # a refusal that is the request's fault is not a store fault
    with pytest.raises(SeqConflictError):
        store.add_route_update(mission.id, 1, _route(9), body_hash(_route(9)))
    assert store.store_errors == 1

    _space_freed(store)
    accepted = store.add_route_update(
        mission.id, 2, _route(2), body_hash(_route(2)), plan=_plan(40_000)
    )
    assert accepted.created and accepted.plan is not None and accepted.plan.revision == 0
    assert _stored(tmp_path / "store.db", mission.id) == ([1, 2], [(1, 0), (2, 0)])
    assert store.store_errors == 1


def test_every_kind_of_write_fails_cleanly_on_a_full_disk(store: Store, faults: list[str]) -> None:
    """Missions, re-plans and the command log: each a 503 with nothing stored, each counted."""
    mission = store.create_mission("m", SPEC)
    store.add_route_update(mission.id, 1, _route(1), body_hash(_route(1)), plan=_plan())
    sent = store.log_command("d1", "goto", {"lat": 48.86}, mission_id=mission.id)
    big = {"name": "city", "pad": "x" * 40_000}
    _disk_full(store)
    writes: list[Callable[[], object]] = [
        lambda: store.create_mission("city", big),
        lambda: store.add_plan(mission.id, 1, _plan(40_000)),
        lambda: store.log_command("d1", "goto", {"pad": "x" * 40_000}, actor="ops"),
    ]
    for write in writes:
        with pytest.raises(UnavailableError, match="SQLITE_FULL"):
            write()
    assert faults == ["SQLITE_FULL"] * 3 and store.store_errors == 3
    assert store.count_missions() == 1
    assert [(p.seq, p.revision) for p in store.plans_after(mission.id)] == [(1, 0)]
    assert [c.id for c in store.commands()] == [sent.id]
    _space_freed(store)
    for write in writes:
        write()
    assert store.count_missions() == 2 and store.count_commands() == 2
    assert store.finish_command(sent.id, "ok").result == "ok"


def test_read_only_database_refuses_writes_and_serves_reads(
    store: Store, tmp_path: Path, faults: list[str]
) -> None:
    """SQLITE_READONLY: every write a 503 saying so, reads unchanged; writable again, the
    very same writes succeed."""
    mission = store.create_mission("m", SPEC)
    store.add_route_update(mission.id, 1, _route(1), body_hash(_route(1)), plan=_plan())
    sent = store.log_command("d1", "goto", {}, mission_id=mission.id)
    _pragma(store, "PRAGMA query_only = ON")
    writes: list[Callable[[], object]] = [
        lambda: store.add_route_update(mission.id, 2, _route(2), body_hash(_route(2)), plan={}),
        lambda: store.create_mission("n", SPEC),
        lambda: store.log_command("d2", "hold", {}),
        lambda: store.finish_command(sent.id, "ok"),
    ]
    for write in writes:
        with pytest.raises(UnavailableError) as info:
            write()
        assert "read-only" in info.value.reason and NOTHING_STORED in info.value.reason
    assert faults == ["SQLITE_READONLY"] * 4
    assert store.require_mission(mission.id).latest_seq == 1
    assert store.latest_plan(mission.id) is not None
    assert [c.result for c in store.commands()] == [None]
    assert _stored(tmp_path / "store.db", mission.id) == ([1], [(1, 0)])
    _pragma(store, "PRAGMA query_only = OFF")
    for write in writes:
        write()
    assert store.require_mission(mission.id).latest_seq == 2
    assert [c.result for c in store.commands()] == ["ok", None]
    assert store.store_errors == 4


_HOLD_LOCK = """
import sqlite3, sys
conn = sqlite3.connect(sys.argv[1], isolation_level=None)
conn.execute("BEGIN IMMEDIATE")
conn.execute(
    "INSERT INTO commands (vehicle, command, payload, sent_at)"
    " VALUES ('x', 'other', '{}', '2024-07-14T10:00:00+00:00')"
)
print("locked", flush=True)
sys.stdin.readline()
conn.execute("COMMIT")
"""


def test_write_lock_held_by_another_process(tmp_path: Path, faults: list[str]) -> None:
    """Another process holding the write lock past timeout_s: SQLITE_BUSY after about
    timeout_s (not the 5 s default), retry in 1 s; reads go on; the lock released, the
    write goes through and the other process's row is there too."""
    path = tmp_path / "store.db"
    with Store(path, timeout_s=0.3, on_fault=faults.append) as store:
        mission = store.create_mission("m", SPEC)
        holder = subprocess.Popen(
            [sys.executable, "-c", _HOLD_LOCK, str(path)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
            start = time.monotonic()
            with pytest.raises(UnavailableError) as info:
                store.add_route_update(mission.id, 1, _route(1), body_hash(_route(1)), plan={})
            waited = time.monotonic() - start
            assert 0.25 <= waited < 3.0
            assert "SQLITE_BUSY" in info.value.reason and info.value.retry_after_s == 1
            assert faults == ["SQLITE_BUSY"]
            assert store.require_mission(mission.id).latest_seq is None  # WAL: reads go on
            assert holder.stdin is not None
            holder.stdin.write("\n")
            holder.stdin.flush()
            assert holder.wait(timeout=10) == 0
        finally:
            if holder.poll() is None:
                holder.kill()
                holder.wait()
        assert store.add_route_update(mission.id, 1, _route(1), body_hash(_route(1))).created
        assert [c.command for c in store.commands()] == ["other"]
        assert store.store_errors == 1


def test_a_failing_fault_hook_does_not_hide_the_fault(tmp_path: Path) -> None:
    """The hook raising is logged; the caller still gets the UnavailableError, counted."""

    def broken(name: str) -> None:
        raise RuntimeError(f"metrics down ({name})")

    with Store(tmp_path / "store.db", on_fault=broken) as store:
        _pragma(store, "PRAGMA query_only = ON")
        with pytest.raises(UnavailableError, match="SQLITE_READONLY"):
            store.log_command("d1", "hold")
        assert store.store_errors == 1


# -- through the API ------------------------------------------------------------------------

ROUTE_1 = [[2.3200, 48.8650], [2.3210, 48.8652], [2.3230, 48.8655]]
# further east than seq 1 went: the mission places candidates for it (appended to its state)
ROUTE_2 = [[2.3210, 48.8652], [2.3230, 48.8655], [2.3252, 48.8659]]


def _comparable(plan: dict[str, Any]) -> dict[str, Any]:
    """The plan without its timing, the one member two runs of the same planning differ in."""
    out: dict[str, Any] = json.loads(json.dumps(plan))
    out["properties"].pop("compute_ms")
    return out


async def _first_steps(
    client: httpx.AsyncClient,
    headers: dict[str, str],
    mission: dict[str, Any],
    route_body: Callable[..., dict[str, Any]],
) -> tuple[int, dict[str, Any]]:
    created = await client.post("/v1/missions", json=mission, headers=headers)
    assert created.status_code == 201, created.text
    mid = int(created.json()["id"])
    first = await client.post(
        f"/v1/missions/{mid}/route", json=route_body(1, ROUTE_1), headers=headers
    )
    assert first.status_code == 200, first.text
    return mid, first.json()


@pytest.mark.parametrize("fault", ["disk_full", "read_only"])
async def test_route_update_during_a_fault_is_a_503_and_changes_nothing(
    fault: str,
    settings: Settings,
    tmp_path: Path,
    operator: dict[str, str],
    mission_body: Callable[..., dict[str, Any]],
    route_body: Callable[..., dict[str, Any]],
) -> None:
    """POST route during the fault: 503 with the unavailable body and Retry-After, no row,
    no plan, planning state not advanced, GETs answer; after recovery the same POST gets
    the plan a fresh service gives for the same history."""
    body = mission_body()
    async with mission_app(settings) as running:
        client = running.client
        mid, first = await _first_steps(client, operator, body, route_body)
        store: Store = running.app.state.store
        candidates = (await running.service.planning_state(mid)).n
        if fault == "disk_full":
            _disk_full(store)
        else:
            _pragma(store, "PRAGMA query_only = ON")

        answer = await client.post(
            f"/v1/missions/{mid}/route", json=route_body(2, ROUTE_2), headers=operator
        )
        assert answer.status_code == 503, answer.text
        assert answer.headers["Retry-After"] == "5"
        error = answer.json()
        assert error["error"] == "unavailable" and len(error["detail"]) == 1
        detail = error["detail"][0]
        assert (detail["field"], detail["type"]) == ("store", "unavailable")
        assert NOTHING_STORED in detail["reason"]
        assert ("SQLITE_FULL" if fault == "disk_full" else "SQLITE_READONLY") in detail["reason"]
        if fault == "read_only":
            # (on a full disk a mission this small still fits in the pages' free space)
            refused = await client.post("/v1/missions", json=body, headers=operator)
            assert refused.status_code == 503 and refused.json()["error"] == "unavailable"

        assert [u.seq for u in store.route_updates(mid)] == [1]
        assert [(p.seq, p.revision) for p in store.plans_after(mid)] == [(1, 0)]
        assert _stored(settings.db_path, mid) == ([1], [(1, 0)])
        assert (await running.service.planning_state(mid)).n == candidates
        assert store.store_errors == (2 if fault == "read_only" else 1)
        mission = await client.get(f"/v1/missions/{mid}", headers=operator)
        assert mission.status_code == 200 and mission.json()["latest_seq"] == 1
        latest = await client.get(f"/v1/missions/{mid}/plans/latest", headers=operator)
        assert latest.status_code == 200 and latest.json() == first
        listed = await client.get("/v1/missions", headers=operator)
        assert listed.status_code == 200 and listed.json()["count"] == 1
        assert (await client.get("/healthz")).status_code == 200

        if fault == "disk_full":
            _space_freed(store)
        else:
            _pragma(store, "PRAGMA query_only = OFF")
        recovered = await client.post(
            f"/v1/missions/{mid}/route", json=route_body(2, ROUTE_2), headers=operator
        )
        assert recovered.status_code == 200, recovered.text
        assert (await running.service.planning_state(mid)).n > candidates
        assert _stored(settings.db_path, mid) == ([1, 2], [(1, 0), (2, 0)])

    fresh = Settings(db_path=tmp_path / "fresh.db", tokens=SecretStr(_tokens(settings)))
    async with mission_app(fresh) as other:
        fresh_mid, fresh_first = await _first_steps(other.client, operator, body, route_body)
        again = await other.client.post(
            f"/v1/missions/{fresh_mid}/route", json=route_body(2, ROUTE_2), headers=operator
        )
        assert again.status_code == 200
    assert fresh_mid == mid and _comparable(fresh_first) == _comparable(first)
    assert _comparable(again.json()) == _comparable(recovered.json())


def _tokens(settings: Settings) -> str:
    assert settings.tokens is not None
    return settings.tokens.get_secret_value()
