"""Planning ahead of the parade: the clock, the stretch planned, the fall-backs, predicted
re-plans, and every anticipatory guard through the same safety gate as a reactive one."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import SecretStr, ValidationError

from fleet.types import GeoPosition, GotoTarget
from planner.scenarios import polyline_length, report_city, route_stretch
from service.anticipation import INSTANCE_STEP_S, MIN_LOOKAHEAD_S, Anticipation
from service.anticipation_options import AnticipationOptions
from service.api.plans import mission_routers
from service.app import create_app
from service.dispatch import DispatchConfig
from service.dispatch.gate import mission_gate
from service.missions import mission_extension, mission_public
from service.scenario_geojson import scenario_frame, scenario_mission_body
from service.settings import Settings

OPERATOR = "op-7d1c2b9e8f4a6c3d5e0b1a2f"
OP = {"Authorization": f"Bearer {OPERATOR}"}
SCENARIO = report_city()
EPOCH = datetime(2026, 7, 14, 10, 0, tzinfo=UTC)
SPEED = 1.3


def _stretch(head_m: float, length_m: float = 120.0) -> np.ndarray:
    return route_stretch(SCENARIO.route, max(0.0, head_m - length_m), head_m)


def test_the_parade_clock_follows_the_updates_rate() -> None:
    """Updates whose timestamps run 4x faster than they arrive (a simulation faster than life)
    give rate 4; arrival jitter around real time stays exactly 1, and so does a backlog."""
    ahead = Anticipation.start(AnticipationOptions(), SCENARIO.route)
    fast = ahead
    real = ahead
    for k in range(4):
        fast = fast.observe(
            EPOCH + timedelta(seconds=40 * k), _stretch(150 + 52 * k), 1000 + 10 * k
        )
        jitter = (0.3, -0.2, 0.4, 0.0)[k]
        real = real.observe(
            EPOCH + timedelta(seconds=30 * k), _stretch(150 + 39 * k), 1000 + 30 * k + jitter
        )
    assert fast.rate == pytest.approx(4.0, rel=1e-6)
    assert real.rate == 1.0
    # a backlog of three updates posted within a second is no clock: rate 1
    backlog = ahead
    for k in range(3):
        at = EPOCH + timedelta(seconds=30 * k)
        backlog = backlog.observe(at, _stretch(150 + 39 * k), 2000 + 0.1 * k)
    assert backlog.rate == 1.0
    assert fast.parade_now(1035.0) == pytest.approx(EPOCH.timestamp() + 120 + 4 * 5.0)


@pytest.mark.parametrize("mode", ["ahead", "reactive"])
def test_where_the_parade_is_now_walks_on_between_updates(mode: str) -> None:
    """The coverage monitor's route (:meth:`Anticipation.now_route`): 20 s after the last of
    three updates 30 s apart, the parade's stretch 26 m on along the route -- in either
    planning mode; without timed updates, none."""
    ahead = Anticipation.start(AnticipationOptions(mode=mode), SCENARIO.route)
    assert ahead.now_route(1000.0) is None
    untimed = ahead.observe(None, _stretch(150), 1000.0)
    assert untimed.now_route(1010.0) is None
    for k in range(3):
        ahead = ahead.observe(
            EPOCH + timedelta(seconds=30 * k), _stretch(150 + 39 * k), 1000 + 30 * k
        )
    now = ahead.now_route(1060.0 + 20.0)
    assert now is not None
    expected = _stretch(228 + SPEED * 20)
    assert np.allclose(now[-1], expected[-1], atol=2.0), (now[-1], expected[-1])
    assert np.allclose(now[0], expected[0], atol=2.0)
    assert polyline_length(now) == pytest.approx(120.0, abs=2.0)
    # at the last update's arrival: the route as it was posted
    assert np.allclose(ahead.now_route(1060.0)[-1], _stretch(228)[-1], atol=1.0)


def test_ahead_plans_the_union_from_the_tail_now_to_the_head_after_lead_and_hold() -> None:
    options = AnticipationOptions(lead_s=12.0, hold_s=20.0)
    ahead = Anticipation.start(options, SCENARIO.route)
    for k in range(3):
        ahead = ahead.observe(
            EPOCH + timedelta(seconds=30 * k), _stretch(150 + 39 * k), 1000 + 30 * k
        )
    posted = _stretch(150 + 78)
    target = ahead.target(posted, 1060.0 + 10.0)  # 10 s after the last update
    assert target.mode == "ahead"
    assert target.speed_m_s == pytest.approx(SPEED, rel=0.02)
    # tail now: 10 s on; head 10 + 12 + 20 s on: the parade's length plus 42 s of walking
    assert polyline_length(target.route) == pytest.approx(120 + SPEED * (12 + 20), abs=3.0)
    assert np.allclose(target.route[-1], _stretch(228 + SPEED * 42)[-1], atol=3.0), (
        "the head of the union is where the head will be"
    )
    # its instances, every 5 s at most: the parade's stretch at each, along the union
    assert target.offsets_s[0] == 0.0 and target.offsets_s[-1] == pytest.approx(32.0)
    assert max(np.diff(target.offsets_s)) <= INSTANCE_STEP_S + 1e-9
    assert target.spans_m[0][0] == pytest.approx(0.0, abs=1e-6)
    assert target.spans_m[-1][1] == pytest.approx(polyline_length(target.route), abs=1e-6)
    for (t0, h0), (t1, h1), dt in zip(
        target.spans_m, target.spans_m[1:], np.diff(target.offsets_s), strict=False
    ):
        assert t1 - t0 == pytest.approx(SPEED * dt, rel=0.05)
        assert h1 - h0 == pytest.approx(SPEED * dt, rel=0.05)
    public = target.public()
    assert public["mode"] == "ahead" and public["lead_s"] == 12.0
    assert datetime.fromisoformat(public["until"]) - datetime.fromisoformat(public["from"]) == (
        timedelta(seconds=32)
    )


def test_a_measured_lead_counts_the_drones_that_moved_and_looks_far_enough_ahead() -> None:
    """Without a fixed ``lead_s`` the lead is the median flight of the drones that moved
    (those that stayed fly 0 s), and the horizon looks at least ``MIN_LOOKAHEAD_S`` ahead."""
    ahead = Anticipation.start(AnticipationOptions(hold_s=20.0), SCENARIO.route)
    for k in range(3):
        ahead = ahead.observe(
            EPOCH + timedelta(seconds=30 * k), _stretch(150 + 39 * k), 1000 + 30 * k
        )
    ahead = ahead.planned(1060.0, [0.0, 0.0, 0.0, 50.0, 70.0])
    assert ahead.lead_s == pytest.approx(60.0)
    target = ahead.target(_stretch(228), 1060.0)
    assert target.until_t is not None and target.from_t is not None
    assert target.until_t - target.from_t == pytest.approx(60.0 + 20.0)
    short = ahead.planned(1060.0, [0.0, 4.0])
    target = short.target(_stretch(228), 1060.0)
    assert target.until_t is not None and target.from_t is not None
    assert short.lead_s == pytest.approx(4.0)
    assert target.until_t - target.from_t == pytest.approx(MIN_LOOKAHEAD_S + 20.0)
    assert target.lead_s == MIN_LOOKAHEAD_S


def test_move_cost_and_its_old_name() -> None:
    """``move_cost`` defaults to 0.02; a mission stored with ``stay_margin`` (its old name)
    loads with it as the move cost; both at once, or one out of range, are refused."""
    assert AnticipationOptions().move_cost == 0.02
    assert AnticipationOptions.model_validate({"stay_margin": 0.05}).move_cost == 0.05
    with pytest.raises(ValidationError, match="move_cost"):
        AnticipationOptions.model_validate({"stay_margin": 0.05, "move_cost": 0.01})
    with pytest.raises(ValidationError, match="move_cost"):
        AnticipationOptions.model_validate({"move_cost": 1.5})


@pytest.mark.parametrize("case", ["reactive_mode", "no_timestamp", "first_update", "stopped"])
def test_it_falls_back_to_the_posted_route(case: str) -> None:
    mode = "reactive" if case == "reactive_mode" else "ahead"
    ahead = Anticipation.start(AnticipationOptions(mode=mode), SCENARIO.route)
    heads = [150.0, 150.0, 150.0, 150.0] if case == "stopped" else [150.0, 189.0, 228.0, 267.0]
    count = 1 if case == "first_update" else len(heads)
    for k in range(count):
        stamp = None if case == "no_timestamp" else EPOCH + timedelta(seconds=30 * k)
        ahead = ahead.observe(stamp, _stretch(heads[k]), 1000 + 30 * k)
    posted = _stretch(heads[count - 1])
    target = ahead.target(posted, 1000 + 30 * count)
    assert target.mode == "reactive"
    assert target.route is posted
    assert not ahead.replan_due(1e9)


def test_a_predicted_replan_is_due_every_replan_s_of_parade_time() -> None:
    ahead = Anticipation.start(AnticipationOptions(replan_s=10.0), SCENARIO.route)
    for k in range(2):
        ahead = ahead.observe(
            EPOCH + timedelta(seconds=20 * k), _stretch(150 + 26 * k), 1000 + 5 * k
        )
    assert ahead.rate == pytest.approx(4.0)
    planned = ahead.planned(1005.0, [3.0, 5.0, 9.0])
    assert planned.lead_s == pytest.approx(5.0 * 4.0)  # median flight, in parade seconds
    assert not planned.replan_due(1007.0)  # 2 wall s = 8 parade s
    assert planned.replan_due(1007.6)


@contextlib.asynccontextmanager
async def _service(settings: Settings) -> AsyncIterator[tuple[FastAPI, httpx.AsyncClient]]:
    """The mission part of the service (no fleet: any vehicle names), lifespan running."""
    app = create_app(settings, routers=mission_routers(), extensions=[mission_extension()])
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t", timeout=60) as c:
            yield app, c


def _timed_route(head_m: float, at: datetime, seq: int) -> dict[str, Any]:
    frame = scenario_frame(SCENARIO)
    line = frame.to_lonlat(_stretch(head_m)).tolist()
    return {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": line},
        "properties": {"seq": seq, "timestamp": at.isoformat()},
    }


async def test_the_service_plans_ahead_and_replans_between_updates(tmp_path: Path) -> None:
    """Two timestamped updates (1.3 m/s): the second plan is for the union ahead (its route
    points reach beyond the posted head, planned_for says so on the plan and every guard);
    then a predicted re-plan comes on its own, a new revision of the same seq."""
    settings = Settings(db_path=tmp_path / "a.db", tokens=SecretStr(f"{OPERATOR}:operator"))
    body = scenario_mission_body(
        SCENARIO,
        vehicles=["d1", "d2", "d3"],
        robots=3,
        candidates=512,
        anticipation={"mode": "ahead", "lead_s": 10.0, "hold_s": 20.0, "replan_s": 2.0},
    )
    async with _service(settings) as (app, client):
        created = await client.post("/v1/missions", json=body, headers=OP)
        assert created.status_code == 201, created.text
        mission = created.json()["id"]
        now = datetime.now(UTC)
        first = await client.post(
            f"/v1/missions/{mission}/route",
            json=_timed_route(150, now - timedelta(seconds=30), 1),
            headers=OP,
        )
        assert first.json()["properties"]["planned_for"]["mode"] == "reactive"
        second = await client.post(
            f"/v1/missions/{mission}/route", json=_timed_route(189, now, 2), headers=OP
        )
        plan = second.json()
        props = plan["properties"]
        assert props["planned_for"]["mode"] == "ahead", props["planned_for"]
        assert props["planned_for"]["speed_m_s"] == pytest.approx(SPEED, rel=0.05)
        frame = scenario_frame(SCENARIO)
        points = frame.to_enu(
            np.array(
                [
                    f["geometry"]["coordinates"][:2]
                    for f in plan["features"]
                    if f["properties"]["kind"] == "route_point"
                ]
            )
        )
        posted_head = _stretch(189)[-1]
        # the farthest route point along the route is ~1.3 x 30 s beyond the posted head
        beyond = np.linalg.norm(points - posted_head, axis=1).max()
        assert beyond > 25.0
        guards = [f for f in plan["features"] if f["properties"]["kind"] == "guard"]
        assert all(g["properties"]["planned_for"] == props["planned_for"] for g in guards)
        # each guard counted from its vehicle's arrival, never before the plan's moment
        start = datetime.fromisoformat(props["planned_for"]["from"])
        for g in guards:
            assert datetime.fromisoformat(g["properties"]["on_station_at"]) >= start
        assert all(
            f["properties"]["on_station_at"] is None
            for f in first.json()["features"]
            if f["properties"]["kind"] == "guard"
        ), "a reactive plan makes no arrival promise"
        # the re-plan loop polls at a quarter of replan_s on the parade's clock (rate 1 here)
        assert app.state.mission_service._poll_s(1.0) == pytest.approx(0.5)
        # a predicted re-plan follows within replan_s (plus the poll)
        for _ in range(60):
            latest = (await client.get(f"/v1/missions/{mission}/plans/latest", headers=OP)).json()
            if latest["properties"]["trigger"] == "predicted":
                break
            await asyncio.sleep(0.1)
        assert latest["properties"]["trigger"] == "predicted"
        assert latest["properties"]["seq"] == 2 and latest["properties"]["revision"] >= 1
        assert latest["properties"]["planned_for"]["from"] > props["planned_for"]["from"]
        # a vehicle whose guard the re-plan keeps is there already: on station from now
        before = {g["properties"]["vehicle"]: g["properties"]["candidate"] for g in guards}
        at = datetime.fromisoformat(latest["properties"]["planned_for"]["from"])
        for g in latest["features"]:
            p = g["properties"]
            if p["kind"] == "guard" and before.get(p["vehicle"]) == p["candidate"]:
                assert datetime.fromisoformat(p["on_station_at"]) == at


@settings(
    max_examples=8,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    speed=st.floats(0.4, 2.5),
    interval=st.floats(8.0, 60.0),
    start=st.floats(60.0, 700.0),
    lead=st.one_of(st.none(), st.floats(0.0, 60.0)),
)
def test_every_anticipatory_guard_passes_todays_safety_gate(
    tmp_path_factory: pytest.TempPathFactory,
    speed: float,
    interval: float,
    start: float,
    lead: float | None,
) -> None:
    """Whatever the parade's speed, update interval and position, the guards of a plan made
    ahead pass the mission's safety gate (fence, buildings, altitude band, separation)
    exactly as a reactive plan's must."""
    tmp = tmp_path_factory.mktemp("gate")

    async def run() -> None:
        settings = Settings(db_path=tmp / "g.db", tokens=SecretStr(f"{OPERATOR}:operator"))
        body = scenario_mission_body(
            SCENARIO,
            vehicles=["d1", "d2", "d3", "d4"],
            robots=4,
            candidates=512,
            anticipation={"mode": "ahead", "lead_s": lead, "hold_s": 30.0, "replan_s": 0.0},
        )
        async with _service(settings) as (app, client):
            mission = (await client.post("/v1/missions", json=body, headers=OP)).json()["id"]
            now = datetime.now(UTC)
            total = polyline_length(SCENARIO.route)
            plans = []
            for k in range(3):
                head = min(start + speed * interval * k, total - 1.0)
                at = now - timedelta(seconds=interval * (2 - k))
                r = await client.post(
                    f"/v1/missions/{mission}/route", json=_timed_route(head, at, k + 1), headers=OP
                )
                assert r.status_code == 200, r.text
                plans.append(r.json())
            store = app.state.store
            spec = mission_public(store.require_mission(mission))
            gate = mission_gate(spec, DispatchConfig())
            for plan in plans[1:]:
                targets = {
                    f["properties"]["vehicle"]: GotoTarget(
                        GeoPosition(
                            f["geometry"]["coordinates"][1],
                            f["geometry"]["coordinates"][0],
                            f["geometry"]["coordinates"][2],
                        ),
                        f["properties"]["heading_deg"],
                    )
                    for f in plan["features"]
                    if f["properties"]["kind"] == "guard"
                }
                assert len(targets) == 4
                assert gate.check_batch(targets) == {}, plan["properties"]["planned_for"]

    asyncio.run(run())
