"""Flights home and re-dispatches by the running service on simulated PX4s (MAVSDK over UDP
loopback): a flight home that falls behind goes to the autopilot's return, a failed one is
ordered once more first; a plan made before a sortie began does not fly its vehicle; a guard
whose vehicle cannot take off goes to another, one whose order failed in the air is
dispatched again."""

from __future__ import annotations

import asyncio
from dataclasses import replace
from pathlib import Path

from planner.scenarios import report_city
from service.events import EventKind
from service.scenario_geojson import scenario_mission_body, scenario_route_bodies
from tests.service.fleet_support import (
    FAST,
    at_guards,
    wait_until,
)
from tests.service.relief_support import (
    ARM,
    DENIED,
    LEAVE_NOW,
    OP,
    REPOSITION,
    commands_of,
    next_event,
    next_plan,
    over_home,
    plan_guards,
    px4_fleet,
    two_guard_mission,
)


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
    async with px4_fleet(tmp_path, 2, options) as (fl, client, sims):
        mission, _ = await two_guard_mission(client, fl, ["d1", "d2"])
        victim = "d1"
        config = sims.handle(victim).config
        cruise = config.max_speed_m_s
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT}) as events:
            sims.handle(victim).set_battery(LEAVE_NOW)
            gone = await next_event(events, "home", victim, timeout_s=60.0)
            assert gone.data["note"] == "reserve: no relief"
            config.max_speed_m_s = 0.3
            back = await next_event(events, "returning", victim, timeout_s=120.0)
            assert "overdue" in back.data["note"] and "from home" in back.data["note"]
            assert fl.fleet.telemetry(victim)[victim].in_air
            config.max_speed_m_s = cruise
            await next_event(events, "landed", victim, timeout_s=120.0)
        assert over_home(fl, victim)
        sent = await commands_of(client, mission, victim)
        assert "return_to_launch" in sent


async def test_a_plan_made_before_a_sortie_began_does_not_fly_its_vehicle(tmp_path: Path) -> None:
    """A plan that still gives a guard to a vehicle in a relief sortie (made while the
    vehicle was still free: a route update racing the relief) does not send it there: its
    dispatch result says ``ReliefSortie`` and the vehicle gets no order; the other vehicle
    flies to its guard. (Seen in the 3-hour benchmark: a tired guard flown back to its
    guard, 211 m from home, on its last battery.)"""
    async with px4_fleet(tmp_path, 2) as (fl, client, _):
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
            assert set(plan_guards(plan.json())) == {"d1", "d2"}
            answer = await asyncio.wait_for(events.get(), 30.0)
        results = {r["vehicle"]: r for r in answer.data["results"]}
        assert results["d2"]["ok"] is False and results["d2"]["error_type"] == "ReliefSortie"
        guards = plan_guards(plan.json())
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
    async with px4_fleet(tmp_path, 2) as (fl, client, sims):
        mission, _ = await two_guard_mission(client, fl, ["d1", "d2"])
        victim = "d1"
        faults = sims.handle(victim).faults
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT}) as events:
            faults.refuse[REPOSITION] = DENIED
            sims.handle(victim).set_battery(LEAVE_NOW)
            first = await next_event(events, "home", victim, timeout_s=60.0)
            assert first.data["note"] == "reserve: no relief"
            # the first goto refused, the fault goes before the next round sends another
            assert await wait_until(lambda: fl.dispatcher.state(victim) == "failed", 30.0, 0.01)
            del faults.refuse[REPOSITION]
            again = await next_event(events, "home", victim, timeout_s=60.0)
            assert again.data["note"].startswith("again: flight home failed")
            assert "refused" in again.data["note"]  # the pilot's reason
            await next_event(events, "landed", victim, timeout_s=120.0)
        assert over_home(fl, victim)
        sent = await commands_of(client, mission, victim)
        assert "land" in sent and "return_to_launch" not in sent


async def test_a_guard_whose_vehicle_cannot_take_off_goes_to_another(tmp_path: Path) -> None:
    """Three vehicles, two guards; the vehicle given the first guard refuses every arming:
    after its pilot's tries it is set aside (``failed``, the refusal in the note) and a re-plan
    gives its guard to the spare, which flies there. (On ArduCopter SITL the guards stayed on
    the ground for 10 minutes after refused armings: nothing tried again before the next route
    update.)"""
    async with px4_fleet(tmp_path, 3) as (fl, client, sims):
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
            first = plan_guards(plan.json())
            stuck = sorted(first)[0]
            for vid in ("d1", "d2", "d3"):
                if vid != stuck:
                    del sims.handle(vid).faults.refuse[ARM]
            failed = await next_event(events, "failed", stuck, timeout_s=60.0)
            assert "arm" in failed.data["note"]
            again = await next_plan(events, lambda p: p["trigger"] == "relief", 30.0)
        latest = await client.get(f"/v1/missions/{mission}/plans/latest", headers=OP)
        guards = plan_guards(latest.json())
        assert again["robots"] == 2 and stuck not in guards and len(guards) == 2
        assert await wait_until(lambda: at_guards(fl, guards), 60.0)


async def test_a_guard_whose_order_failed_in_the_air_is_dispatched_again(tmp_path: Path) -> None:
    """Two guards on station; the route moves on and one vehicle's autopilot refuses its goto:
    its order fails and it holds where it is. Once the refusal is over, the mission re-plans
    (trigger ``relief``, the same guards) and its dispatch flies it to its guard -- without
    waiting for the next route update."""
    async with px4_fleet(tmp_path, 2) as (fl, client, sims):
        mission, _ = await two_guard_mission(client, fl, ["d1", "d2"])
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
            again = await next_plan(events, lambda p: p["trigger"] == "relief", 30.0)
        assert again["seq"] == moved.json()["properties"]["seq"]
        latest = await client.get(f"/v1/missions/{mission}/plans/latest", headers=OP)
        assert await wait_until(lambda: at_guards(fl, plan_guards(latest.json())), 60.0)
