"""``/v1/fleet``: vehicles with telemetry and health; per-vehicle commands on simulated ones."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from pydantic import SecretStr

from planner.scenarios import report_city
from service.scenario_geojson import scenario_mission_body, scenario_route_bodies
from service.settings import Settings
from tests.service.fleet_support import (
    fleet_app,
    running_app,
    scenario_home,
    start_sims,
    wait_until,
)

OPERATOR = "op-7d1c2b9e8f4a6c3d5e0b1a2f"
OBSERVER = "ob-4e8a1c7d2b9f0e6a3c5d8b1f"
OP = {"Authorization": f"Bearer {OPERATOR}"}
OB = {"Authorization": f"Bearer {OBSERVER}"}
ORIGIN = (47.3977, 8.5456, 488.0)


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(
        db_path=tmp_path / "pg.db",
        tokens=SecretStr(f"{OPERATOR}:operator,{OBSERVER}:observer"),
    )


async def test_fleet_view_and_commands(tmp_path: Path, settings: Settings) -> None:
    """GET lists both vehicles with flavour, health and position; takeoff, hold, land and
    return-to-launch act on the vehicle and are logged; observers may read, not command;
    an unknown vehicle is a 404; a takeoff above the ceiling is refused as a value."""
    sims = start_sims(2, scenario_home(ORIGIN, 0.0, 0.0))
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            r = await client.get("/v1/fleet", headers=OB)
            assert r.status_code == 200
            body = r.json()
            assert body["count"] == 2
            by_id = {v["id"]: v for v in body["data"]}
            assert by_id["d1"]["autopilot"] == "px4" and by_id["d2"]["autopilot"] == "ardupilot"
            for v in by_id.values():
                assert v["health"] == "connected"
                assert v["position"]["alt_amsl_m"] == pytest.approx(ORIGIN[2], abs=1.0)
                assert v["armed"] is False and v["heartbeat_age_s"] < 2.0
            assert (await client.get("/v1/fleet/d2", headers=OB)).json()["id"] == "d2"
            assert (await client.get("/v1/fleet/nope", headers=OB)).status_code == 404

            def height(vid: str) -> float:
                t = fl.fleet.telemetry(vid)[vid]
                return -1.0 if t.position is None else t.position.alt_amsl_m - ORIGIN[2]

            for vid in ("d1", "d2"):
                r = await client.post(
                    f"/v1/fleet/{vid}/commands",
                    json={"command": "takeoff", "alt_rel_m": 12.0},
                    headers=OP,
                )
                assert r.status_code == 200, r.text
                assert r.json()["ok"] and r.json()["command"] == "takeoff", r.json()
            assert await wait_until(lambda: all(height(v) > 11.0 for v in ("d1", "d2")), 15.0)

            r = await client.post("/v1/fleet/d1/commands", json={"command": "hold"}, headers=OP)
            assert r.json() == {**r.json(), "vehicle": "d1", "command": "hold", "ok": True}
            r = await client.post("/v1/fleet/d1/commands", json={"command": "land"}, headers=OP)
            assert r.json()["ok"], r.json()
            r = await client.post(
                "/v1/fleet/d2/commands", json={"command": "return_to_launch"}, headers=OP
            )
            assert r.json()["ok"], r.json()
            assert await wait_until(lambda: not fl.fleet.telemetry("d1")["d1"].in_air, 15.0)
            assert "rtl" in fl.fleet.telemetry("d2")["d2"].flight_mode.lower()

            r = await client.post(
                "/v1/fleet/d1/commands", json={"command": "takeoff", "alt_rel_m": 400.0}, headers=OP
            )
            assert r.status_code == 200
            assert not r.json()["ok"] and r.json()["error_type"] == "SafetyViolation"

            # roles and unknown vehicles
            r = await client.post("/v1/fleet/d1/commands", json={"command": "hold"}, headers=OB)
            assert r.status_code == 403
            r = await client.post("/v1/fleet/d1/commands", json={"command": "hold"})
            assert r.status_code == 401
            r = await client.post("/v1/fleet/zz9/commands", json={"command": "hold"}, headers=OP)
            assert r.status_code == 404 and r.json()["detail"][0]["field"] == "path.vehicle"
            r = await client.post(
                "/v1/fleet/d1/commands", json={"command": "hold", "alt_rel_m": 3}, headers=OP
            )
            assert r.status_code == 422

            metrics = (await client.get("/metrics")).text
            assert 'paradeguard_commands_total{command="takeoff",result="refused"} 1' in metrics
            assert 'paradeguard_commands_total{command="land",result="ok"} 1' in metrics
            log = fl.dispatcher.store.commands()
            assert [(c.vehicle, c.command, c.result) for c in log] == [
                ("d1", "arm", "ok"),
                ("d1", "takeoff", "ok"),
                ("d2", "arm", "ok"),
                ("d2", "takeoff", "ok"),
                ("d1", "hold", "ok"),
                ("d1", "land", "ok"),
                ("d2", "return_to_launch", "ok"),
                ("d1", "takeoff", "refused"),
            ]
    finally:
        sims.stop()


async def test_without_a_fleet_file_the_fleet_is_empty(settings: Settings) -> None:
    """No ``fleet_file``: an empty fleet, every vehicle unknown (404)."""
    async with running_app(settings) as (_app, client):
        r = await client.get("/v1/fleet", headers=OB)
        assert r.json() == {"data": [], "count": 0}
        r = await client.post("/v1/fleet/d1/commands", json={"command": "land"}, headers=OP)
        assert r.status_code == 404


async def test_a_vehicle_commanded_by_hand_stays_out_of_plans_until_resumed(
    tmp_path: Path, settings: Settings
) -> None:
    """Land d1 by hand: the mission re-plans without it, later route updates never send it a
    goto; 'resume' re-plans with it again; an operator's dispatch also hands vehicles back."""
    scenario = report_city()
    sims = start_sims(3, scenario_home(scenario.geodetic_origin, 30.0, 15.0), spacing_m=15.0)
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            body = scenario_mission_body(
                scenario,
                vehicles=["d1", "d2", "d3"],
                robots=3,
                candidates=256,
                auto_dispatch=True,
            )
            r = await client.post("/v1/missions", json=body, headers=OP)
            assert r.status_code == 201, r.text
            mission = r.json()["id"]
            routes = scenario_route_bodies(scenario, steps=range(4))

            def planned_vehicles(plan: dict[str, object]) -> set[str]:
                feats = plan["features"]
                assert isinstance(feats, list)
                return {
                    f["properties"]["vehicle"] for f in feats if f["properties"]["kind"] == "guard"
                }

            r = await client.post(f"/v1/missions/{mission}/route", json=routes[0], headers=OP)
            assert planned_vehicles(r.json()) == {"d1", "d2", "d3"}

            r = await client.post("/v1/fleet/d1/commands", json={"command": "land"}, headers=OP)
            assert r.json()["ok"], r.text
            landed_at = len(fl.dispatcher.store.commands(vehicle="d1"))

            async def latest() -> dict[str, object]:
                got = await client.get(f"/v1/missions/{mission}/plans/latest", headers=OP)
                plan: dict[str, object] = got.json()
                return plan

            replans: list[dict[str, object]] = []

            async def replanned_without_d1() -> bool:
                replans.append(await latest())
                return planned_vehicles(replans[-1]) == {"d2", "d3"}

            for _ in range(100):
                if await replanned_without_d1():
                    break
                await asyncio.sleep(0.1)
            assert planned_vehicles(replans[-1]) == {"d2", "d3"}
            assert replans[-1]["properties"]["trigger"] == "manual"  # type: ignore[index]

            for route in routes[1:3]:
                r = await client.post(f"/v1/missions/{mission}/route", json=route, headers=OP)
                assert r.status_code == 200, r.text
                assert "d1" not in planned_vehicles(r.json())
            await asyncio.sleep(1.0)
            after = fl.dispatcher.store.commands(vehicle="d1")[landed_at:]
            assert [c.command for c in after if c.command in ("goto", "takeoff", "hold")] == []

            r = await client.post("/v1/fleet/d1/commands", json={"command": "resume"}, headers=OP)
            assert r.json()["ok"], r.text
            assert await wait_until(lambda: "d1" not in fl.dispatcher.manual, 1.0)
            for _ in range(100):
                if "d1" in planned_vehicles(await latest()):
                    break
                await asyncio.sleep(0.1)
            assert planned_vehicles(await latest()) == {"d1", "d2", "d3"}

            # hold d2 by hand, then an operator dispatch hands it back and flies it again
            r = await client.post("/v1/fleet/d2/commands", json={"command": "hold"}, headers=OP)
            assert r.json()["ok"] and "d2" in fl.dispatcher.manual
            r = await client.post(f"/v1/missions/{mission}/dispatch", headers=OP)
            assert r.status_code == 200, r.text
            assert "d2" not in fl.dispatcher.manual
            assert "d2" in {res["vehicle"] for res in r.json()["results"]}
    finally:
        sims.stop()
