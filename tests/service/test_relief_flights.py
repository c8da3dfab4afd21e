"""Reliefs flown by the running service on simulated PX4s (MAVSDK over UDP loopback): a guard
whose battery drops far faster than planned is relieved before its reserve, the handover keeps
the separation on the vehicles' true positions, the tired vehicle lands at home above its
reserve and, with a fresh battery, is a spare again; a spare that cannot take off passes its
order to the next one."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
from pydantic import SecretStr

from fleet.altitude import distance_m
from fleet.sim import Faults
from planner.scenarios import report_city
from service.events import Event, EventKind, Subscription
from service.fleet_link import FleetLink, FleetOptions
from service.scenario_geojson import scenario_mission_body, scenario_route_bodies
from service.settings import Settings
from tests.service.fleet_support import (
    FAST,
    Sampler,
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
OP = {"Authorization": f"Bearer {OPERATOR}"}
#: MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_REPOSITION (PX4's goto), and MAV_RESULT_DENIED /
#: TEMPORARILY_REJECTED
ARM, REPOSITION, DENIED, TEMPORARILY_REJECTED = 400, 192, 2, 1
SEPARATION_M = 10.0


def _settings(tmp_path: Path, sims: Sims) -> Settings:
    return Settings(
        db_path=tmp_path / "r.db",
        tokens=SecretStr(f"{OPERATOR}:operator"),
        fleet_file=write_fleet_file(tmp_path / "fleet.toml", sims),
        relief_period_s=0.5,
        relief_overlap_s=2.0,
        relief_margin_s=5.0,
    )


@asynccontextmanager
async def _px4_fleet(
    tmp_path: Path, count: int, options: FleetOptions = FAST
) -> AsyncIterator[tuple[FleetLink, httpx.AsyncClient, Sims]]:
    """``count`` simulated PX4s 15 m apart near the report city's start, and the running app
    on them once every vehicle is ready."""
    home = scenario_home(report_city().geodetic_origin, 30.0, 15.0)
    sims = start_sims(count, home, autopilot="px4", spacing_m=15.0)
    try:
        async with running_app(_settings(tmp_path, sims), options) as (app, client):
            fl = link(app)
            await wait_fleet_ready(fl, sims)
            yield fl, client, sims
    finally:
        sims.stop()


async def _commands(client: httpx.AsyncClient, mission: int, vehicle: str) -> list[str]:
    """The mission's command log for ``vehicle``, oldest first: the commands' names."""
    log = await client.get(
        f"/v1/missions/{mission}/commands", params={"vehicle": vehicle, "limit": 1000}, headers=OP
    )
    return [c["command"] for c in log.json()["data"]]


def _over_home(fl: FleetLink, vehicle: str) -> bool:
    t = fl.fleet.telemetry(vehicle)[vehicle]
    assert t.position is not None and t.home is not None
    return distance_m(t.position.lat, t.position.lon, t.home.lat, t.home.lon) < 5.0


def _guards(plan: dict[str, Any]) -> dict[str, list[float]]:
    return {
        f["properties"]["vehicle"]: f["geometry"]["coordinates"]
        for f in plan["features"]
        if f["properties"]["kind"] == "guard"
    }


async def _mission(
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
    guards = _guards(plan)
    assert len(guards) == 2
    assert await wait_until(lambda: at_guards(fl, guards), 60.0)
    return mission, guards


async def _reliefs(client: httpx.AsyncClient, mission: int) -> dict[str, Any]:
    got = await client.get(f"/v1/missions/{mission}/reliefs", headers=OP)
    assert got.status_code == 200, got.text
    return dict(got.json()["relief"] or {})


async def _next_event(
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


def _at(text: str) -> float:
    return datetime.fromisoformat(text).timestamp()


async def test_a_guard_draining_fast_is_relieved_before_its_reserve_and_lands_above_it(
    tmp_path: Path,
) -> None:
    """The schedule first plans the guard's relief some twenty minutes out; its battery then
    drops to 24 % (a 20 % reserve): a spare takes off at once, waits beside the guard, the
    tired vehicle leaves above its reserve only once the relief is there, the plan's next
    revision (trigger ``relief``) gives the guard to the relief, which flies onto it; the
    tired one lands at home above its reserve. No two airborne vehicles ever come closer
    than the separation (true positions, 20 Hz). With a fresh battery it is a spare again."""
    async with _px4_fleet(tmp_path, 4) as (fl, client, sims):
        mission, guards = await _mission(client, fl)
        victim = sorted(guards)[0]
        before = await _wait_order(client, mission, victim)
        assert _at(before["launch_at"]) - _at(before["at"]) > 600.0  # planned far ahead
        sampler = Sampler(sims).start()
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT}) as events:
            sims.handle(victim).set_battery(24.0)
            # launched as late as it may (about half a minute on), not at once
            launched = await _next_event(events, "launched", timeout_s=60.0)
            relief = launched.vehicle
            assert relief not in guards and launched.data["relieves"] == victim
            waiting = await _next_event(events, "waiting", relief)
            home_event = await _next_event(events, "home", victim)
            assert home_event.at >= waiting.at  # the relief was there first
            assert home_event.data["battery_percent"] >= RESERVE
            handed = await _next_event(events, "handed_over", relief)
            landed = await _next_event(events, "landed", victim, timeout_s=90.0)
            assert landed.data["battery_percent"] >= RESERVE
        # down: its hover point over home no longer blocks the flights of the others
        assert await wait_until(lambda: fl.dispatcher.airspace.reservation(victim) is None, 5.0)
        plan = (await client.get(f"/v1/missions/{mission}/plans/latest", headers=OP)).json()
        assert plan["properties"]["trigger"] == "relief"
        assert plan["properties"]["revision"] == handed.data["revision"]
        new_guards = _guards(plan)
        assert set(new_guards) == (set(guards) - {victim}) | {relief}
        assert new_guards[relief] == guards[victim]
        assert await wait_until(lambda: at_guards(fl, new_guards), 30.0)
        await sampler.stop()
        ground = report_city().geodetic_origin[2]
        closest, a, b, _ = sampler.closest_pair(min_height_m=2.0, ground_amsl_m=ground)
        assert closest >= SEPARATION_M - 1.0, (closest, a, b)
        assert not sims.handle(victim).battery_failsafes
        # landed and resting: out of the plans until its battery reads fresh again
        state = await _vehicle_state(client, mission, victim)
        assert state == "swapping"
        assert await wait_until(lambda: not fl.fleet.telemetry(victim)[victim].armed, 70.0)
        assert sims.handle(victim).swap_battery(power_cycle_s=0.0)
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT}) as events:
            await _next_event(events, "ready", victim, timeout_s=20.0)
        assert await _until_state(client, mission, victim, "ready")
        commands = await _commands(client, mission, victim)
        assert "land" in commands and commands.index("land") > commands.index("goto")


async def test_a_spare_that_cannot_take_off_passes_its_order_to_the_next(tmp_path: Path) -> None:
    """The spare the schedule chose for the low guard refuses to arm: it is ``failed`` (out of
    the schedule, said in an event), the other spare flies the relief instead; ``ready`` from
    an operator makes the failed one a spare again."""
    async with _px4_fleet(tmp_path, 4) as (fl, client, sims):
        mission, guards = await _mission(client, fl)
        victim = sorted(guards)[0]
        chosen = (await _wait_order(client, mission, victim))["vehicle"]
        faults: Faults = sims.handle(chosen).faults
        faults.refuse[ARM] = DENIED
        # the plans, dispatches and refusals only to say what happened if it goes wrong
        kinds = {
            EventKind.RELIEF_FLIGHT,
            EventKind.PLAN,
            EventKind.REPLAN,
            EventKind.DISPATCH_VEHICLE,
            EventKind.COMMAND_REFUSED,
        }
        with fl.bus.subscription(kinds=kinds) as events:
            sims.handle(victim).set_battery(24.0)
            # launched as late as it may (about half a minute on), then 3 arming tries
            failed = await _next_event(events, "failed", chosen, timeout_s=60.0)
            assert failed.data["relieves"] == victim
            launched = await _next_event(events, "launched", timeout_s=20.0)
            assert launched.vehicle not in (chosen, *guards)
            assert launched.data["relieves"] == victim
            await _next_event(events, "handed_over", launched.vehicle, timeout_s=120.0)
        assert await _until_state(client, mission, chosen, "unavailable")
        del faults.refuse[ARM]
        ready = await client.post(
            f"/v1/fleet/{chosen}/commands", json={"command": "ready"}, headers=OP
        )
        assert ready.status_code == 200 and ready.json()["ok"] is True, ready.text
        assert await _until_state(client, mission, chosen, "ready")
        again = await client.post(
            f"/v1/fleet/{chosen}/commands", json={"command": "ready"}, headers=OP
        )
        assert again.json()["ok"] is False and "nothing to mark ready" in again.json()["error"]


async def test_a_guard_whose_reserve_comes_while_its_relief_flies_out_is_taken_over_by_it(
    tmp_path: Path,
) -> None:
    """The spare is on its way when the guard's battery drops to its leave-by: the guard goes
    home at its reserve, and the relief still flying out takes the guard over when it is
    there -- no plan with fewer guards in between (that one would cancel the relief, and only
    a later re-plan would fly it back: a loaded test run saw the guard unheld for minutes)."""
    async with _px4_fleet(tmp_path, 3) as (fl, client, sims):
        mission, guards = await _mission(client, fl, ["d1", "d2", "d3"])
        victim = sorted(guards)[0]
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT}) as events:
            sims.handle(victim).set_battery(24.0)
            launched = await _next_event(events, "launched", timeout_s=60.0)
            relief = launched.vehicle
            # still on the ground or climbing: the guard's leave-by comes now
            sims.handle(victim).set_battery(21.0)
            home = await _next_event(events, "home", victim, timeout_s=20.0)
            assert home.data["note"] == "reserve: relief on its way"
            assert home.data["battery_percent"] >= RESERVE
            handed = await _next_event(events, "handed_over", relief, timeout_s=60.0)
        plans = await client.get(f"/v1/missions/{mission}/plans", headers=OP)
        assert plans.status_code == 200, plans.text
        revisions = [p["properties"] for p in plans.json()["data"]]
        assert all(p["robots"] == 2 for p in revisions), [p["robots"] for p in revisions]
        assert revisions[-1]["revision"] == handed.data["revision"]
        new_guards = _guards(plans.json()["data"][-1])
        assert set(new_guards) == (set(guards) - {victim}) | {relief}
        assert await wait_until(lambda: at_guards(fl, new_guards), 30.0)


async def test_a_relief_that_fails_after_the_guard_left_for_its_reserve_re_plans_the_mission(
    tmp_path: Path,
) -> None:
    """As above, but the relief's goto is refused once the guard has left: the guard is
    empty, so the mission re-plans at once with the vehicles left (one guard), instead of
    planning the tired vehicle's guard as held until the next route update."""
    async with _px4_fleet(tmp_path, 3) as (fl, client, sims):
        mission, guards = await _mission(client, fl, ["d1", "d2", "d3"])
        victim = sorted(guards)[0]
        kinds = {EventKind.RELIEF_FLIGHT, EventKind.PLAN}
        with fl.bus.subscription(kinds=kinds) as events:
            sims.handle(victim).set_battery(24.0)
            launched = await _next_event(events, "launched", timeout_s=60.0)
            relief = launched.vehicle
            sims.handle(relief).faults.refuse[REPOSITION] = DENIED
            sims.handle(victim).set_battery(21.0)
            home = await _next_event(events, "home", victim, timeout_s=20.0)
            assert home.data["note"] == "reserve: relief on its way"
            failed = await _next_event(events, "failed", relief, timeout_s=60.0)
            assert failed.data["relieves"] == victim
            fewer = await _next_plan(events, lambda p: p["trigger"] == "relief", timeout_s=20.0)
            assert fewer["robots"] == 1
        plan = (await client.get(f"/v1/missions/{mission}/plans/latest", headers=OP)).json()
        assert set(_guards(plan)) == set(guards) - {victim}


async def _wait_order(client: httpx.AsyncClient, mission: int, victim: str) -> dict[str, Any]:
    """The schedule's first order relieving ``victim`` (with the schedule's ``at``)."""
    end = asyncio.get_running_loop().time() + 20.0
    while asyncio.get_running_loop().time() < end:
        r = await _reliefs(client, mission)
        for o in r.get("orders") or []:
            if o["relieves"] == victim:
                return {**o, "at": r["at"]}
        await asyncio.sleep(0.25)
    raise AssertionError(f"no order relieves {victim}")


async def _vehicle_state(client: httpx.AsyncClient, mission: int, vehicle: str) -> str | None:
    r = await _reliefs(client, mission)
    return next((v["state"] for v in r.get("vehicles") or [] if v["vehicle"] == vehicle), None)


async def _until_state(
    client: httpx.AsyncClient, mission: int, vehicle: str, state: str, timeout_s: float = 10.0
) -> bool:
    end = asyncio.get_running_loop().time() + timeout_s
    while asyncio.get_running_loop().time() < end:
        if await _vehicle_state(client, mission, vehicle) == state:
            return True
        await asyncio.sleep(0.25)
    return False


async def test_with_no_spare_left_the_guard_goes_home_at_its_reserve_and_the_plan_has_fewer(
    tmp_path: Path,
) -> None:
    """Three vehicles, two guards; the only spare cannot arm. The low guard does not trade its
    reserve for coverage: at its leave-by it flies home, and the mission re-plans with one
    guard (trigger ``relief``, ``robots`` 1; the schedule says it is short). Once it has
    landed and has a fresh battery, the mission re-plans with two guards again."""
    async with _px4_fleet(tmp_path, 3) as (fl, client, sims):
        mission, guards = await _mission(client, fl, ["d1", "d2", "d3"])
        spare = next(v for v in ("d1", "d2", "d3") if v not in guards)
        victim = sorted(guards)[0]
        sims.handle(spare).faults.refuse[ARM] = DENIED
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT, EventKind.PLAN}) as events:
            sims.handle(victim).set_battery(24.0)
            await _next_event(events, "failed", spare, timeout_s=60.0)
            gone = await _next_event(events, "home", victim, timeout_s=60.0)
            assert gone.data["note"] == "reserve: no relief"
            assert gone.data["battery_percent"] >= RESERVE
            fewer = await _next_plan(events, lambda p: p["trigger"] == "relief")
            assert fewer["robots"] == 1
            landed = await _next_event(events, "landed", victim, timeout_s=90.0)
            assert landed.data["battery_percent"] >= RESERVE
        r = await _reliefs(client, mission)
        assert r["guards"] == 1 and r["robots"] == 2
        assert await wait_until(lambda: not fl.fleet.telemetry(victim)[victim].armed, 70.0)
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT, EventKind.PLAN}) as events:
            assert sims.handle(victim).swap_battery(power_cycle_s=0.0)
            await _next_event(events, "ready", victim, timeout_s=20.0)
            back = await _next_plan(events, lambda p: p["robots"] == 2, timeout_s=30.0)
            assert back["trigger"] == "relief"


async def _next_plan(events: Subscription, match: Any, timeout_s: float = 30.0) -> dict[str, Any]:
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


async def test_a_vehicle_not_ready_to_arm_is_armed_on_a_later_try(tmp_path: Path) -> None:
    """Every vehicle refuses its first arming (ArduCopter does until its EKF and pre-arm checks
    settle, seen on SITL right after boot and after a landing): the pilot tries again a few
    seconds on instead of leaving the guard empty until the next route update, and the
    vehicles reach their guards; the command log shows the refusal, then the arming."""
    async with _px4_fleet(tmp_path, 2) as (fl, client, sims):
        for vid in ("d1", "d2"):
            sims.handle(vid).faults.refuse[ARM] = TEMPORARILY_REJECTED

        async def settle() -> None:
            await asyncio.sleep(1.5)
            for vid in ("d1", "d2"):
                del sims.handle(vid).faults.refuse[ARM]

        settling = asyncio.get_running_loop().create_task(settle())
        mission, guards = await _mission(client, fl, ["d1", "d2"])
        await settling
        assert set(guards) == {"d1", "d2"}
        log = await client.get(
            f"/v1/missions/{mission}/commands", params={"limit": 1000}, headers=OP
        )
        arms = [(c["vehicle"], c["result"]) for c in log.json()["data"] if c["command"] == "arm"]
        for vid in ("d1", "d2"):
            mine = [result for v, result in arms if v == vid]
            assert mine[0] == "refused" and "ok" in mine, arms


async def test_a_flight_home_that_falls_behind_is_handed_to_the_autopilots_return(
    tmp_path: Path,
) -> None:
    """Two vehicles, two guards, no spare: the low guard flies home at its leave-by, then
    crawls (a headwind: 0.3 m/s where its autopilot says 5) -- still making progress, so its
    pilot never fails it. Past twice its flight time plus an airspace wait and the margin the
    service hands it to the autopilot's return ("overdue", the pilot's state and the distance
    in the event), and it lands at its home. (Seen in the 3-hour benchmark: a flight home
    that never ended, and a vehicle hovering until its battery was empty.)"""
    options = replace(FAST, dispatch=replace(FAST.dispatch, airspace_wait_s=3.0))
    async with _px4_fleet(tmp_path, 2, options) as (fl, client, sims):
        mission, _ = await _mission(client, fl, ["d1", "d2"])
        victim = "d1"
        config = sims.handle(victim).config
        cruise = config.max_speed_m_s
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT}) as events:
            sims.handle(victim).set_battery(24.0)
            gone = await _next_event(events, "home", victim, timeout_s=60.0)
            assert gone.data["note"] == "reserve: no relief"
            config.max_speed_m_s = 0.3
            back = await _next_event(events, "returning", victim, timeout_s=120.0)
            assert "overdue" in back.data["note"] and "from home" in back.data["note"]
            assert fl.fleet.telemetry(victim)[victim].in_air
            config.max_speed_m_s = cruise
            await _next_event(events, "landed", victim, timeout_s=120.0)
        assert _over_home(fl, victim)
        sent = await _commands(client, mission, victim)
        assert "return_to_launch" in sent


async def test_a_plan_made_before_a_sortie_began_does_not_fly_its_vehicle(tmp_path: Path) -> None:
    """A plan that still gives a guard to a vehicle in a relief sortie (made while the
    vehicle was still free: a route update racing the relief) does not send it there: its
    dispatch result says ``ReliefSortie`` and the vehicle gets no order; the other vehicle
    flies to its guard. (Seen in the 3-hour benchmark: a tired guard flown back to its
    guard, 211 m from home, on its last battery.)"""
    async with _px4_fleet(tmp_path, 2) as (fl, client, _):
        fl.dispatcher.busy = lambda: {"d2"}  # the plans still see it free
        scenario = report_city()
        body = scenario_mission_body(
            scenario, vehicles=["d1", "d2"], robots=2, candidates=256, auto_dispatch=True
        )
        made = await client.post("/v1/missions", json=body, headers=OP)
        mission = int(made.json()["id"])
        route = scenario_route_bodies(scenario, steps=[0])[0]
        with fl.bus.subscription(kinds={EventKind.DISPATCH}) as events:
            plan = await client.post(f"/v1/missions/{mission}/route", json=route, headers=OP)
            assert plan.status_code == 200, plan.text
            assert set(_guards(plan.json())) == {"d1", "d2"}
            answer = await asyncio.wait_for(events.get(), 30.0)
        results = {r["vehicle"]: r for r in answer.data["results"]}
        assert results["d2"]["ok"] is False and results["d2"]["error_type"] == "ReliefSortie"
        guards = _guards(plan.json())
        assert await wait_until(lambda: at_guards(fl, {"d1": guards["d1"]}), 60.0)
        assert fl.dispatcher.state("d2") == "idle"
        assert not fl.fleet.telemetry("d2")["d2"].armed


async def test_a_flight_home_that_fails_is_ordered_once_more_before_a_return(
    tmp_path: Path,
) -> None:
    """The low guard's first flight home fails (its autopilot refuses the goto): the service
    orders it home once more from where it is instead of handing it at once to the
    autopilot's return (which climbs to the vehicle's own return altitude: minutes of
    battery); the second flight takes it home and it lands there, no return sent."""
    async with _px4_fleet(tmp_path, 2) as (fl, client, sims):
        mission, _ = await _mission(client, fl, ["d1", "d2"])
        victim = "d1"
        faults = sims.handle(victim).faults
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT}) as events:
            faults.refuse[REPOSITION] = DENIED
            sims.handle(victim).set_battery(24.0)
            first = await _next_event(events, "home", victim, timeout_s=60.0)
            assert first.data["note"] == "reserve: no relief"
            # the first goto refused, the fault goes before the next round sends another
            assert await wait_until(lambda: fl.dispatcher.state(victim) == "failed", 30.0, 0.01)
            del faults.refuse[REPOSITION]
            again = await _next_event(events, "home", victim, timeout_s=60.0)
            assert again.data["note"].startswith("again: flight home failed")
            assert "refused" in again.data["note"]  # the pilot's reason
            await _next_event(events, "landed", victim, timeout_s=120.0)
        assert _over_home(fl, victim)
        sent = await _commands(client, mission, victim)
        assert "land" in sent and "return_to_launch" not in sent


async def test_a_guard_whose_vehicle_cannot_take_off_goes_to_another(tmp_path: Path) -> None:
    """Three vehicles, two guards; the vehicle given the first guard refuses every arming:
    after its pilot's tries it is set aside (``failed``, the refusal in the note) and a re-plan
    gives its guard to the spare, which flies there. (On ArduCopter SITL the guards stayed on
    the ground for 10 minutes after refused armings: nothing tried again before the next route
    update.)"""
    async with _px4_fleet(tmp_path, 3) as (fl, client, sims):
        scenario = report_city()
        body = scenario_mission_body(scenario, vehicles=["d1", "d2", "d3"], robots=2,
                                     candidates=256, auto_dispatch=True)  # fmt: skip
        mission = int((await client.post("/v1/missions", json=body, headers=OP)).json()["id"])
        route = scenario_route_bodies(scenario, steps=[0])[0]
        # every vehicle refuses until the plan says who has the first guard; then only it
        for vid in ("d1", "d2", "d3"):
            sims.handle(vid).faults.refuse[ARM] = DENIED
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT, EventKind.PLAN}) as events:
            plan = await client.post(f"/v1/missions/{mission}/route", json=route, headers=OP)
            first = _guards(plan.json())
            stuck = sorted(first)[0]
            for vid in ("d1", "d2", "d3"):
                if vid != stuck:
                    del sims.handle(vid).faults.refuse[ARM]
            failed = await _next_event(events, "failed", stuck, timeout_s=60.0)
            assert "arm" in failed.data["note"]
            again = await _next_plan(events, lambda p: p["trigger"] == "relief", 30.0)
        latest = await client.get(f"/v1/missions/{mission}/plans/latest", headers=OP)
        guards = _guards(latest.json())
        assert again["robots"] == 2 and stuck not in guards and len(guards) == 2
        assert await wait_until(lambda: at_guards(fl, guards), 60.0)


async def test_a_guard_whose_order_failed_in_the_air_is_dispatched_again(tmp_path: Path) -> None:
    """Two guards on station; the route moves on and one vehicle's autopilot refuses its goto:
    its order fails and it holds where it is. Once the refusal is over, the mission re-plans
    (trigger ``relief``, the same guards) and its dispatch flies it to its guard -- without
    waiting for the next route update."""
    async with _px4_fleet(tmp_path, 2) as (fl, client, sims):
        mission, _ = await _mission(client, fl, ["d1", "d2"])
        faults = sims.handle("d1").faults
        faults.refuse[REPOSITION] = DENIED
        route = scenario_route_bodies(report_city(), steps=[20])[0]
        route["properties"]["seq"] = 2
        with fl.bus.subscription(kinds={EventKind.PLAN}) as events:
            moved = await client.post(f"/v1/missions/{mission}/route", json=route, headers=OP)
            assert moved.status_code == 200, moved.text
            assert await wait_until(lambda: fl.dispatcher.state("d1") == "failed", 30.0)
            assert fl.fleet.telemetry("d1")["d1"].in_air
            del faults.refuse[REPOSITION]
            again = await _next_plan(events, lambda p: p["trigger"] == "relief", 30.0)
        assert again["seq"] == moved.json()["properties"]["seq"]
        latest = await client.get(f"/v1/missions/{mission}/plans/latest", headers=OP)
        assert await wait_until(lambda: at_guards(fl, _guards(latest.json())), 60.0)
