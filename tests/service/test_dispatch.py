"""Dispatch through MAVSDK to simulated vehicles: waypoint order, separation, gate refusals."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from pydantic import SecretStr

from fleet.altitude import distance_m
from fleet.types import GeoPosition
from service.dispatch import DispatchConfig, mission_layers
from service.fleet_link import FleetLink
from service.frames import LocalFrame
from service.missions import mission_public
from service.schemas import MissionPublic, PlanPublic
from service.settings import Settings
from tests.service.fleet_support import (
    Sampler,
    fleet_app,
    scenario_home,
    start_sims,
    wait_until,
)

OPERATOR = "op-7d1c2b9e8f4a6c3d5e0b1a2f"
HEADERS = {"Authorization": f"Bearer {OPERATOR}"}
ORIGIN = (47.3977, 8.5456, 488.0)
FRAME = LocalFrame.at(*ORIGIN)
MIN_SEP = 10.0
# one block north of the vehicles' row of homes (x = 0, 15, 30, 45 at y = 0)
BLOCK = [(-20.0, 40.0), (65.0, 40.0), (65.0, 80.0), (-20.0, 80.0)]
FENCE = [(-150.0, -60.0), (200.0, -60.0), (200.0, 200.0), (-150.0, 200.0)]


def lonlat(points: list[tuple[float, float]]) -> list[list[float]]:
    out: list[list[float]] = FRAME.to_lonlat(np.array(points, dtype=float)).tolist()
    return out


def ring(points: list[tuple[float, float]]) -> list[list[float]]:
    return lonlat([*points, points[0]])


async def post_mission(
    client: httpx.AsyncClient, fl: FleetLink, vehicles: list[str]
) -> MissionPublic:
    """POST :func:`mission_body` for ``vehicles`` (201 asserted); the mission as stored."""
    r = await client.post("/v1/missions", json=mission_body(vehicles), headers=HEADERS)
    assert r.status_code == 201, r.text
    assert fl.missions is not None
    return mission_public(fl.missions.store.require_mission(r.json()["id"]))


def mission_body(vehicles: list[str], height_m: float = 20.0) -> dict[str, Any]:
    return {
        "name": "dispatch test",
        "origin": {"lat": ORIGIN[0], "lon": ORIGIN[1], "ground_alt_amsl_m": ORIGIN[2]},
        "buildings": {
            "type": "FeatureCollection",
            "features": [
                {
                    "type": "Feature",
                    "geometry": {"type": "Polygon", "coordinates": [ring(BLOCK)]},
                    "properties": {"height": height_m},
                }
            ],
        },
        "geofence": {"type": "Polygon", "coordinates": [ring(FENCE)]},
        "vehicles": vehicles,
        "robots": len(vehicles),
        "candidates": 64,
        "camera": {"range_m": 100.0, "altitude_m": 30.0},
        "min_separation_m": MIN_SEP,
        "clearance_m": 5.0,
    }


def hand_plan(
    mission_id: int, seq: int, orders: dict[str, tuple[list[tuple[float, float]], float]]
) -> PlanPublic:
    """A plan with the given ENU paths (guard last) and yaws."""
    alt = ORIGIN[2] + 30.0
    features = []
    paths = {}
    for vid, (path, yaw) in orders.items():
        coords = [[*p, alt] for p in lonlat(path)]
        paths[vid] = coords
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": coords[-1]},
                "properties": {
                    "kind": "guard",
                    "vehicle": vid,
                    "heading_deg": yaw,
                    "coverage": 0.0,
                    "covers": [],
                },
            }
        )
    return PlanPublic.model_validate(
        {
            "type": "FeatureCollection",
            "features": features,
            "properties": {
                "mission": mission_id,
                "seq": seq,
                "min_coverage": 0.0,
                "robots": len(orders),
                "compute_ms": 0.0,
                "paths": paths,
            },
        }
    )


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(db_path=tmp_path / "pg.db", tokens=SecretStr(f"{OPERATOR}:operator"))


async def test_crossing_paths_fly_waypoints_in_order_and_keep_separation(
    tmp_path: Path, settings: Settings
) -> None:
    """Four vehicles swap sides round a block: every waypoint visited in order, gotos logged in
    order, the last with the camera yaw, and no two airborne vehicles ever closer than the
    minimum separation (sampled from the simulator at 20 Hz)."""
    home = scenario_home(ORIGIN, 0.0, 0.0)
    sims = start_sims(4, home, spacing_m=15.0)
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            r = await client.post(
                "/v1/missions", json=mission_body(["d1", "d2", "d3", "d4"]), headers=HEADERS
            )
            assert r.status_code == 201, r.text
            mission = mission_public(fl.missions.store.require_mission(r.json()["id"]))  # type: ignore[union-attr]
            west = [(-25.0, 35.0), (-25.0, 85.0)]
            east = [(70.0, 35.0), (70.0, 85.0)]
            orders = {
                "d1": ([(0.0, 0.0), *west, (45.0, 120.0)], 10.0),
                "d2": ([(15.0, 0.0), *west, (30.0, 120.0)], 100.0),
                "d3": ([(30.0, 0.0), *east, (15.0, 120.0)], 190.0),
                "d4": ([(45.0, 0.0), *east, (0.0, 120.0)], 280.0),
            }
            plan = hand_plan(mission.id, 1, orders)
            sampler = Sampler(sims).start()
            answer = await fl.dispatcher.dispatch(mission, plan)
            assert [(x.vehicle, x.ok) for x in answer.results] == [(v, True) for v in orders], (
                answer
            )
            assert {x.command for x in answer.results} == {"takeoff"}  # all were on the ground

            def arrived() -> bool:
                return all(fl.dispatcher.state(v) == "arrived" for v in orders)

            assert await wait_until(arrived, 60.0), {v: fl.dispatcher.state(v) for v in orders}
            guard_alt = ORIGIN[2] + 30.0
            layer_of: dict[str, float] = {}
            for vid, (path, yaw) in orders.items():
                pos = fl.fleet.telemetry(vid)[vid].position
                assert pos is not None
                g = lonlat([path[-1]])[0]
                assert distance_m(pos.lat, pos.lon, g[1], g[0]) < 2.5
                assert abs(pos.alt_amsl_m - guard_alt) < 2.0
                # waypoints passed in order (sampled true positions)
                track = [s[vid][0] for s in sampler.samples]
                last_index = -1
                for w in lonlat(path[1:]):
                    near = [
                        i
                        for i, p in enumerate(track)
                        if distance_m(p.lat, p.lon, w[1], w[0]) <= 3.0
                    ]
                    assert near, f"{vid} never came within 3 m of waypoint {w}"
                    assert near[-1] > last_index
                    last_index = near[0]
                # the command log: gotos in path order, transit on one layer of the mission's
                gotos = [
                    c
                    for c in fl.dispatcher.store.commands(mission_id=mission.id, vehicle=vid)
                    if c.command == "goto" and c.result == "ok"
                ]
                payloads = [json.loads(c.payload) for c in gotos]
                legs = [p for p in payloads if p["motion"] == "leg"]
                assert {p["lat"] for p in legs if not p["partial"]} == {
                    w[1] for w in lonlat(path[1:])
                }
                layer = legs[0]["alt_amsl_m"]
                assert all(abs(p["alt_amsl_m"] - layer) < 1e-6 for p in legs)
                layer_of[vid] = layer
                assert payloads[-1]["final"] and payloads[-1]["motion"] == "descent"
                assert payloads[-1]["yaw_deg"] == yaw
                assert abs(payloads[-1]["alt_amsl_m"] - guard_alt) < 1e-6
            # the four paths cross: four distinct layers, one separation apart, from the lowest
            layers = mission_layers(mission, DispatchConfig())
            assert sorted(layer_of.values()) == [layers.altitude(k) for k in (1, 2, 3, 4)]
            # and back, from the air: climbs at the guards under each other's legs
            back = {
                "d1": ([(45.0, 120.0), *east[::-1], (0.0, -10.0)], 0.0),
                "d2": ([(30.0, 120.0), *east[::-1], (15.0, -10.0)], 0.0),
                "d3": ([(15.0, 120.0), *west[::-1], (30.0, -10.0)], 0.0),
                "d4": ([(0.0, 120.0), *west[::-1], (45.0, -10.0)], 0.0),
            }
            again = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 2, back))
            assert again.accepted == 4, again
            assert await wait_until(arrived, 60.0), {v: fl.dispatcher.state(v) for v in orders}
            for vid, (path, _) in back.items():
                pos = fl.fleet.telemetry(vid)[vid].position
                assert pos is not None
                g = lonlat([path[-1]])[0]
                assert distance_m(pos.lat, pos.lon, g[1], g[0]) < 2.5
            await sampler.stop()
            closest, a, b, k = sampler.closest_pair()
            assert len(sampler.samples) > 100
            assert closest >= MIN_SEP - 0.5, f"{a} and {b} came {closest:.1f} m apart (sample {k})"
            assert math.isfinite(closest)
    finally:
        sims.stop()


async def test_safety_gate_refusals_are_per_vehicle_results_and_logged(
    tmp_path: Path, settings: Settings
) -> None:
    """A guard inside a building it does not clear and one outside the geofence are refused
    by the gate with the rule and reason in their results; the third vehicle flies; the log
    says "refused"."""
    home = scenario_home(ORIGIN, 0.0, 0.0)
    sims = start_sims(3, home, spacing_m=15.0)
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            # 28 m + 5 m clearance: the 30 m guard altitude does not clear the roof
            body = mission_body(["d1", "d2", "d3"], height_m=28.0)
            r = await client.post("/v1/missions", json=body, headers=HEADERS)
            assert r.status_code == 201, r.text
            mission = mission_public(fl.missions.store.require_mission(r.json()["id"]))  # type: ignore[union-attr]
            # first up: every vehicle to a guard just south of its home
            up = hand_plan(
                mission.id,
                1,
                {
                    "d1": ([(0.0, 0.0), (0.0, -20.0)], 0.0),
                    "d2": ([(15.0, 0.0), (15.0, -20.0)], 0.0),
                    "d3": ([(30.0, 0.0), (30.0, -20.0)], 0.0),
                },
            )
            first = await fl.dispatcher.dispatch(mission, up)
            assert first.accepted == 3, first
            assert await wait_until(
                lambda: all(fl.dispatcher.state(v) == "arrived" for v in ("d1", "d2", "d3")),
                40.0,
            )
            bad = hand_plan(
                mission.id,
                2,
                {
                    "d1": ([(0.0, -20.0), (10.0, 60.0)], 0.0),  # inside the block
                    "d2": ([(15.0, -20.0), (15.0, -100.0)], 0.0),  # 40 m south of the fence
                    "d3": ([(30.0, -20.0), (50.0, -30.0)], 45.0),  # fine
                },
            )
            answer = await fl.dispatcher.dispatch(mission, bad)
            results = {x.vehicle: x for x in answer.results}
            assert answer.accepted == 1 and answer.total == 3
            assert results["d3"].ok
            assert not results["d1"].ok and results["d1"].error_type == "SafetyViolation"
            assert "keep_out" in (results["d1"].error or "")
            assert "inside keep-out" in (results["d1"].error or "")
            assert not results["d2"].ok and results["d2"].error_type == "SafetyViolation"
            assert "geofence" in (results["d2"].error or "")
            log = fl.dispatcher.store.commands(mission_id=mission.id)
            refused = {(c.vehicle, c.command) for c in log if c.result == "refused"}
            assert {("d1", "goto"), ("d2", "goto")} <= refused
            assert all(c.finished_at is not None for c in log)
            # the refused vehicles hold where they were
            for vid, north in (("d1", 0.0), ("d2", 15.0)):
                pos = fl.fleet.telemetry(vid)[vid].position
                assert pos is not None
                g = lonlat([(north, -20.0)])[0]
                assert distance_m(pos.lat, pos.lon, g[1], g[0]) < 3.0
    finally:
        sims.stop()


async def test_a_level_path_clear_of_the_others_is_flown_at_the_guard_altitude(
    tmp_path: Path, settings: Settings
) -> None:
    """From its guard, d1 goes round the block by two waypoints while d2 stays: every goto of
    that order is a hop at the guard altitude (no climb, no descent), the waypoints in order,
    and d1 never rises above the guard altitude on the way."""
    home = scenario_home(ORIGIN, 0.0, 0.0)
    sims = start_sims(2, home, spacing_m=15.0)
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            r = await client.post("/v1/missions", json=mission_body(["d1", "d2"]), headers=HEADERS)
            assert r.status_code == 201, r.text
            mission = mission_public(fl.missions.store.require_mission(r.json()["id"]))  # type: ignore[union-attr]
            up = {
                "d1": ([(0.0, 0.0), (0.0, -20.0)], 0.0),
                "d2": ([(15.0, 0.0), (15.0, -20.0)], 0.0),
            }
            assert (
                await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 1, up))
            ).accepted == 2

            def arrived() -> bool:
                return all(fl.dispatcher.state(v) == "arrived" for v in ("d1", "d2"))

            assert await wait_until(arrived, 40.0)
            before = len(fl.dispatcher.store.commands(mission_id=mission.id, vehicle="d1"))
            around = [(0.0, -20.0), (-25.0, 35.0), (-25.0, 85.0), (-10.0, 100.0)]
            move = {"d1": (around, 90.0), "d2": ([(15.0, -20.0)], 0.0)}
            sampler = Sampler(sims).start()
            answer = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 2, move))
            assert answer.accepted == 2, answer
            assert await wait_until(arrived, 40.0)
            await sampler.stop()
            guard_alt = ORIGIN[2] + 30.0
            gotos = [
                json.loads(c.payload)
                for c in fl.dispatcher.store.commands(mission_id=mission.id, vehicle="d1")[before:]
                if c.command == "goto" and c.result == "ok"
            ]
            assert {p["motion"] for p in gotos} == {"hop"}, gotos
            assert all(abs(p["alt_amsl_m"] - guard_alt) < 1e-6 for p in gotos)
            assert [p["lat"] for p in gotos if not p["partial"]] == [
                w[1] for w in lonlat(around[1:])
            ]
            assert gotos[-1]["final"] and gotos[-1]["yaw_deg"] == 90.0
            highest = max(s["d1"][0].alt_amsl_m for s in sampler.samples)
            assert highest < guard_alt + 2.0, highest
            pos = fl.fleet.telemetry("d1")["d1"].position
            assert pos is not None
            g = lonlat([around[-1]])[0]
            assert distance_m(pos.lat, pos.lon, g[1], g[0]) < 2.5
    finally:
        sims.stop()


async def test_a_move_past_a_vehicle_holding_its_guard_climbs_over_it(
    tmp_path: Path, settings: Settings
) -> None:
    """d1 holds its guard; d2's next guard is on the far side of it, level at the guard
    altitude. A hop there would pass through d1 (the 3-hour benchmark: a flight home waited
    for "8.0 m from d1's position", failed, and landed under its reserve): d2 climbs to a
    layer, passes over d1, descends at its guard, and the two keep the separation."""
    home = scenario_home(ORIGIN, 0.0, 0.0)
    sims = start_sims(2, home)
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            mission = await post_mission(client, fl, ["d1", "d2"])
            first = {
                "d1": ([(0.0, 0.0), (0.0, -20.0)], 0.0),
                "d2": ([(15.0, 0.0), (15.0, -20.0)], 0.0),
            }
            assert (
                await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 1, first))
            ).accepted == 2
            assert await wait_until(
                lambda: all(fl.dispatcher.state(v) == "arrived" for v in ("d1", "d2")), 40.0
            )
            before = len(fl.dispatcher.store.commands(mission_id=mission.id, vehicle="d2"))
            sampler = Sampler(sims).start()
            # one vehicle flown outside a plan, as a relief or a flight home is
            # its first leg clear of d1 (the hop's own check), its second within 7 m of it
            legs = [(15.0, -20.0), (15.0, -35.0), (-15.0, -20.0)]
            path = [GeoPosition(p[1], p[0], 0.0) for p in lonlat(legs)]
            flown = await fl.dispatcher.fly(mission, "d2", path, 0.0, seq=1, revision=1)
            assert (await flown).ok  # its first command
            assert await wait_until(lambda: fl.dispatcher.state("d2") == "arrived", 40.0)
            await sampler.stop()
            gotos = [
                json.loads(c.payload)
                for c in fl.dispatcher.store.commands(mission_id=mission.id, vehicle="d2")[before:]
                if c.command == "goto" and c.result == "ok"
            ]
            assert gotos and gotos[0]["motion"] == "climb", gotos  # a hop on the old code
            closest = min(
                math.hypot(distance_m(a.lat, a.lon, b.lat, b.lon), a.alt_amsl_m - b.alt_amsl_m)
                for s in sampler.samples
                for a, b in [(s["d1"][0], s["d2"][0])]
            )
            assert closest >= MIN_SEP - 0.5, closest
    finally:
        sims.stop()


async def test_a_vehicle_replanned_mid_descent_ends_the_descent_and_hops(
    tmp_path: Path, settings: Settings
) -> None:
    """d1 is re-planned while it descends at its guard to the guard altitude, to a guard a
    hop away: its first goto of the new order ends that descent where it is (airspace it has
    already), then it hops at the guard altitude -- it does not climb back to a layer."""
    home = scenario_home(ORIGIN, 0.0, 0.0)
    sims = start_sims(1, home)
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            r = await client.post("/v1/missions", json=mission_body(["d1"]), headers=HEADERS)
            assert r.status_code == 201, r.text
            mission = mission_public(fl.missions.store.require_mission(r.json()["id"]))  # type: ignore[union-attr]
            guard_alt = ORIGIN[2] + 30.0
            first = {"d1": ([(0.0, 0.0), (0.0, -20.0)], 0.0)}
            assert (
                await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 1, first))
            ).accepted == 1
            g1 = lonlat([(0.0, -20.0)])[0]

            def descending_at_guard() -> bool:
                pos = fl.fleet.telemetry("d1")["d1"].position
                return (
                    pos is not None
                    and distance_m(pos.lat, pos.lon, g1[1], g1[0]) < 2.0
                    and guard_alt + 4.0 < pos.alt_amsl_m < guard_alt + 8.0
                )

            assert await wait_until(descending_at_guard, 40.0, poll_s=0.005)
            before = len(fl.dispatcher.store.commands(mission_id=mission.id, vehicle="d1"))
            start_alt = sims.fleet.handles[0].vehicle.position().alt_amsl_m
            sampler = Sampler(sims).start()
            move = {"d1": ([(0.0, -20.0), (0.0, -45.0)], 90.0)}
            answer = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 2, move))
            assert answer.accepted == 1, answer

            def arrived() -> bool:
                return fl.dispatcher.state("d1") == "arrived"

            assert await wait_until(arrived, 40.0)
            await sampler.stop()
            gotos = [
                json.loads(c.payload)
                for c in fl.dispatcher.store.commands(mission_id=mission.id, vehicle="d1")[before:]
                if c.command == "goto" and c.result == "ok"
            ]
            assert gotos[0]["motion"] == "descent", gotos
            assert abs(gotos[0]["alt_amsl_m"] - guard_alt) < 1e-6
            assert distance_m(gotos[0]["lat"], gotos[0]["lon"], g1[1], g1[0]) < 2.0
            assert {p["motion"] for p in gotos[1:]} == {"hop"}, gotos
            highest = max(s["d1"][0].alt_amsl_m for s in sampler.samples)
            assert highest < start_alt + 1.0, (highest, start_alt)
            pos = fl.fleet.telemetry("d1")["d1"].position
            assert pos is not None
            g2 = lonlat([(0.0, -45.0)])[0]
            assert distance_m(pos.lat, pos.lon, g2[1], g2[0]) < 2.5
            assert abs(pos.alt_amsl_m - guard_alt) < 1.5
    finally:
        sims.stop()
