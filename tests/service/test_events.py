"""``GET /v1/events`` over a real WebSocket: plan, dispatch and health events; token checks."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

import pytest
import websockets
from pydantic import SecretStr
from websockets.exceptions import ConnectionClosed

from planner.scenarios import report_city
from service.events import EventBus, EventKind, SlowSubscriberError, SubscriptionClosedError
from service.scenario_geojson import scenario_mission_body, scenario_route_bodies
from service.settings import Settings
from tests.service.fleet_support import (
    scenario_home,
    start_sims,
    uvicorn_server,
    with_fleet,
)

OPERATOR = "op-7d1c2b9e8f4a6c3d5e0b1a2f"
OBSERVER = "ob-4e8a1c7d2b9f0e6a3c5d8b1f"
SCENARIO = report_city()


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(
        db_path=tmp_path / "pg.db",
        tokens=SecretStr(f"{OPERATOR}:operator,{OBSERVER}:observer"),
    )


async def next_of(ws: Any, kind: str, timeout_s: float = 20.0, **match: Any) -> dict[str, Any]:
    """The next message of type ``kind`` whose members equal ``match``."""
    end = time.monotonic() + timeout_s
    while True:
        left = end - time.monotonic()
        assert left > 0, f"no {kind} event {match} within {timeout_s} s"
        message: dict[str, Any] = json.loads(await asyncio.wait_for(ws.recv(), left))
        if message["type"] == kind and all(message.get(k) == v for k, v in match.items()):
            return message


async def test_stream_carries_plan_dispatch_and_health_events(
    tmp_path: Path, settings: Settings
) -> None:
    """An observer (token as first message) sees the plan of a route update, the dispatch
    results per vehicle, and the lost/back health events of a cut and restored link."""
    sims = start_sims(2, scenario_home(SCENARIO.geodetic_origin, 30.0, 15.0))
    try:
        cfg = with_fleet(settings, tmp_path / "f.toml", sims)
        async with uvicorn_server(cfg) as where:
            import httpx

            headers = {"Authorization": f"Bearer {OPERATOR}"}
            async with (
                httpx.AsyncClient(base_url=f"http://{where}", timeout=60.0) as client,
                websockets.connect(f"ws://{where}/v1/events") as ws,
            ):
                await ws.send(json.dumps({"token": OBSERVER}))
                hello = json.loads(await ws.recv())
                assert hello["type"] == "hello" and hello["role"] == "observer"
                # both vehicles connected (their first-contact events came during startup)
                end = time.monotonic() + 20.0
                while True:
                    data = (await client.get("/v1/fleet", headers=headers)).json()["data"]
                    if all(v["health"] == "connected" and v["position"] for v in data):
                        break
                    assert time.monotonic() < end, data
                    await asyncio.sleep(0.1)
                await asyncio.sleep(1.2)  # the simulated ArduPilot's EKF
                body = scenario_mission_body(
                    SCENARIO, vehicles=["d1", "d2"], robots=2, candidates=128, auto_dispatch=True
                )
                r = await client.post("/v1/missions", json=body, headers=headers)
                assert r.status_code == 201, r.text
                mission = r.json()["id"]
                route = scenario_route_bodies(SCENARIO, steps=[5])[0]
                r = await client.post(f"/v1/missions/{mission}/route", json=route, headers=headers)
                assert r.status_code == 200, r.text
                plan = await next_of(ws, "plan", mission=mission)
                assert plan["data"]["seq"] == route["properties"]["seq"]
                assert plan["data"]["robots"] == 2
                dispatch = await next_of(ws, "dispatch", mission=mission)
                results = dispatch["data"]["results"]
                assert sorted(x["vehicle"] for x in results) == ["d1", "d2"]
                assert all(x["ok"] and x["command"] == "takeoff" for x in results), results
                telemetry = await next_of(ws, "telemetry")
                assert {v["id"] for v in telemetry["data"]["vehicles"]} == {"d1", "d2"}
                sims.handle("d2").cut_link()
                while True:  # connected -> degraded (late heartbeat) -> lost
                    lost = await next_of(ws, "health", vehicle="d2", timeout_s=10.0)
                    if lost["data"]["current"] == "lost":
                        break
                    assert lost["data"]["current"] == "degraded", lost
                replan = await next_of(ws, "replan", vehicle="d2", timeout_s=20.0)
                assert replan["data"]["cause"] == "vehicle_lost:d2"
                sims.handle("d2").restore_link()
                back = await next_of(ws, "health", vehicle="d2", timeout_s=10.0)
                assert back["data"]["previous"] == "lost"
    finally:
        sims.stop()


@pytest.mark.parametrize(
    ("query", "first"),
    [
        ("", None),  # nothing at all: the server waits for a first message, then refuses
        ("", json.dumps({"token": "not-a-token-0123456789"})),
        ("", "not json"),
        ("?token=wrong-token-0123456789", None),
    ],
)
async def test_stream_refuses_missing_or_wrong_tokens(
    settings: Settings, query: str, first: str | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without a valid token: an ``unauthorized`` error message and close code 4401."""
    import service.api.events as events_api

    monkeypatch.setattr(events_api, "AUTH_TIMEOUT_S", 0.5)
    async with (
        uvicorn_server(settings) as where,
        websockets.connect(f"ws://{where}/v1/events{query}") as ws,
    ):
        if first is not None:
            await ws.send(first)
        message = json.loads(await asyncio.wait_for(ws.recv(), 10.0))
        assert message["type"] == "error" and message["error"] == "unauthorized"
        with pytest.raises(ConnectionClosed) as closed:
            await asyncio.wait_for(ws.recv(), 10.0)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 4401


async def test_a_token_in_the_url_is_refused_and_a_bearer_subprotocol_accepted(
    settings: Settings, caplog: pytest.LogCaptureFixture
) -> None:
    """Even a valid token is refused in the URL (it would be logged), naming the two ways that
    are accepted; ``bearer.<token>`` as a subprotocol is selected and authenticates."""
    async with uvicorn_server(settings) as where:
        async with websockets.connect(f"ws://{where}/v1/events?token={OBSERVER}") as ws:
            message = json.loads(await asyncio.wait_for(ws.recv(), 10.0))
            assert message["error"] == "unauthorized"
            assert "URL" in message["reason"] and "bearer.<token>" in message["reason"]
            with pytest.raises(ConnectionClosed) as closed:
                await asyncio.wait_for(ws.recv(), 10.0)
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 4401
        async with websockets.connect(
            f"ws://{where}/v1/events",
            subprotocols=[f"bearer.{OBSERVER}"],  # type: ignore[list-item]
        ) as ws:
            assert ws.subprotocol == f"bearer.{OBSERVER}"
            hello = json.loads(await asyncio.wait_for(ws.recv(), 10.0))
            assert hello["type"] == "hello" and hello["role"] == "observer"


async def test_a_full_subscriber_is_dropped_and_told_how_many_events_it_lost() -> None:
    """A subscriber whose queue overflows is dropped (no gap, no silent loss): it keeps no
    events, ``get`` says how many it lost; the publisher and the others go on with all."""
    bus = EventBus()
    slow = bus.subscribe(maxsize=3, client="192.0.2.7")
    fast = bus.subscribe(maxsize=100)
    assert (bus.subscribers, bus.clients, bus.next_id) == (2, 1, 1)
    for i in range(10):
        bus.publish(EventKind.TELEMETRY, {"i": i})
    assert slow.overflowed and slow.closed and slow.pending == 0
    assert slow.undelivered == 4  # the three waiting and the fourth that found them there
    with pytest.raises(SlowSubscriberError) as lost:
        await slow.get(1.0)
    assert lost.value.undelivered == 4 and "4 events undelivered" in str(lost.value)
    with pytest.raises(SlowSubscriberError):
        slow.get_nowait()
    assert (bus.subscribers, bus.clients) == (1, 0)
    got = [await fast.get(1.0) for _ in range(10)]
    assert [e.data["i"] for e in got] == list(range(10))
    assert [e.id for e in got] == list(range(1, 11))
    assert [e.type_seq for e in got] == list(range(1, 11))
    fast.close()
    with pytest.raises(SubscriptionClosedError):
        await fast.get(1.0)


async def test_a_filtered_subscriber_can_check_each_type_for_gaps() -> None:
    """With kinds, ids skip the other kinds but each kind's ``type_seq`` counts up by one
    from what the bus announced at subscription; an iterator ends when closed."""
    bus = EventBus()
    bus.publish(EventKind.PLAN, {"seq": 0})
    bus.publish(EventKind.HEALTH, {})
    only = bus.subscribe(kinds={EventKind.PLAN, EventKind.DISPATCH})
    assert bus.next_id == 3
    assert bus.next_type_seq(EventKind.PLAN) == 2
    assert bus.next_type_seq(EventKind.DISPATCH) == 1
    for kind in (EventKind.HEALTH, EventKind.PLAN, EventKind.TELEMETRY, EventKind.DISPATCH):
        bus.publish(kind, {})
    bus.publish(EventKind.PLAN, {"seq": 2})
    only.close()  # what it holds is still handed out, then iteration stops
    got = [event async for event in only]
    assert [(e.type, e.id, e.type_seq) for e in got] == [
        (EventKind.PLAN, 4, 2),
        (EventKind.DISPATCH, 6, 1),
        (EventKind.PLAN, 7, 3),
    ]
    assert got[0].json_text() is got[0].json_text()  # serialized once for every client
    assert json.loads(got[2].json_text())["data"] == {"seq": 2}


async def test_a_failed_replan_holds_the_vehicles_and_is_an_event(
    tmp_path: Path, settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The planner failing on a lost-vehicle re-plan: the others hold where they are (a logged
    hold command), a planner_error event says why, and the service keeps answering."""
    from planner.errors import PlannerError
    from service.planning import PlanningState
    from tests.service.fleet_support import fleet_app, wait_until

    sims = start_sims(2, scenario_home(SCENARIO.geodetic_origin, 30.0, 15.0))
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            headers = {"Authorization": f"Bearer {OPERATOR}"}
            body = scenario_mission_body(
                SCENARIO, vehicles=["d1", "d2"], robots=2, candidates=128, auto_dispatch=True
            )
            r = await client.post("/v1/missions", json=body, headers=headers)
            mission = r.json()["id"]
            route = scenario_route_bodies(SCENARIO, steps=[5])[0]
            r = await client.post(f"/v1/missions/{mission}/route", json=route, headers=headers)
            assert r.status_code == 200, r.text
            assert await wait_until(
                lambda: all(fl.dispatcher.state(v) == "arrived" for v in ("d1", "d2")), 30.0
            )

            def broken(*args: object, **kwargs: object) -> None:
                raise PlannerError("solver exploded (test)")

            monkeypatch.setattr(PlanningState, "plan", broken)
            with fl.bus.subscription() as sub:
                sims.handle("d2").cut_link()
                end = time.monotonic() + 15.0
                while True:
                    event = await sub.get(max(0.1, end - time.monotonic()))
                    if event.type is EventKind.PLANNER_ERROR:
                        break
            assert event.mission == mission and event.vehicle == "d2"
            assert event.data["cause"] == "vehicle_lost:d2" and not event.data["ok"]
            assert [h["vehicle"] for h in event.data["held"]] == ["d1"]
            assert event.data["held"][0]["ok"]
            holds = [
                c for c in fl.dispatcher.store.commands(mission_id=mission) if c.command == "hold"
            ]
            assert [(c.vehicle, c.result) for c in holds] == [("d1", "ok")]
            assert (await client.get("/healthz")).status_code == 200
            assert fl.dispatcher.state("d1") == "idle"
    finally:
        sims.stop()
