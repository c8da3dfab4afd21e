"""Realized coverage in the service: the monitor's accounting, and a flight where the drones
reach their guards (realized ~ planned), then one lands (below the plan, points unseen)."""

from __future__ import annotations

import asyncio
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import SecretStr

from planner.scenarios import report_city, route_stretch
from service.coverage_monitor import (
    BELOW_PLAN_FRACTION,
    CoverageMonitor,
    CoverageSample,
    sample_of,
)
from service.metrics import Metrics
from service.mission_runtime import FleetNow, MissionRuntime
from service.planning import PlanningState
from service.scenario_geojson import (
    route_feature,
    scenario_frame,
    scenario_mission_body,
    scenario_route_bodies,
)
from service.schemas import MissionCreate, MissionPublic, RouteUpdateIn
from service.settings import Settings
from service.store import Store
from tests.service.fleet_support import (
    at_guards,
    fleet_app,
    scenario_home,
    start_sims,
    wait_until,
)

OPERATOR = "op-7d1c2b9e8f4a6c3d5e0b1a2f"
OP = {"Authorization": f"Bearer {OPERATOR}"}


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _sample(at: datetime, realized: float, planned: float, unseen: int) -> CoverageSample:
    return CoverageSample(
        mission=1,
        seq=1,
        at=at,
        realized_min=realized,
        planned_min=planned,
        unseen_points=unseen,
        points=10,
        vehicles_in_air=2,
    )


def test_the_monitor_accounts_time_below_plan_and_unseen_and_stores_minutes(
    tmp_path: Path,
) -> None:
    """Samples 0.5 s apart across a minute boundary: on plan, below it, a point unseen; the
    totals, the gauges, the counters and the stored minute rows say exactly that."""
    store = Store(tmp_path / "c.db")
    store.create_mission("m", {"name": "m"})
    metrics = Metrics()
    clock = _Clock()
    events: list[tuple[int, dict[str, Any]]] = []
    monitor = CoverageMonitor(
        lambda: [],
        dict,
        store,
        metrics,
        publish=lambda mission, data: events.append((mission, data)),
        clock=clock,
    )
    start = datetime(2026, 12, 17, 10, 0, 58, tzinfo=UTC)
    # (realized, planned, unseen) every 0.5 s: 4 s on plan, 2 s at 90 %, 2 s with a point unseen
    plan = [(2.0, 2.0, 0)] * 8 + [(1.8, 2.0, 0)] * 4 + [(0.0, 2.0, 3)] * 4
    for i, (realized, planned, unseen) in enumerate(plan):
        monitor.record(_sample(start + timedelta(seconds=0.5 * i), realized, planned, unseen))
        clock.now += 0.5
    state = monitor.missions[1]
    # the first sample starts the clock: 15 intervals of 0.5 s
    assert state.observed_s == pytest.approx(7.5)
    assert BELOW_PLAN_FRACTION * 2.0 > 1.8  # 90 % is below the plan, 98 %+ would not be
    assert state.below_plan_s == pytest.approx(4.0)  # 4 at 1.8 and 4 at 0.0 samples
    assert state.unseen_s == pytest.approx(2.0)
    assert metrics.value("paradeguard_coverage_unseen_seconds_total", mission="1") == 2.0
    assert metrics.value("paradeguard_realized_min_coverage", mission="1") == 0.0
    assert metrics.value("paradeguard_planned_min_coverage", mission="1") == 2.0
    # events at most once a second: 16 samples over 7.5 s -> 8
    assert len(events) == 8 and events[-1][1]["current"]["unseen_points"] == 3
    # the minute boundary (10:01:00) closed the first minute; the second is under way
    minutes = store.coverage_minutes(1)
    assert len(minutes) == 1
    first = minutes[0]
    assert first.minute == datetime(2026, 12, 17, 10, 0, tzinfo=UTC)
    assert first.observed_s == pytest.approx(1.5)  # 10:00:58.5 .. 10:00:59.5
    assert first.realized_min_mean == pytest.approx(2.0) and first.below_plan_s == 0.0
    current = monitor.current(1)
    assert current is not None and current["minute"]["partial"] is True
    monitor.flush()
    second = store.coverage_minutes(1)[1]
    assert second.observed_s == pytest.approx(6.0)
    assert second.below_plan_s == pytest.approx(4.0) and second.unseen_s == pytest.approx(2.0)
    assert second.realized_min_low == 0.0
    # time-weighted, each interval at the value that ends it: 2 s at 2.0, 1.8 and 0.0 each
    assert second.realized_min_mean == pytest.approx((2 * 2.0 + 2 * 1.8 + 2 * 0.0) / 6.0)
    assert second.ratio_mean == pytest.approx(second.realized_min_mean / 2.0)
    store.close()


async def test_realized_coverage_follows_the_vehicles(tmp_path: Path) -> None:
    """On station the route gets what the plan promised (within the yaw the vehicles hold);
    a vehicle landed by hand takes its share away at once: below the plan, time counted."""
    scenario = report_city()
    sims = start_sims(3, scenario_home(scenario.geodetic_origin, 30.0, 15.0), spacing_m=15.0)
    settings = Settings(
        db_path=tmp_path / "rc.db", tokens=SecretStr(f"{OPERATOR}:operator:event-control")
    )
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            body = scenario_mission_body(
                scenario, vehicles=["d1", "d2", "d3"], robots=3, candidates=256, auto_dispatch=True
            )
            mission = (await client.post("/v1/missions", json=body, headers=OP)).json()["id"]
            route = scenario_route_bodies(scenario, steps=[0])[0]
            plan = (
                await client.post(f"/v1/missions/{mission}/route", json=route, headers=OP)
            ).json()
            planned = plan["properties"]["min_coverage"]
            assert planned > 0
            guards = {
                f["properties"]["vehicle"]: f["geometry"]["coordinates"]
                for f in plan["features"]
                if f["properties"]["kind"] == "guard"
            }
            assert await wait_until(lambda: at_guards(fl, guards), 60.0)
            await asyncio.sleep(1.5)  # yaw settles; a few samples

            async def current() -> dict[str, Any]:
                got = await client.get(f"/v1/missions/{mission}/coverage", headers=OP)
                assert got.status_code == 200, got.text
                return dict(got.json()["current"])

            on_station = await current()
            assert on_station["current"]["planned_min"] == pytest.approx(planned, abs=1e-6)
            assert on_station["current"]["vehicles_in_air"] == 3
            assert on_station["current"]["ratio"] > 0.9, on_station
            # the vehicle that covers the least-covered point most lands: the route loses
            # what it saw (the others re-plan to make up what two vehicles can)
            weakest = min(
                (f for f in plan["features"] if f["properties"]["kind"] == "route_point"),
                key=lambda f: f["properties"]["coverage"],
            )
            victim = weakest["properties"]["covered_by"][0]
            landed = await client.post(
                f"/v1/fleet/{victim}/commands", json={"command": "land"}, headers=OP
            )
            assert landed.json()["ok"]
            assert await wait_until(lambda: not fl.fleet.telemetry(victim)[victim].in_air, 30.0)
            await asyncio.sleep(1.0)
            after = await current()
            assert after["current"]["vehicles_in_air"] == 2
            assert after["current"]["realized_min"] < BELOW_PLAN_FRACTION * planned, after
            assert after["observed_s"] > on_station["observed_s"]
            metrics = (await client.get("/metrics")).text
            assert f'paradeguard_realized_min_coverage{{mission="{mission}"}}' in metrics
            assert (
                f'paradeguard_coverage_below_plan_seconds_total{{mission="{mission}"}}' in metrics
            )
    finally:
        sims.stop()
    # the lifespan's end stored the minute under way
    with Store(settings.db_path) as store:
        rows = store.coverage_minutes(mission)
    assert rows and sum(r.observed_s for r in rows) > 1.0
    assert any(r.below_plan_s > 0 for r in rows)
    assert np.isfinite([r.realized_min_mean for r in rows]).all()


@pytest.mark.parametrize("timed", [True, False], ids=["timed", "untimed"])
def test_the_monitor_watches_where_the_parade_is_now(timed: bool) -> None:
    """With timed route updates the monitor's points are the parade's stretch now, walked on
    since the last update, and the plan's promise is what its guards on station see of it
    (planning ahead, at least the plan's least coverage of its horizon, which holds that
    stretch); untimed, the plan's own route and ``min_coverage``."""
    scenario = report_city()
    frame = scenario_frame(scenario)
    vehicles = ["d1", "d2", "d3"]
    body = scenario_mission_body(scenario, vehicles=vehicles, robots=3, candidates=256)
    create = MissionCreate.model_validate(body)
    spec = MissionPublic.model_validate(
        {**create.model_dump(), "id": 1, "created_at": datetime.now(UTC)}
    )
    assert spec.anticipation.mode == "ahead"
    runtime = MissionRuntime(spec=spec, state=PlanningState(spec, spec.candidates))
    fleet = FleetNow(vehicles, np.array([[30.0, 15.0], [45.0, 15.0], [60.0, 15.0]]), None, None)
    wall0, speed, length = 1_800_000_000.0, 1.3, 150.0
    epoch = datetime(2026, 7, 14, 10, 0, tzinfo=UTC)
    public = None
    for k in range(2):
        head = 200.0 + speed * 30.0 * k
        stamp = {"timestamp": (epoch + timedelta(seconds=30 * k)).isoformat()} if timed else {}
        feature = route_feature(route_stretch(scenario.route, head - length, head), frame, k + 1,
                                **stamp)  # fmt: skip
        update = RouteUpdateIn.model_validate(feature)
        runtime.anticipation = runtime.ahead().observe(
            update.properties.timestamp, update.to_enu(frame), wall0 + 30 * k
        )
        _, public, state, ahead = runtime.plan(
            update, 1, "route", fleet, runtime.ahead(), 10.0, wall_s=wall0 + 30 * k
        )
        runtime.state, runtime.anticipation = state, ahead
        runtime.remember(public)
    assert public is not None and runtime.plan_view is not None
    later = runtime.coverage_view(wall0 + 30 + 20)
    assert later is not None
    sample = sample_of(later, {}, datetime.now(UTC))
    assert sample.realized_min == 0.0 and sample.vehicles_in_air == 0
    if not timed:
        assert later is runtime.plan_view
        assert sample.planned_min == pytest.approx(public.properties.min_coverage)
        return
    head = 200.0 + speed * 50.0  # 20 s after the second update
    now = route_stretch(scenario.route, head - length, head)
    assert np.allclose(later.points[-1], now[-1], atol=3.0), (later.points[-1], now[-1])
    assert np.allclose(later.points[0], now[0], atol=3.0)
    assert len(later.points) != len(runtime.plan_view.points)  # not the plan's horizon
    assert later.guards is not None and len(later.guards) == 3
    assert sample.planned_min >= 0.95 * public.properties.min_coverage > 0
