"""The dashboard in Debian's headless Chromium against a real uvicorn with 6 simulated drones.

One service for the module (6 fast simulated vehicles, the report's city, auto-dispatch); the
tests run in file order: the live map, the controls by role, then a service restart.
Screenshots go to ``artifacts/screenshots/``.
"""

from __future__ import annotations

import math
import re
import sqlite3
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import Browser, Page, ViewportSize, expect, sync_playwright
from pydantic import SecretStr

from planner.scenarios import report_city
from service.scenario_geojson import scenario_mission_body, scenario_route_bodies
from service.settings import Settings
from tests.service.dashboard_support import (
    SCREENSHOTS,
    ServerThread,
    fleet_ready,
    free_port,
    launch_chromium,
    wait_for,
)
from tests.service.fleet_support import Sims, scenario_home, start_sims, write_fleet_file

OPERATOR = "op-7d1c2b9e8f4a6c3d5e0b1a2f"
OBSERVER = "ob-4e8a1c7d2b9f0e6a3c5d8b1f"
HEADERS = {"Authorization": f"Bearer {OPERATOR}"}
SCENARIO = report_city()
VEHICLES = [f"d{i}" for i in range(1, 7)]
VIEWPORT: ViewportSize = {"width": 1600, "height": 900}
#: Modes a simulated vehicle reports after a hold command (PX4 "hold", ArduCopter "loiter").
HOLD_MODES = {"hold", "loiter", "brake"}


@dataclass
class Env:
    server: ServerThread
    client: httpx.Client
    sims: Sims
    db: Path
    mission: int
    routes: list[dict[str, Any]]
    browser: Browser
    posted: int = 0

    def post_route(self) -> dict[str, Any]:
        route = self.routes[self.posted]
        r = self.client.post(f"/v1/missions/{self.mission}/route", json=route, headers=HEADERS)
        assert r.status_code == 200, r.text
        self.posted += 1
        plan: dict[str, Any] = r.json()
        return plan

    def page(self, token: str | None) -> tuple[Page, list[str]]:
        """A fresh tab (its own sessionStorage) on the dashboard, signed in with ``token``
        through the URL fragment; the list collects the page's uncaught errors."""
        page = self.browser.new_context(viewport=VIEWPORT).new_page()
        page.set_default_timeout(20_000)
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(self.server.url + ("/" if token is None else f"/#token={token}"))
        return page, errors

    def ensure_plan(self) -> None:
        """A plan to look at when a test runs on its own (``-k``)."""
        if self.posted == 0:
            self.post_route()

    def latest_seq(self) -> int:
        r = self.client.get(f"/v1/missions/{self.mission}/plans/latest", headers=HEADERS)
        assert r.status_code == 200, r.text
        seq: int = r.json()["properties"]["seq"]
        return seq

    def commands(self, command: str) -> int:
        with sqlite3.connect(f"file:{self.db}?mode=ro", uri=True) as db:
            row = db.execute(
                "SELECT COUNT(*) FROM commands WHERE command = ? AND result = 'ok'", (command,)
            ).fetchone()
        return int(row[0])


@pytest.fixture(scope="module")
def env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Env]:
    tmp = tmp_path_factory.mktemp("dashboard")
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    sims = start_sims(6, scenario_home(SCENARIO.geodetic_origin, 30.0, 15.0), spacing_m=15.0)
    server: ServerThread | None = None
    try:
        settings = Settings(
            db_path=tmp / "pg.db",
            tokens=SecretStr(f"{OPERATOR}:operator,{OBSERVER}:observer"),
            fleet_file=write_fleet_file(tmp / "fleet.toml", sims),
        )
        server = ServerThread(settings, free_port())
        server.start()
        with httpx.Client(base_url=server.url, timeout=60.0) as client, sync_playwright() as pw:
            browser = launch_chromium(pw)
            wait_for(lambda: fleet_ready(client, HEADERS, 6), 30.0, "6 connected vehicles")
            wait_for(sims.ready, 10.0, "the simulated EKFs")
            body = scenario_mission_body(
                SCENARIO, vehicles=VEHICLES, robots=6, candidates=512, auto_dispatch=True
            )
            r = client.post("/v1/missions", json=body, headers=HEADERS)
            assert r.status_code == 201, r.text
            yield Env(
                server,
                client,
                sims,
                settings.db_path,
                r.json()["id"],
                scenario_route_bodies(SCENARIO),
                browser,
            )
            browser.close()
    finally:
        if server is not None:
            server.stop()
        sims.stop()


def markers(page: Page) -> dict[str, tuple[float, float]]:
    """Each drone marker's position on the map (local metres, from its data attributes)."""
    found: dict[str, tuple[float, float]] = page.eval_on_selector_all(
        ".layer-vehicles g.vehicle",
        "els => Object.fromEntries(els.map(e => [e.dataset.vehicle,"
        " [Number(e.dataset.x), Number(e.dataset.y)]]))",
    )
    return found


def shot(page: Page, name: str) -> None:
    page.screenshot(path=str(SCREENSHOTS / f"{name}.png"))


def confirm(page: Page, button: str) -> None:
    """Click a control, then the confirmation dialog's confirm button."""
    page.click(button)
    dialog = page.locator("#confirm-dialog")
    expect(dialog).to_be_visible()
    dialog.locator("#confirm-ok").click()
    expect(dialog).to_be_hidden()


def test_live_map_shows_six_drones_moving_and_the_minimum(env: Env) -> None:
    """6 drone markers appear; posted route updates (auto-dispatch) move them; the route
    point(s) at the plan's minimum coverage are marked red and labelled; the panel shows seq,
    min coverage and the LP bound of the latest plan."""
    page, errors = env.page(OBSERVER)
    expect(page.locator("#role-badge")).to_have_text("observer")
    expect(page.locator(".layer-vehicles g.vehicle")).to_have_count(6)
    expect(page.locator("#vehicle-rows tr")).to_have_count(6)
    before = markers(page)
    assert sorted(before) == VEHICLES
    plan: dict[str, Any] = {}
    for _ in range(3):
        plan = env.post_route()
        time.sleep(0.3)
    props = plan["properties"]
    expect(page.locator("#stat-seq")).to_have_text(str(props["seq"]))

    def moved() -> list[str]:
        now = markers(page)
        far = [v for v in VEHICLES if math.dist(now[v], before[v]) > 20.0]
        return far if len(far) == 6 else []

    wait_for(moved, 30.0, "every marker to move 20 m towards its guard")
    # the minimum: red, labelled with the plan's min coverage, at a point of that coverage
    mins = page.locator(".layer-route circle.route-point.min")
    assert mins.count() >= 1
    lowest = min(
        f["properties"]["coverage"]
        for f in plan["features"]
        if f["properties"]["kind"] == "route_point"
    )
    assert abs(lowest - props["min_coverage"]) < 1e-5
    for i in range(mins.count()):
        assert abs(float(mins.nth(i).get_attribute("data-coverage") or "nan") - lowest) < 1e-5
        assert mins.nth(i).get_attribute("fill") == "#ef4444"
    others = page.locator(".layer-route circle.route-point:not(.min)")
    assert others.count() > 0
    assert all(
        float(c) > lowest + 1e-6
        for c in others.evaluate_all("els => els.map(e => e.dataset.coverage)")
    )
    expect(page.locator(".min-label")).to_have_text(f"min {props['min_coverage']:.3f}")
    expect(page.locator("#stat-min")).to_have_text(f"{props['min_coverage']:.3f}")
    expect(page.locator("#stat-bound")).to_have_text(f"{props['upper_bound']:.3f}")
    # guards with camera wedges, one per vehicle, and their planned paths
    expect(page.locator(".layer-guards g.guard")).to_have_count(6)
    expect(page.locator(".layer-wedges path.wedge")).to_have_count(6)
    expect(page.locator("#event-log li[data-kind=plan]").first).to_contain_text(
        f"seq {props['seq']}"
    )
    # candidates: hidden until toggled
    assert not page.locator(".layer-candidates").is_visible()
    page.check("#toggle-candidates")
    expect(page.locator(".layer-candidates path.candidates")).to_be_visible()
    page.uncheck("#toggle-candidates")

    # pan and zoom: the world layer's transform follows the buttons, the wheel and a drag
    def view() -> list[float]:
        text = page.get_attribute("svg#map g.world", "transform") or ""
        return [float(v) for v in re.findall(r"-?[\d.]+(?:e-?\d+)?", text)]

    k0, *_ = view()
    page.click("#zoom-in")
    assert view()[0] == pytest.approx(1.4 * k0)
    box = page.locator("svg#map").bounding_box()
    assert box is not None
    x, y = box["x"] + box["width"] / 3, box["y"] + box["height"] / 3
    tx, ty = view()[4:6]
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 80, y + 40, steps=4)
    page.mouse.up()
    assert view()[4:6] == pytest.approx([tx + 80, ty + 40], abs=1.0)
    page.mouse.wheel(0, 300)
    wait_for(lambda: view()[0] < 1.4 * k0, 5.0, "the mouse wheel to zoom out")
    page.click("#zoom-fit")
    assert view()[0] == pytest.approx(k0)
    time.sleep(1.0)
    shot(page, "dashboard_live")
    assert errors == []
    page.context.close()


def test_controls_need_an_operator_token(env: Env) -> None:
    """Hold all without a token: 401 in the log and the page asks for a token; with an
    observer token: 403; with an operator token: every vehicle holds (command log, modes),
    one vehicle returns to launch from its row, and the plan is dispatched again."""
    env.ensure_plan()
    holds = env.commands("hold")
    page, errors = env.page(None)
    token_dialog = page.locator("#token-dialog")
    expect(token_dialog).to_be_visible()  # nothing is readable without a token
    expect(page.locator("#role-badge")).to_have_text("not signed in")
    token_dialog.locator("#token-cancel").click()
    expect(token_dialog).to_be_hidden()
    confirm(page, "#btn-hold-all")
    refused = page.locator("#event-log li[data-kind=refused]").first
    expect(refused).to_contain_text("401")
    expect(refused).to_contain_text("missing bearer token")
    expect(token_dialog).to_be_visible()  # it asks for the token
    expect(page.locator("#token-reason")).to_contain_text("Operator token required")
    assert env.commands("hold") == holds

    # observer: reads, but the service refuses the command
    page.fill("#token-input", OBSERVER)
    token_dialog.locator("#token-ok").click()
    expect(page.locator("#role-badge")).to_have_text("observer")
    expect(page.locator(".layer-vehicles g.vehicle")).to_have_count(6)
    page.click("#btn-hold-all")
    expect(page.locator("#confirm-warning")).to_contain_text("observer")
    page.locator("#confirm-ok").click()
    refused = page.locator("#event-log li[data-kind=refused]").first
    expect(refused).to_contain_text("403")
    expect(refused).to_contain_text("operator required")
    shot(page, "dashboard_refused_observer")
    assert env.commands("hold") == holds

    # a cancelled confirmation sends nothing
    token_dialog.locator("#token-cancel").click()
    page.click("#signin-button")
    page.fill("#token-input", OPERATOR)
    token_dialog.locator("#token-ok").click()
    expect(page.locator("#role-badge")).to_have_text("operator")
    page.click("#btn-hold-all")
    page.locator("#confirm-cancel").click()
    time.sleep(0.5)
    assert env.commands("hold") == holds

    # operator: hold all goes to the 6 vehicles, each result in the log, modes change
    confirm(page, "#btn-hold-all")
    for vid in VEHICLES:
        expect(
            page.locator("#event-log li[data-kind=command]", has_text=f"{vid} hold ok")
        ).to_have_count(1)
    assert env.commands("hold") == holds + 6

    def held() -> bool:
        modes = page.locator("#vehicle-rows td.mode").all_inner_texts()
        return len(modes) == 6 and set(modes) <= HOLD_MODES

    wait_for(held, 10.0, "every vehicle's mode to show a hold")
    # one vehicle: RTL on d6 from its row
    confirm(page, "#vehicle-rows tr[data-vehicle=d6] button[data-command=return_to_launch]")
    expect(page.locator("#event-log li[data-kind=command]", has_text="d6 RTL ok")).to_have_count(1)
    assert env.commands("return_to_launch") >= 1
    expect(page.locator("#vehicle-rows tr[data-vehicle=d6] td.mode")).to_have_text(
        re.compile("rtl|land")
    )
    # dispatch the latest plan again from the page: a result per vehicle
    seq = env.latest_seq()
    confirm(page, "#btn-dispatch")
    expect(
        page.locator("#event-log li[data-kind=command]", has_text=f"dispatch seq {seq}:")
    ).to_contain_text("of 6 accepted")
    shot(page, "dashboard_operator_hold_all")
    assert errors == []
    page.context.close()


def test_page_recovers_after_a_service_restart(env: Env) -> None:
    """Stop uvicorn: the banner shows; start it again on the same port and database: the
    banner goes, the page re-fetches its state (missions, plan, fleet) and stays live."""
    env.ensure_plan()
    page, errors = env.page(OPERATOR)
    expect(page.locator("#link-status")).to_have_text("live")
    expect(page.locator(".layer-vehicles g.vehicle")).to_have_count(6)
    seq = env.latest_seq()
    # "seq" or "seq · rN" when the latest plan is a re-plan (earlier tests command vehicles)
    expect(page.locator("#stat-seq")).to_have_text(re.compile(rf"^{seq}( · r\d+)?$"))
    shown = page.locator("#stat-seq").inner_text()
    syncs = int(page.evaluate("document.body.dataset.syncs"))
    env.server.stop()
    expect(page.locator("#banner")).to_be_visible(timeout=10_000)
    expect(page.locator("#link-status")).to_have_text("offline")
    # scribble over what the page shows: only a re-fetch can restore it
    page.evaluate("document.getElementById('stat-seq').textContent = 'stale'")
    shot(page, "dashboard_reconnecting")
    env.server.start()
    expect(page.locator("#banner")).to_be_hidden(timeout=20_000)
    expect(page.locator("#link-status")).to_have_text("live")
    expect(page.locator("#stat-seq")).to_have_text(shown)
    assert int(page.evaluate("document.body.dataset.syncs")) > syncs
    expect(page.locator("#event-log li[data-kind=sync]").first).to_contain_text("reconnected")
    wait_for(lambda: fleet_ready(env.client, HEADERS, 6), 30.0, "the fleet after the restart")
    # and live again: a new route update reaches the page through the new event stream
    plan = env.post_route()
    expect(page.locator("#stat-seq")).to_have_text(str(plan["properties"]["seq"]))
    expect(page.locator(".layer-vehicles g.vehicle")).to_have_count(6)
    shot(page, "dashboard_recovered")
    assert errors == []
    page.context.close()


def test_newest_mission_by_default_and_a_selector(env: Env) -> None:
    """A second mission's first plan switches the page to it (the newest); the selector lists
    both, and choosing the first brings its scene and plan back (and keeps it chosen)."""
    env.ensure_plan()
    page, errors = env.page(OBSERVER)
    expect(page.locator("#mission-name")).to_contain_text(f"#{env.mission} ")
    expect(page.locator("#mission-select")).to_be_disabled()  # one mission: nothing to choose
    body = scenario_mission_body(
        SCENARIO, vehicles=VEHICLES, robots=3, candidates=256, name="second mission"
    )
    r = env.client.post("/v1/missions", json=body, headers=HEADERS)
    assert r.status_code == 201, r.text
    second = r.json()["id"]
    route = {**env.routes[0], "properties": {"seq": 1}}
    r = env.client.post(f"/v1/missions/{second}/route", json=route, headers=HEADERS)
    assert r.status_code == 200, r.text
    expect(page.locator("#mission-name")).to_have_text(f"#{second} · second mission")
    expect(page.locator("#stat-seq")).to_have_text("1")
    expect(page.locator(".layer-guards g.guard")).to_have_count(3)
    expect(page.locator("#mission-select option")).to_have_count(2)
    expect(page.locator("#mission-select")).to_have_value(str(second))
    page.select_option("#mission-select", str(env.mission))
    expect(page.locator("#mission-name")).to_contain_text(f"#{env.mission} ")
    expect(page.locator("#stat-seq")).to_have_text(str(env.latest_seq()))
    expect(page.locator(".layer-guards g.guard")).to_have_count(6)
    # a plan of the other mission does not take the chosen one away
    route = {**env.routes[1], "properties": {"seq": 2}}
    r = env.client.post(f"/v1/missions/{second}/route", json=route, headers=HEADERS)
    assert r.status_code == 200, r.text
    time.sleep(1.0)
    expect(page.locator("#mission-name")).to_contain_text(f"#{env.mission} ")
    assert errors == []
    page.context.close()


def test_a_lost_vehicle_shows_red_and_its_return_is_logged(env: Env) -> None:
    """d3's link cut: its marker and row turn lost (red) and the log says LOST and the
    re-plan; the link restored: the log says it is back and the marker is connected again."""
    env.ensure_plan()
    page, errors = env.page(OBSERVER)
    marker = page.locator(".layer-vehicles g.vehicle[data-vehicle=d3]")
    expect(marker).to_have_class(re.compile(r"\bhealth-connected\b"))
    env.sims.handle("d3").cut_link()
    try:
        expect(marker).to_have_class(re.compile(r"\bhealth-lost\b"), timeout=15_000)
        expect(marker.locator("text")).to_have_text("d3 LOST")
        expect(page.locator("#vehicle-rows tr[data-vehicle=d3] .pill")).to_have_text("lost")
        expect(page.locator("#event-log li[data-kind=health]", has_text="d3 LOST")).to_have_count(1)
        expect(
            page.locator("#event-log li[data-kind=replan]", has_text="vehicle_lost:d3").first
        ).to_be_visible(timeout=15_000)
        shot(page, "dashboard_vehicle_lost")
    finally:
        env.sims.handle("d3").restore_link()
    expect(marker).to_have_class(re.compile(r"\bhealth-connected\b"), timeout=15_000)
    expect(page.locator("#event-log li[data-kind=health]", has_text="d3 back")).to_have_count(1)
    assert errors == []
    page.context.close()


def test_a_vehicle_taken_over_shows_why_and_is_left_alone(env: Env) -> None:
    """A pilot moves d2's sticks (PX4: Position): the log says it was taken over and why,
    its row's mode shows it in the alarm colour with the reason as its tooltip, the fleet
    summary counts it; the service leaves the mode alone; ``resume`` hands it back."""
    env.ensure_plan()

    def flying_for_the_service() -> bool:
        d2 = env.client.get("/v1/fleet/d2", headers=HEADERS).json()
        return bool(d2["in_air"] and d2["control"] == "service")

    wait_for(flying_for_the_service, 30.0, "d2 flying under the service")
    page, errors = env.page(OBSERVER)
    expect(page.locator("#vehicle-rows tr[data-vehicle=d2]")).to_have_count(1)
    env.sims.handle("d2").rc_override()
    try:
        entry = page.locator("#event-log li[data-kind=takeover]", has_text="d2 taken over")
        expect(entry).to_contain_text("Pilot took over using sticks", timeout=15_000)
        mode = page.locator("#vehicle-rows tr[data-vehicle=d2] td.mode")
        expect(mode).to_have_class(re.compile(r"\btaken-over\b"))
        expect(mode).to_have_text("posctl")
        expect(mode).to_have_attribute("title", re.compile("Pilot took over"))
        expect(page.locator("#fleet-summary")).to_contain_text("1 taken over")
        shot(page, "dashboard_vehicle_taken_over")
        time.sleep(1.0)
        assert env.sims.handle("d2").vehicle.mode_name == "posctl"  # not switched back
    finally:
        r = env.client.post("/v1/fleet/d2/commands", json={"command": "resume"}, headers=HEADERS)
        assert r.status_code == 200, r.text
    expect(page.locator("#vehicle-rows tr[data-vehicle=d2] td.mode")).not_to_have_class(
        re.compile(r"\btaken-over\b"), timeout=15_000
    )
    assert errors == []
    page.context.close()
