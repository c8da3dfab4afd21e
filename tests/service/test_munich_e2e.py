"""A real city end to end: the Munich OpenStreetMap extract through the HTTP API, the planner,
dispatch and MAVSDK to six simulated vehicles."""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from pydantic import SecretStr
from shapely.geometry import LineString, Polygon

from fleet.sim import FAST_OVERRIDES
from service.demo import sim_configs
from service.munich import munich_scenario
from service.scenario_geojson import scenario_frame, scenario_mission_body, scenario_route_bodies
from service.settings import Settings
from tests.service.fleet_support import (
    Sampler,
    at_guards,
    fleet_app,
    start_sim_configs,
    wait_until,
)

OPERATOR = "op-2b7e9c4d1a6f3e8b5c0d9a7f"
HEADERS = {"Authorization": f"Bearer {OPERATOR}"}
VEHICLES = [f"d{i}" for i in range(1, 7)]
CLEARANCE_M = 5.0
STANDOFF_M = 15.0
SEPARATION_M = 10.0
ALTITUDE_M = 30.0

pytestmark = pytest.mark.slow


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(db_path=tmp_path / "pg.db", tokens=SecretStr(f"{OPERATOR}:operator"))


def _guards(plan: dict[str, Any]) -> list[dict[str, Any]]:
    return [f for f in plan["features"] if f["properties"]["kind"] == "guard"]


def _paths(plan: dict[str, Any]) -> list[list[list[float]]]:
    return list(plan["properties"]["paths"].values())


async def test_munich_parade_with_six_vehicles(tmp_path: Path, settings: Settings) -> None:
    """The Munich mission (1,300+ OSM buildings, most without a height) is created through
    the API; every planned update keeps its guards clear of the footprints, off the crowd and
    apart, with paths that never cross a building the flight altitude does not clear; the
    vehicles fly there and no sampled position is ever inside a footprint taller than it."""
    scenario = munich_scenario()
    frame = scenario_frame(scenario)
    ground = scenario.geodetic_origin[2]
    configs = [
        dataclasses.replace(c, **FAST_OVERRIDES)  # type: ignore[arg-type]
        for c in sim_configs(scenario, len(VEHICLES), "mixed", speedup=1.0)
    ]
    sims = start_sim_configs(configs)
    polys = [
        (Polygon(b.footprint, b.holes), math.inf if b.height_m is None else b.height_m)
        for b in scenario.buildings
    ]
    tree = shapely.STRtree([p for p, _ in polys])
    # what a vehicle at the guard altitude must fly round: taller than it less the clearance
    obstacles = shapely.union_all([p for p, h in polys if h > ALTITUDE_M - CLEARANCE_M])
    shapely.prepare(obstacles)
    footprints = shapely.union_all([p for p, _ in polys])
    fence = Polygon(scenario.geofence)
    try:
        async with fleet_app(settings, tmp_path / "fleet.toml", sims) as (client, fl):
            body = scenario_mission_body(
                scenario,
                vehicles=VEHICLES,
                robots=len(VEHICLES),
                candidates=1024,
                auto_dispatch=True,
                standoff_m=STANDOFF_M,
                clearance_m=CLEARANCE_M,
                min_separation_m=SEPARATION_M,
            )
            r = await client.post("/v1/missions", json=body, headers=HEADERS)
            assert r.status_code == 201, r.text
            mission_id = r.json()["id"]
            sampler = Sampler(sims, hz=10.0).start()
            steps = list(range(0, scenario.steps, 9))
            plans = []
            for route in scenario_route_bodies(scenario, steps=steps):
                r = await client.post(
                    f"/v1/missions/{mission_id}/route", json=route, headers=HEADERS
                )
                assert r.status_code == 200, r.text
                plan = r.json()
                plans.append(plan)
                line = LineString(frame.to_enu(np.array(route["geometry"]["coordinates"])))
                guards = _guards(plan)
                assert len(guards) == len(VEHICLES)
                xy = frame.to_enu(np.array([g["geometry"]["coordinates"][:2] for g in guards]))
                points = shapely.points(xy)
                assert np.all(shapely.distance(points, footprints) > CLEARANCE_M - 1e-6)
                assert np.all(shapely.distance(points, line) >= STANDOFF_M - 1e-6)
                assert np.all(shapely.covers(fence, points))
                gap = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1))
                assert gap[np.triu_indices(len(xy), 1)].min() >= SEPARATION_M - 1e-6
                for path in _paths(plan):
                    enu = frame.to_enu(np.array(path)[:, :2])
                    for a, b in itertools.pairwise(enu):
                        leg = LineString([a, b])
                        assert not obstacles.relate_pattern(leg, "T********"), (a, b)
                await asyncio.sleep(1.0)
            # six guards cannot always see all of a 400 m stretch of winding streets (the bench
            # checks coverage against a dense optimum), but the route is watched: much of it at
            # every step, most of it on average, all of it at some steps
            seen = [
                np.mean(
                    [
                        f["properties"]["coverage"] > 0
                        for f in p["features"]
                        if f["properties"]["kind"] == "route_point"
                    ]
                )
                for p in plans
            ]
            assert min(seen) > 0.4 and np.mean(seen) > 0.75, seen
            assert any(p["properties"]["min_coverage"] > 0 for p in plans)
            final = {
                g["properties"]["vehicle"]: g["geometry"]["coordinates"] for g in _guards(plans[-1])
            }
            assert await wait_until(lambda: at_guards(fl, final), 60.0)
            await sampler.stop()
            inside = 0
            for sample in sampler.samples:
                for _vid, (pos, air) in sample.items():
                    if not air:
                        continue
                    e, n = frame.to_enu(np.array([[pos.lon, pos.lat]]))[0]
                    height = pos.alt_amsl_m - ground
                    for k in tree.query(shapely.Point(e, n), predicate="intersects"):
                        if polys[int(k)][1] >= height:
                            inside += 1
            assert sampler.samples and inside == 0
            closest, a, b, _ = sampler.closest_pair(min_height_m=5.0, ground_amsl_m=ground)
            assert closest >= SEPARATION_M - 1.0, f"{a} and {b} came {closest:.1f} m apart"
    finally:
        sims.stop()
