"""Soak: the full service on simulated vehicles under 50 event clients, route updates at 5/s,
fleet commands and dashboard polling; nothing lost, nothing growing, the store consistent.

The load and its checks are :func:`benchmarks.soak.run_soak` (``make bench`` runs it for two
minutes and times it); here it runs for half a minute and only its promises are asserted.
"""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest
from pydantic import SecretStr

from benchmarks.soak import SoakConfig, run_soak
from planner.scenarios import report_city
from service.assembly import build_app
from service.scenario_geojson import scenario_mission_body, scenario_route_bodies
from service.settings import Settings
from tests.service.fleet_support import (
    FAST,
    link,
    scenario_home,
    start_sims,
    wait_fleet_ready,
    with_fleet,
)
from tests.service.test_event_limits import serve

OPERATOR = "op-7d1c2b9e8f4a6c3d5e0b1a2f"
OBSERVER = "ob-4e8a1c7d2b9f0e6a3c5d8b1f"
SCENARIO = report_city()
VEHICLES = ["d1", "d2", "d3"]
CONFIG = SoakConfig(
    duration_s=24.0,
    warmup_s=8.0,
    clients=50,
    filtered=10,
    route_hz=5.0,
    unloaded_updates=5,  # a first plan before the dashboards poll for it
    command_every_s=4.0,
    pollers=2,
    poll_every_s=1.0,
    settle_s=15.0,
)
#: RSS may grow this much after the warm-up: allocator arenas and SQLite's page cache
#: settle, the store's file grows; a leak per event or per request (~100 route updates,
#: ~10,000 event sends) would pass it.
RSS_GROWTH_MAX = 0.05
#: Descriptors may differ by this many after the warm-up (an HTTP connection re-opened).
FDS_SLACK = 6


@pytest.mark.slow
@pytest.mark.timeout(120)
async def test_soak_nothing_lost_nothing_growing_store_consistent(tmp_path: Path) -> None:
    """Every client gets every event in order and none is dropped; RSS and open files stay
    flat after the warm-up; every route POST is 200 and stored with its plan, seqs
    increasing, revisions without gaps; every other answer is one the API documents."""
    settings = Settings(
        db_path=tmp_path / "pg.db",
        tokens=SecretStr(f"{OPERATOR}:operator,{OBSERVER}:observer"),
    )
    sims = start_sims(len(VEHICLES), scenario_home(SCENARIO.geodetic_origin, 30.0, 15.0))
    try:
        app = build_app(with_fleet(settings, tmp_path / "fleet.toml", sims), fleet_options=FAST)
        async with serve(app) as where:
            await wait_fleet_ready(link(app), sims)
            body = scenario_mission_body(
                SCENARIO, vehicles=VEHICLES, robots=3, candidates=128, auto_dispatch=True
            )
            async with httpx.AsyncClient(base_url=f"http://{where}", timeout=60.0) as client:
                r = await client.post(
                    "/v1/missions", json=body, headers={"Authorization": f"Bearer {OPERATOR}"}
                )
                assert r.status_code == 201, r.text
                mission = r.json()["id"]
            report = await run_soak(
                app,
                where,
                operator=OPERATOR,
                observer=OBSERVER,
                mission_id=mission,
                routes=scenario_route_bodies(SCENARIO),
                vehicles=VEHICLES,
                config=CONFIG,
            )
    finally:
        sims.stop()
    summary = report.to_json()
    print({k: summary[k] for k in sorted(summary) if k not in ("config", "samples")})

    # events: all 50 alive, none lost or out of order, each got plenty
    assert report.clients_alive == CONFIG.clients, report.clients_dropped
    assert not report.clients_dropped and not report.limits_hit
    assert report.events_lost == 0 and report.out_of_order == 0
    assert report.events_published > 100
    assert report.events_delivered > CONFIG.clients * 50

    # the load happened: route updates near 5/s, commands, polling
    assert report.route_updates >= 0.6 * CONFIG.route_hz * CONFIG.duration_s
    assert report.statuses["route"] == {"200": report.route_updates}
    assert sum(report.statuses["command"].values()) >= 3
    assert set(report.statuses["command"]) == {"200"}
    assert set(report.statuses["poll"]) == {"200"}
    assert sum(report.statuses["poll"].values()) >= 2 * 3 * 10
    assert not report.undocumented

    # flat after the warm-up
    assert len(report.samples) >= CONFIG.duration_s - 2
    assert report.rss_growth < RSS_GROWTH_MAX, report.samples
    assert report.fds_max - report.fds_baseline <= FDS_SLACK, report.samples
    assert report.fds_after_close <= report.fds_before_load + FDS_SLACK

    # the store: every answered update stored with its plan, nothing half-applied
    assert report.store_issues == []
    assert report.stored_updates == report.route_updates
    assert report.stored_plans > report.stored_updates  # the commands' re-plans too
