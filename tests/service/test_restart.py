"""Restarting the service on the same SQLite file: missions, route updates and plans are there,
seq ordering and idempotency continue, and the planning state is rebuilt identically."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import service.missions as missions_module
from planner.scenarios import report_city
from service.planning import PlanningState
from service.scenario_geojson import scenario_mission_body, scenario_route_bodies
from service.schemas import RouteUpdateIn
from service.settings import Settings
from tests.service.mission_helpers import fields, mission_app, vehicles

Body = Callable[..., dict[str, Any]]


async def test_restart_keeps_everything(settings: Settings, operator: dict[str, str]) -> None:
    """A second app on the same database answers the same missions and plans, replays an old
    seq, refuses a stale one, plans the next from the stored guards, with the same candidates."""
    scenario = report_city()
    body = scenario_mission_body(scenario, vehicles=vehicles(4), robots=4, candidates=200, seed=9)
    routes = scenario_route_bodies(scenario, steps=[4, 5, 6, 7])
    async with mission_app(settings) as first:
        mid = (await first.client.post("/v1/missions", json=body, headers=operator)).json()["id"]
        for route in routes[:3]:
            r = await first.client.post(f"/v1/missions/{mid}/route", json=route, headers=operator)
            assert r.status_code == 200
        replanned = await first.client.post(f"/v1/missions/{mid}/plans", headers=operator)
        assert replanned.status_code == 201
        mission_before = (await first.client.get(f"/v1/missions/{mid}", headers=operator)).json()
        plans_before = (
            await first.client.get(f"/v1/missions/{mid}/plans", headers=operator)
        ).json()
        candidates_before = (await first.service.planning_state(mid)).candidates.copy()
        last_guards = {
            f["properties"]["vehicle"]: f["geometry"]["coordinates"]
            for f in replanned.json()["features"]
            if f["properties"]["kind"] == "guard"
        }

    async with mission_app(settings) as second:
        client = second.client
        assert second.service.resident() == []  # nothing in memory: rebuilt lazily
        mission = (await client.get(f"/v1/missions/{mid}", headers=operator)).json()
        assert mission == mission_before and mission["latest_seq"] == 3
        plans = (await client.get(f"/v1/missions/{mid}/plans", headers=operator)).json()
        assert plans == plans_before and plans["count"] == 4
        latest = (await client.get(f"/v1/missions/{mid}/plans/latest", headers=operator)).json()
        assert latest == replanned.json()
        assert len(second.service.store.route_updates(mid)) == 3

        replay = await client.post(f"/v1/missions/{mid}/route", json=routes[1], headers=operator)
        assert replay.status_code == 200
        assert replay.json() == plans_before["data"][1]
        stale = dict(routes[3], properties={"seq": 2})
        conflict = await client.post(f"/v1/missions/{mid}/route", json=stale, headers=operator)
        assert conflict.status_code == 409 and "body.properties.seq" in fields(conflict)

        nxt = await client.post(f"/v1/missions/{mid}/route", json=routes[3], headers=operator)
        assert nxt.status_code == 200
        props = nxt.json()["properties"]
        assert (props["seq"], props["revision"]) == (4, 0)
        for vehicle, path in props["paths"].items():
            assert np.allclose(path[0], last_guards[vehicle], atol=1e-8)
        rebuilt = (await second.service.planning_state(mid)).candidates
        assert np.array_equal(rebuilt, candidates_before)
        missions = second.service.missions()
        assert [m.id for m in missions] == [mid] and missions[0].latest_seq == 4


async def test_dropped_state_is_rebuilt_identically(
    settings: Settings,
    operator: dict[str, str],
    mission_body: Body,
    route_body: Body,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Beyond the resident limit the least recently used mission's state leaves memory; its
    next update rebuilds it with the same candidates and the plan a fresh state gives."""
    monkeypatch.setattr(missions_module, "MAX_RESIDENT_MISSIONS", 2)
    async with mission_app(settings) as ctx:
        ids = []
        for seed in (1, 2, 3):
            r = await ctx.client.post(
                "/v1/missions", json=mission_body(seed=seed), headers=operator
            )
            ids.append(r.json()["id"])
        assert ctx.service.resident() == ids[1:]
        reference = PlanningState(ctx.service.get(ids[0]), 64)
        plan = await ctx.client.post(
            f"/v1/missions/{ids[0]}/route", json=route_body(1), headers=operator
        )
        assert plan.status_code == 200
        assert ctx.service.resident() == [ids[2], ids[0]]
        rebuilt = await ctx.service.planning_state(ids[0])
        # the mission has no planned route: its candidates are placed for its first update
        assert reference.n == 0
        route = RouteUpdateIn.model_validate(route_body(1)).to_enu(reference.frame)
        extended = reference.extended(*reference.route_points(route))
        assert extended is not None and reference.n == 0
        reference = extended
        assert reference.n >= 64
        assert np.array_equal(rebuilt.candidates, reference.candidates)
        chosen = [
            f["properties"]["candidate"]
            for f in plan.json()["features"]
            if f["properties"]["kind"] == "guard"
        ]
        direct = reference.plan(route, ["d1", "d2", "d3"], np.zeros((3, 2)), 2)
        assert chosen == direct.candidate_indices.tolist()
