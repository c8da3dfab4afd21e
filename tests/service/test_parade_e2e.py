"""The report's parade end to end: HTTP API, planner, dispatch, MAVSDK, six simulated vehicles."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
import websockets
from pydantic import SecretStr

from fleet.altitude import distance_m
from planner.scenarios import report_city
from service.events import Event, EventKind
from service.scenario_geojson import scenario_mission_body, scenario_route_bodies
from service.settings import Settings
from tests.service.fleet_support import (
    Sampler,
    at_guards,
    fleet_app,
    scenario_home,
    start_sims,
    uvicorn_server,
    wait_until,
    with_fleet,
)

OPERATOR = "op-7d1c2b9e8f4a6c3d5e0b1a2f"
OBSERVER = "ob-4e8a1c7d2b9f0e6a3c5d8b1f"
HEADERS = {"Authorization": f"Bearer {OPERATOR}"}
SCENARIO = report_city()
VEHICLES = [f"d{i}" for i in range(1, 7)]
LOST = "d3"
LOSE_AT_STEP = 18


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(
        db_path=tmp_path / "pg.db",
        tokens=SecretStr(f"{OPERATOR}:operator,{OBSERVER}:observer"),
    )


def guards(plan: dict[str, Any]) -> dict[str, list[float]]:
    return {
        f["properties"]["vehicle"]: f["geometry"]["coordinates"]
        for f in plan["features"]
        if f["properties"]["kind"] == "guard"
    }


async def test_report_parade_with_six_vehicles_and_one_lost(
    tmp_path: Path, settings: Settings
) -> None:
    """37 route updates, auto-dispatch: the vehicles reach their last guards; d3's heartbeat
    cut mid-parade re-plans with 5 (a replan event naming d3) and later plans leave it out."""
    # homes on the southern ring road, 15 m apart, 3 PX4 then 3 ArduPilot
    sims = start_sims(6, scenario_home(SCENARIO.geodetic_origin, 30.0, 15.0), spacing_m=15.0)
    try:
        async with fleet_app(settings, tmp_path / "fleet.toml", sims) as (client, fl):
            events: list[Event] = []
            sub = fl.bus.subscribe(maxsize=10_000)
            body = scenario_mission_body(
                SCENARIO, vehicles=VEHICLES, robots=6, candidates=512, auto_dispatch=True
            )
            r = await client.post("/v1/missions", json=body, headers=HEADERS)
            assert r.status_code == 201, r.text
            mission_id = r.json()["id"]
            sampler = Sampler(sims, hz=10.0).start()
            plans: list[dict[str, Any]] = []
            started = time.monotonic()
            for k, route in enumerate(scenario_route_bodies(SCENARIO)):
                if k == LOSE_AT_STEP:
                    sims.handle(LOST).cut_link()

                    def replanned() -> bool:
                        while (e := sub.get_nowait()) is not None:
                            events.append(e)
                        return any(e.type is EventKind.REPLAN for e in events)

                    assert await wait_until(replanned, 15.0), "no re-plan after the link cut"
                r = await client.post(
                    f"/v1/missions/{mission_id}/route", json=route, headers=HEADERS
                )
                assert r.status_code == 200, r.text
                plans.append(r.json())
                await asyncio.sleep(0.4)
            feed_s = time.monotonic() - started
            final = guards(plans[-1])
            assert LOST not in final and len(final) == 5

            guard_alt = SCENARIO.geodetic_origin[2] + 30.0

            def where(v: str) -> Any:
                pos = fl.fleet.telemetry(v)[v].position
                order = fl.dispatcher.pilot(v).order
                lon, lat, _ = final[v]
                return (
                    fl.dispatcher.state(v),
                    None if order is None else (order.seq, order.revision),
                    None if pos is None else round(distance_m(pos.lat, pos.lon, lat, lon), 1),
                    None if pos is None else round(pos.alt_amsl_m - guard_alt, 1),
                )

            assert await wait_until(lambda: at_guards(fl, final), 40.0), {
                v: where(v) for v in final
            }
            await sampler.stop()

            def all_dispatched() -> bool:
                # one dispatch answer per plan: the 37 route plans and the re-plan(s)
                while (e := sub.get_nowait()) is not None:
                    events.append(e)
                plans_seen = sum(1 for e in events if e.type is EventKind.PLAN)
                answers = sum(1 for e in events if e.type is EventKind.DISPATCH)
                return answers >= plans_seen > len(plans)

            assert await wait_until(all_dispatched, 30.0)
            sub.close()

            # the re-plan after the loss: 5 robots, d3 out, dispatched; the event says why
            replans = [e for e in events if e.type is EventKind.REPLAN]
            lost = [e for e in replans if e.data.get("cause") == f"vehicle_lost:{LOST}"]
            assert lost, [e.data for e in replans]
            first = lost[0]
            assert first.vehicle == LOST and first.mission == mission_id
            assert first.data["ok"] and first.data["trigger"] == "vehicle_lost"
            assert first.data["robots"] == 5 and LOST not in first.data["vehicles"]
            assert first.data["dispatched"]
            health = [e for e in events if e.type is EventKind.HEALTH and e.vehicle == LOST]
            assert any(e.data["current"] == "lost" for e in health)
            # before the loss every plan had 6 guards, after it 5
            assert all(len(guards(p)) == 6 for p in plans[:LOSE_AT_STEP])
            assert all(len(guards(p)) == 5 for p in plans[LOSE_AT_STEP:])
            plan_events = [e for e in events if e.type is EventKind.PLAN]
            assert len(plan_events) >= len(plans)  # every plan, the re-plan included
            dispatches = [e for e in events if e.type is EventKind.DISPATCH]
            assert len(dispatches) >= len(plan_events)
            assert all(
                r["ok"] or r["error_type"] in ("Pending", "VehicleLost")
                for e in dispatches
                for r in e.data["results"]
            ), [r for e in dispatches for r in e.data["results"] if not r["ok"]]
            # separation on the simulator's true positions (airborne, above 5 m)
            closest, a, b, idx = sampler.closest_pair(
                min_height_m=5.0, ground_amsl_m=SCENARIO.geodetic_origin[2]
            )
            assert closest >= 10.0 - 1.0, f"{a} and {b} came {closest:.1f} m apart at {idx}"
            assert feed_s < 60.0
    finally:
        sims.stop()


async def test_through_real_uvicorn_dispatch_fleet_and_event_stream(
    tmp_path: Path, settings: Settings
) -> None:
    """Over TCP: mission, route update, dispatch (a result per vehicle), the fleet view, and
    the plan and dispatch events on the WebSocket."""
    sims = start_sims(2, scenario_home(SCENARIO.geodetic_origin, 30.0, 15.0), spacing_m=15.0)
    try:
        cfg = with_fleet(settings, tmp_path / "fleet.toml", sims)
        async with (
            uvicorn_server(cfg) as where,
            httpx.AsyncClient(base_url=f"http://{where}", timeout=60.0) as client,
        ):

            async def ready() -> bool:
                r = await client.get("/v1/fleet", headers=HEADERS)
                data = r.json()["data"]
                return len(data) == 2 and all(
                    v["health"] == "connected" and v["position"] for v in data
                )

            end = time.monotonic() + 20.0
            while not await ready():
                assert time.monotonic() < end, "fleet not ready"
                await asyncio.sleep(0.1)
            await asyncio.sleep(1.2)  # the simulated ArduPilot's EKF
            async with websockets.connect(
                f"ws://{where}/v1/events",
                subprotocols=[f"bearer.{OBSERVER}"],  # type: ignore[list-item]
            ) as ws:
                hello = json.loads(await ws.recv())
                assert hello["type"] == "hello" and hello["role"] == "observer"
                body = scenario_mission_body(
                    SCENARIO, vehicles=["d1", "d2"], robots=2, candidates=256
                )
                r = await client.post("/v1/missions", json=body, headers=HEADERS)
                assert r.status_code == 201, r.text
                mission_id = r.json()["id"]
                route = scenario_route_bodies(SCENARIO, steps=[10])[0]
                r = await client.post(
                    f"/v1/missions/{mission_id}/route", json=route, headers=HEADERS
                )
                assert r.status_code == 200, r.text
                r = await client.post(f"/v1/missions/{mission_id}/dispatch", headers=HEADERS)
                assert r.status_code == 200, r.text
                answer = r.json()
                assert answer["total"] == 2 and answer["accepted"] == 2, answer
                assert {x["vehicle"] for x in answer["results"]} == {"d1", "d2"}
                seen: set[str] = set()
                end = time.monotonic() + 20.0
                while not {"plan", "dispatch"} <= seen:
                    assert time.monotonic() < end, seen
                    message = json.loads(await asyncio.wait_for(ws.recv(), 20.0))
                    seen.add(message["type"])
                    if message["type"] == "dispatch":
                        assert message["mission"] == mission_id
                        assert message["data"]["accepted"] == 2
            r = await client.get("/v1/fleet", headers={"Authorization": f"Bearer {OBSERVER}"})
            assert r.status_code == 200
            assert all(v["armed"] for v in r.json()["data"])
    finally:
        sims.stop()
