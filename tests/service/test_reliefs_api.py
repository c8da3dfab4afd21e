"""The relief view in the running service: a mission on simulated vehicles (MAVSDK over UDP
loopback), a guard's battery set low, its relief order shown with a launch before its reserve;
the spare with the order lost, the next spare gets it; the endpoint's roles, 404 and 422."""

from __future__ import annotations

import asyncio
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
from pydantic import SecretStr

from fleet.fleetfile import dump_fleet
from planner.scenarios import report_city
from service.events import Event, EventKind, Subscription
from service.relief_monitor import MONITOR_ATTR, ReliefMonitor
from service.scenario_geojson import scenario_mission_body, scenario_route_bodies
from service.settings import Settings
from tests.service.fleet_support import (
    at_guards,
    link,
    running_app,
    scenario_home,
    start_sims,
    wait_fleet_ready,
    wait_until,
)
from tests.service.mission_helpers import fields

OPERATOR = "op-7d1c2b9e8f4a6c3d5e0b1a2f"
OBSERVER = "ob-4e8a1c7d2b9f0e6a3c5d8b1f"
OP = {"Authorization": f"Bearer {OPERATOR}"}
OB = {"Authorization": f"Bearer {OBSERVER}"}


def _at(text: str) -> float:
    return datetime.fromisoformat(text).timestamp()


async def test_a_low_guard_gets_a_relief_before_its_reserve_and_a_lost_spare_passes_it_on(
    tmp_path: Path,
) -> None:
    """Two guards of four vehicles on station; one guard's battery set to 32 %: the schedule's
    first order relieves it, launched before it reaches its reserve (a 20 % default; the
    other guard's fleet-file 30 % is used for it). The spare with that order loses its link:
    it turns unavailable and the other spare gets the order; a ``relief`` event said so, the
    gauges show the guards kept and each vehicle's remaining seconds."""
    scenario = report_city()
    # PX4 all: its time_remaining follows a set_battery at once, where an estimate from the
    # observed fall (ArduPilot) would take a jump of 68 % for a drain (tests/service/
    # test_relief_view.py covers the estimate)
    home = scenario_home(scenario.geodetic_origin, 30.0, 15.0)
    sims = start_sims(4, home, autopilot="px4", spacing_m=15.0)
    specs = [replace(s, reserve_percent=30.0) if s.vehicle_id == "d2" else s for s in sims.specs()]
    fleet_file = tmp_path / "fleet.toml"
    fleet_file.write_text(dump_fleet(specs, header="relief test"))
    settings = Settings(
        db_path=tmp_path / "r.db",
        tokens=SecretStr(f"{OPERATOR}:operator,{OBSERVER}:observer"),
        fleet_file=fleet_file,
        relief_period_s=0.5,
        relief_fly=False,  # the view alone (tests/service/test_relief_flights.py flies them)
    )
    try:
        async with running_app(settings) as (app, client):
            fl = link(app)
            await wait_fleet_ready(fl, sims)
            body = scenario_mission_body(
                scenario, vehicles=["d1", "d2", "d3", "d4"], robots=2, candidates=256,
                auto_dispatch=True,
            )  # fmt: skip
            mission = (await client.post("/v1/missions", json=body, headers=OP)).json()["id"]
            route = scenario_route_bodies(scenario, steps=[0])[0]
            plan = (
                await client.post(f"/v1/missions/{mission}/route", json=route, headers=OP)
            ).json()
            guards = {
                f["properties"]["vehicle"]: f["geometry"]["coordinates"]
                for f in plan["features"]
                if f["properties"]["kind"] == "guard"
            }
            assert len(guards) == 2
            assert await wait_until(lambda: at_guards(fl, guards), 60.0)

            async def relief() -> dict[str, Any]:
                got = await client.get(f"/v1/missions/{mission}/reliefs", headers=OB)
                assert got.status_code == 200, got.text
                return dict(got.json()["relief"] or {})

            latest: dict[str, Any] = {}

            async def until(check: Any, timeout_s: float = 30.0) -> dict[str, Any]:
                end = asyncio.get_running_loop().time() + timeout_s
                while asyncio.get_running_loop().time() < end:
                    latest.update(await relief())
                    if latest.get("vehicles") and check(latest):
                        return latest
                    await asyncio.sleep(0.25)
                raise AssertionError(f"relief schedule never matched: {latest}")

            def states(r: dict[str, Any]) -> dict[str, str]:
                return {v["vehicle"]: v["state"] for v in r["vehicles"]}

            spares = sorted({"d1", "d2", "d3", "d4"} - set(guards))
            on_station = {v: "on_station" for v in guards}
            first = await until(
                lambda r: states(r) == {**on_station, **dict.fromkeys(spares, "ready")}
            )
            assert first["guards"] == 2 and first["flown"] is False
            lines = {v["vehicle"]: v for v in first["vehicles"]}
            assert lines["d2"]["reserve_percent"] == 30.0
            assert all(lines[v]["reserve_percent"] == 20.0 for v in ("d1", "d3", "d4"))
            assert all(lines[v]["remaining_s"] > 0 for v in guards)

            with fl.bus.subscription(kinds={EventKind.RELIEF}) as events:
                # not d2: its 30 % reserve leaves 2 % of 32, too little to be relieved in time
                victim = next(v for v in sorted(guards) if v != "d2")
                sims.handle(victim).set_battery(32.0)

                def relieves_victim(r: dict[str, Any]) -> bool:
                    return bool(r["orders"]) and r["orders"][0]["relieves"] == victim

                low = await until(relieves_victim)
                order = low["orders"][0]
                assert order["guard"] == list(guards).index(victim)
                assert order["vehicle"] in spares
                victim_line = next(v for v in low["vehicles"] if v["vehicle"] == victim)
                # 32 % of a 25-minute battery, less the 20 % reserve: about 1500 s x 12 %
                assert 0 < victim_line["remaining_s"] <= 1500 * (32 - 20) / 100 + 5
                assert _at(order["launch_at"]) < _at(order["arrival_at"])
                assert _at(order["launch_at"]) < _at(order["reserve_at"])
                assert _at(order["launch_at"]) < _at(victim_line["reserve_at"])
                published = _drain(events)
                assert any(
                    e.mission == mission and e.data["orders"][0]["relieves"] == victim
                    for e in published
                    if e.data["orders"]
                ), [e.data["orders"][:1] for e in published]

            chosen = order["vehicle"]
            other = next(s for s in spares if s != chosen)
            sims.handle(chosen).cut_link()

            def passed_on(r: dict[str, Any]) -> bool:
                line = next(v for v in r["vehicles"] if v["vehicle"] == chosen)
                return (
                    line["state"] == "unavailable"
                    and line["note"] == "lost"
                    and any(o["relieves"] == victim and o["vehicle"] == other for o in r["orders"])
                    and all(o["vehicle"] != chosen for o in r["orders"])
                )

            await until(passed_on, 40.0)
            metrics = (await client.get("/metrics")).text
            assert f'paradeguard_guards_kept{{mission="{mission}"}}' in metrics
            assert f'paradeguard_vehicle_remaining_seconds{{vehicle="{victim}"}}' in metrics
            monitor = getattr(app.state, MONITOR_ATTR)
            assert isinstance(monitor, ReliefMonitor) and monitor.current(mission) is not None
    finally:
        sims.stop()


def _drain(events: Subscription) -> list[Event]:
    out = []
    while (event := events.get_nowait()) is not None:
        out.append(event)
    return out


async def test_the_reliefs_endpoint_needs_a_token_knows_its_missions_and_names_bad_fields(
    client: httpx.AsyncClient, observer: dict[str, str], operator: dict[str, str], mission_body: Any
) -> None:
    """401 without a token, 200 for an observer (no fleet: no schedule yet, ``relief``
    null), 404 for a mission that does not exist, 422 naming ``orders`` and ``mission_id``."""
    created = await client.post("/v1/missions", json=mission_body(), headers=operator)
    assert created.status_code == 201, created.text
    mid = created.json()["id"]
    assert (await client.get(f"/v1/missions/{mid}/reliefs")).status_code == 401
    got = await client.get(f"/v1/missions/{mid}/reliefs", headers=observer)
    assert got.status_code == 200 and got.json() == {"mission": mid, "relief": None}
    missing = await client.get("/v1/missions/999/reliefs", headers=observer)
    assert missing.status_code == 404 and missing.json()["error"]
    for query, field in (("orders=0", "orders"), ("orders=9999", "orders"), ("orders=x", "orders")):
        bad = await client.get(f"/v1/missions/{mid}/reliefs?{query}", headers=observer)
        assert bad.status_code == 422, bad.text
        assert any(field in name for name in fields(bad)), fields(bad)
    bad = await client.get("/v1/missions/abc/reliefs", headers=observer)
    assert bad.status_code == 422 and any("mission_id" in f for f in fields(bad))


async def test_the_reliefs_endpoint_is_in_the_openapi_document(client: httpx.AsyncClient) -> None:
    """Described with its response model (vehicles, orders, gaps) and its error bodies."""
    doc = (await client.get("/openapi.json")).json()
    op = doc["paths"]["/v1/missions/{mission_id}/reliefs"]["get"]
    assert {"200", "401", "404", "422"} <= set(op["responses"])
    relief = doc["components"]["schemas"]["ReliefPublic"]["properties"]
    assert {"vehicles", "orders", "gaps", "guards_kept", "short_from", "message"} <= set(relief)
