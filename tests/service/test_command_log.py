"""Who did what: the command log names the token behind every command, and
``GET /v1/missions/{id}/commands`` pages through it (simulated vehicles over real MAVLink)."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import httpx
from pydantic import SecretStr

from planner.scenarios import report_city
from service.actor import SERVICE_ACTOR
from service.scenario_geojson import scenario_mission_body, scenario_route_bodies
from service.settings import Settings
from tests.service.fleet_support import fleet_app, scenario_home, start_sims, wait_until

EVENT_CONTROL = "ec-5b2d8f1a9c7e3b6d0a4f2c8e"
ALICE = "al-9e1f3c7a2d8b6e0f4a1c5d9b"
OBSERVER = "ob-3c9a7e1d5f2b8c4a0e6d1f7b"


def _settings(tmp_path: Path) -> Settings:
    return Settings(
        db_path=tmp_path / "log.db",
        tokens=SecretStr(
            f"{EVENT_CONTROL}:operator:event-control,{ALICE}:operator:alice,"
            f"{OBSERVER}:observer:wall-screen"
        ),
    )


def _auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


async def _all_pages(
    client: httpx.AsyncClient, mission: int, *, order: str, limit: int
) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    cursor: int | None = None
    while True:
        params: dict[str, Any] = {"order": order, "limit": limit}
        if cursor is not None:
            params["after" if order == "asc" else "before"] = cursor
        page = await client.get(
            f"/v1/missions/{mission}/commands", params=params, headers=_auth(OBSERVER)
        )
        assert page.status_code == 200, page.text
        body = page.json()
        assert len(body["data"]) <= limit
        rows += body["data"]
        cursor = body["next"]
        if cursor is None:
            return rows


async def test_the_command_log_says_who_asked(tmp_path: Path) -> None:
    """Event control creates the mission and posts the route: its plan's take-offs and gotos
    are event control's; alice holds d1 by hand: that hold is alice's, logged under the
    mission d1 flies for; the observer pages the log both ways and sees no secret."""
    scenario = report_city()
    sims = start_sims(2, scenario_home(scenario.geodetic_origin, 30.0, 15.0), spacing_m=15.0)
    try:
        async with fleet_app(_settings(tmp_path), tmp_path / "f.toml", sims) as (client, fl):
            body = scenario_mission_body(
                scenario, vehicles=["d1", "d2"], robots=2, candidates=256, auto_dispatch=True
            )
            created = await client.post("/v1/missions", json=body, headers=_auth(EVENT_CONTROL))
            assert created.status_code == 201, created.text
            mission = created.json()["id"]
            route = scenario_route_bodies(scenario, steps=[0])[0]
            posted = await client.post(
                f"/v1/missions/{mission}/route", json=route, headers=_auth(EVENT_CONTROL)
            )
            assert posted.status_code == 200, posted.text
            store = fl.dispatcher.store

            def sent(command: str, vehicle: str) -> bool:
                return any(
                    c.command == command
                    for c in store.commands(mission_id=mission, vehicle=vehicle)
                )

            assert await wait_until(lambda: sent("takeoff", "d1") and sent("takeoff", "d2"), 20.0)
            await asyncio.sleep(0.5)
            held = await client.post(
                "/v1/fleet/d1/commands", json={"command": "hold"}, headers=_auth(ALICE)
            )
            assert held.json()["ok"], held.text

            rows = await _all_pages(client, mission, order="asc", limit=3)
            newest_first = await _all_pages(client, mission, order="desc", limit=4)
            # the pilots may log more while we page: compare the rows both walks saw
            last = rows[-1]["id"]
            back = [r["id"] for r in newest_first if r["id"] <= last]
            assert back == [r["id"] for r in reversed(rows)]
            full = await client.get(f"/v1/missions/{mission}/commands", headers=_auth(OBSERVER))
            # rows may be added while we page (the pilots keep flying): compare the prefix
            assert full.json()["count"] >= len(rows) >= 5
            ids = [r["id"] for r in rows]
            assert ids == sorted(ids) and len(set(ids)) == len(ids)

            by_event_control = [r for r in rows if r["actor"] == "event-control"]
            assert {("takeoff", "d1"), ("takeoff", "d2")} <= {
                (r["command"], r["vehicle"]) for r in by_event_control
            }
            holds = [r for r in rows if r["command"] == "hold" and r["vehicle"] == "d1"]
            assert [h["actor"] for h in holds] == ["alice"]
            assert holds[0]["result"] == "ok" and holds[0]["payload"] == {"source": "api"}
            assert {r["actor"] for r in rows} <= {"event-control", "alice", SERVICE_ACTOR}
            for token in (EVENT_CONTROL, ALICE, OBSERVER):
                assert token not in full.text

            # the store says who created the mission and posted its route
            record = store.get_mission(mission)
            assert record is not None and record.created_by == "event-control"
            assert [u.actor for u in store.route_updates(mission)] == ["event-control"]

            # one vehicle's rows, the observer may read but not command, bad cursors, 404
            only = await client.get(
                f"/v1/missions/{mission}/commands",
                params={"vehicle": "d2"},
                headers=_auth(OBSERVER),
            )
            assert {r["vehicle"] for r in only.json()["data"]} == {"d2"}
            bad = await client.get(
                f"/v1/missions/{mission}/commands", params={"after": -1}, headers=_auth(OBSERVER)
            )
            assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "query.after"
            missing = await client.get("/v1/missions/999/commands", headers=_auth(OBSERVER))
            assert missing.status_code == 404
            anonymous = await client.get(f"/v1/missions/{mission}/commands")
            assert anonymous.status_code == 401
    finally:
        sims.stop()
