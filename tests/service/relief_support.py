"""What the relief-flight tests share: four (or ``count``) simulated PX4s near the report
city's start with the running app on them, a mission of two guards on station, and waits for
the events, plans and relief states they check."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
from fastapi import FastAPI
from pydantic import SecretStr

from fleet.altitude import distance_m
from planner.scenarios import report_city
from service.events import Event, EventKind, Subscription
from service.fleet_link import FleetLink, FleetOptions
from service.scenario_geojson import scenario_mission_body, scenario_route_bodies
from service.settings import Settings
from tests.service.fleet_support import (
    FAST,
    Sims,
    at_guards,
    link,
    running_app,
    scenario_home,
    start_sims,
    wait_fleet_ready,
    wait_until,
    write_fleet_file,
)

OPERATOR = "op-5b2e9c1d7a4f8e3b6c0d2a9f"
#: The landing reserve (the service's default); PX4 reports whole percents (rounded).
RESERVE = 20.0
#: A low guard's battery against that reserve: its relief is launched some 15 s on (the
#: simulated PX4s drain about 1 % in 15 s).
LOW = 23.0
#: Past a guard's leave-by (a flight home and a landing to go): it leaves at once.
LEAVE_NOW = 21.0
OP = {"Authorization": f"Bearer {OPERATOR}"}
#: MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_REPOSITION (PX4's goto), and MAV_RESULT_DENIED /
#: TEMPORARILY_REJECTED
ARM, REPOSITION, DENIED, TEMPORARILY_REJECTED = 400, 192, 2, 1
SEPARATION_M = 10.0


def relief_settings(tmp_path: Path, sims: Sims, overlap_s: float = 2.0) -> Settings:
    return Settings(
        db_path=tmp_path / "r.db",
        tokens=SecretStr(f"{OPERATOR}:operator"),
        fleet_file=write_fleet_file(tmp_path / "fleet.toml", sims),
        relief_period_s=0.5,
        relief_overlap_s=overlap_s,
        relief_margin_s=5.0,
    )


@asynccontextmanager
async def px4_app(
    tmp_path: Path, count: int, options: FleetOptions = FAST, *, overlap_s: float = 2.0
) -> AsyncIterator[tuple[FastAPI, httpx.AsyncClient, Sims]]:
    """``count`` simulated PX4s 15 m apart near the report city's start, and the running app
    on them (a relief waits ``overlap_s`` beside its guard) once every vehicle is ready."""
    home = scenario_home(report_city().geodetic_origin, 30.0, 15.0)
    sims = start_sims(count, home, autopilot="px4", spacing_m=15.0)
    try:
        settings = relief_settings(tmp_path, sims, overlap_s)
        async with running_app(settings, options) as (app, client):
            await wait_fleet_ready(link(app), sims)
            yield app, client, sims
    finally:
        sims.stop()


@asynccontextmanager
async def px4_fleet(
    tmp_path: Path, count: int, options: FleetOptions = FAST, *, overlap_s: float = 2.0
) -> AsyncIterator[tuple[FleetLink, httpx.AsyncClient, Sims]]:
    """:func:`px4_app` with the app's fleet link instead of the app."""
    async with px4_app(tmp_path, count, options, overlap_s=overlap_s) as (app, client, sims):
        yield link(app), client, sims


async def commands_of(client: httpx.AsyncClient, mission: int, vehicle: str) -> list[str]:
    """The mission's command log for ``vehicle``, oldest first: the commands' names."""
    log = await client.get(
        f"/v1/missions/{mission}/commands", params={"vehicle": vehicle, "limit": 1000}, headers=OP
    )
    return [c["command"] for c in log.json()["data"]]


def over_home(fl: FleetLink, vehicle: str) -> bool:
    t = fl.fleet.telemetry(vehicle)[vehicle]
    assert t.position is not None and t.home is not None
    return distance_m(t.position.lat, t.position.lon, t.home.lat, t.home.lon) < 5.0


def plan_guards(plan: dict[str, Any]) -> dict[str, list[float]]:
    return {
        f["properties"]["vehicle"]: f["geometry"]["coordinates"]
        for f in plan["features"]
        if f["properties"]["kind"] == "guard"
    }


async def two_guard_mission(
    client: httpx.AsyncClient, fl: FleetLink, vehicles: list[str] | None = None
) -> tuple[int, dict[str, list[float]]]:
    """Two guards of ``vehicles`` (default four), on station."""
    scenario = report_city()
    body = scenario_mission_body(
        scenario,
        vehicles=vehicles or ["d1", "d2", "d3", "d4"],
        robots=2,
        candidates=256,
        auto_dispatch=True,
    )
    body["min_separation_m"] = SEPARATION_M
    made = await client.post("/v1/missions", json=body, headers=OP)
    assert made.status_code == 201, made.text
    mission = int(made.json()["id"])
    route = scenario_route_bodies(scenario, steps=[0])[0]
    plan = (await client.post(f"/v1/missions/{mission}/route", json=route, headers=OP)).json()
    guards = plan_guards(plan)
    assert len(guards) == 2
    assert await wait_until(lambda: at_guards(fl, guards), 60.0)
    return mission, guards


async def reliefs_of(client: httpx.AsyncClient, mission: int) -> dict[str, Any]:
    got = await client.get(f"/v1/missions/{mission}/reliefs", headers=OP)
    assert got.status_code == 200, got.text
    return dict(got.json()["relief"] or {})


async def next_event(
    events: Subscription, action: str, vehicle: str | None = None, timeout_s: float = 60.0
) -> Event:
    """The next ``relief_flight`` event with ``action`` (for ``vehicle``), others skipped."""
    end = asyncio.get_running_loop().time() + timeout_s
    skipped: list[str] = []
    while (left := end - asyncio.get_running_loop().time()) > 0:
        try:
            event = await asyncio.wait_for(events.get(), left)
        except TimeoutError:
            break
        if (
            event.type is EventKind.RELIEF_FLIGHT
            and event.data["action"] == action
            and (vehicle is None or event.vehicle == vehicle)
        ):
            return event
        # a failure says what happened instead: every event skipped, in order
        skipped.append(
            f"{event.type.value} {event.vehicle} {event.data.get('action', '')} "
            f"{event.data.get('note', '')}".strip()
        )
    raise AssertionError(
        f"no relief_flight {action!r} for {vehicle} in {timeout_s} s; skipped: {skipped}"
    )


def parse_at(text: str) -> float:
    return datetime.fromisoformat(text).timestamp()


async def wait_order(client: httpx.AsyncClient, mission: int, victim: str) -> dict[str, Any]:
    """The schedule's first order relieving ``victim`` (with the schedule's ``at``)."""
    end = asyncio.get_running_loop().time() + 20.0
    while asyncio.get_running_loop().time() < end:
        r = await reliefs_of(client, mission)
        for o in r.get("orders") or []:
            if o["relieves"] == victim:
                return {**o, "at": r["at"]}
        await asyncio.sleep(0.25)
    raise AssertionError(f"no order relieves {victim}")


async def vehicle_state(client: httpx.AsyncClient, mission: int, vehicle: str) -> str | None:
    r = await reliefs_of(client, mission)
    return next((v["state"] for v in r.get("vehicles") or [] if v["vehicle"] == vehicle), None)


async def until_state(
    client: httpx.AsyncClient, mission: int, vehicle: str, state: str, timeout_s: float = 10.0
) -> bool:
    end = asyncio.get_running_loop().time() + timeout_s
    while asyncio.get_running_loop().time() < end:
        if await vehicle_state(client, mission, vehicle) == state:
            return True
        await asyncio.sleep(0.25)
    return False


async def next_plan(events: Subscription, match: Any, timeout_s: float = 30.0) -> dict[str, Any]:
    """The next ``plan`` event's properties that ``match``."""
    end = asyncio.get_running_loop().time() + timeout_s
    while (left := end - asyncio.get_running_loop().time()) > 0:
        try:
            event = await asyncio.wait_for(events.get(), left)
        except TimeoutError:
            break
        if event.type is EventKind.PLAN and match(event.data):
            return dict(event.data)
    raise AssertionError(f"no matching plan in {timeout_s} s")


async def relief_waiting(events: Subscription, sims: Sims, victim: str) -> str:
    """``victim``'s battery set so low that its relief is launched at once (for a ten-minute
    overlap); the relief, once it waits beside the guard."""
    sims.handle(victim).set_battery(30.0)
    relief = (await next_event(events, "launched", timeout_s=30.0)).vehicle
    await next_event(events, "waiting", relief, timeout_s=60.0)
    return relief
