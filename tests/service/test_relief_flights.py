"""Reliefs flown by the running service on simulated PX4s (MAVSDK over UDP loopback): a guard
whose battery drops far faster than planned is relieved before its reserve, the handover keeps
the separation on the vehicles' true positions, the tired vehicle lands at home above its
reserve and, with a fresh battery, is a spare again; a spare that cannot take off passes its
order to the next one; a relief still flying out when the guard's reserve comes takes the guard
over (and one that fails then re-plans the mission); with no spare left the plan has fewer
guards; a vehicle not ready to arm is armed on a later try. Flights home:
``test_relief_flights_home``."""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace
from datetime import datetime
from pathlib import Path

from fleet.sim import Faults
from planner.scenarios import report_city
from service.events import EventKind
from service.relief_flights import ATTR as FLIGHTS_ATTR
from service.relief_flights import ReliefFlights
from service.relief_monitor import MONITOR_ATTR as RELIEF_ATTR
from service.relief_monitor import ReliefMonitor
from tests.service.fleet_support import (
    Sampler,
    at_guards,
    link,
    wait_until,
)
from tests.service.relief_support import (
    ARM,
    DENIED,
    LEAVE_NOW,
    LOW,
    OP,
    REPOSITION,
    RESERVE,
    SEPARATION_M,
    TEMPORARILY_REJECTED,
    commands_of,
    next_event,
    next_plan,
    parse_at,
    plan_guards,
    px4_app,
    px4_fleet,
    relief_waiting,
    reliefs_of,
    two_guard_mission,
    until_state,
    vehicle_state,
    wait_order,
)


async def test_a_guard_draining_fast_is_relieved_before_its_reserve_and_lands_above_it(
    tmp_path: Path,
) -> None:
    """The schedule first plans the guard's relief some twenty minutes out; its battery then
    drops to 24 % (a 20 % reserve): a spare takes off at once, waits beside the guard, the
    tired vehicle leaves above its reserve only once the relief is there, the plan's next
    revision (trigger ``relief``) gives the guard to the relief, which flies onto it; the
    tired one lands at home above its reserve. No two airborne vehicles ever come closer
    than the separation (true positions, 20 Hz). With a fresh battery it is a spare again."""
    async with px4_fleet(tmp_path, 4) as (fl, client, sims):
        mission, guards = await two_guard_mission(client, fl)
        victim = sorted(guards)[0]
        before = await wait_order(client, mission, victim)
        assert parse_at(before["launch_at"]) - parse_at(before["at"]) > 600.0  # planned far ahead
        sampler = Sampler(sims).start()
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT}) as events:
            sims.handle(victim).set_battery(24.0)
            # launched as late as it may (about half a minute on), not at once
            launched = await next_event(events, "launched", timeout_s=60.0)
            relief = launched.vehicle
            assert relief not in guards and launched.data["relieves"] == victim
            waiting = await next_event(events, "waiting", relief)
            home_event = await next_event(events, "home", victim)
            assert home_event.at >= waiting.at  # the relief was there first
            assert home_event.data["battery_percent"] >= RESERVE
            handed = await next_event(events, "handed_over", relief)
            landed = await next_event(events, "landed", victim, timeout_s=90.0)
            assert landed.data["battery_percent"] >= RESERVE
        # down: its hover point over home no longer blocks the flights of the others
        assert await wait_until(lambda: fl.dispatcher.airspace.reservation(victim) is None, 5.0)
        plan = (await client.get(f"/v1/missions/{mission}/plans/latest", headers=OP)).json()
        assert plan["properties"]["trigger"] == "relief"
        assert plan["properties"]["revision"] == handed.data["revision"]
        new_guards = plan_guards(plan)
        assert set(new_guards) == (set(guards) - {victim}) | {relief}
        assert new_guards[relief] == guards[victim]
        assert await wait_until(lambda: at_guards(fl, new_guards), 30.0)
        await sampler.stop()
        ground = report_city().geodetic_origin[2]
        closest, a, b, _ = sampler.closest_pair(min_height_m=2.0, ground_amsl_m=ground)
        assert closest >= SEPARATION_M - 1.0, (closest, a, b)
        assert not sims.handle(victim).battery_failsafes
        # landed and resting: out of the plans until its battery reads fresh again
        state = await vehicle_state(client, mission, victim)
        assert state == "swapping"
        assert await wait_until(lambda: not fl.fleet.telemetry(victim)[victim].armed, 70.0)
        assert sims.handle(victim).swap_battery(power_cycle_s=0.0)
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT}) as events:
            await next_event(events, "ready", victim, timeout_s=20.0)
        assert await until_state(client, mission, victim, "ready")
        commands = await commands_of(client, mission, victim)
        assert "land" in commands and commands.index("land") > commands.index("goto")
        # the relief had the mission's return altitude and fence on board before it was
        # handed the guard, not only once a plan gave it one
        log = await client.get(
            f"/v1/missions/{mission}/commands", params={"vehicle": relief}, headers=OP
        )
        limits = [
            datetime.fromisoformat(c["sent_at"])
            for c in log.json()["data"]
            if c["command"] in ("set_return_altitude", "set_fence") and c["result"] == "ok"
        ]
        assert limits and min(limits) < handed.at, (limits, handed.at)


async def test_a_spare_that_cannot_take_off_passes_its_order_to_the_next(tmp_path: Path) -> None:
    """The spare the schedule chose for the low guard refuses to arm: it is ``failed`` (out of
    the schedule, said in an event), the other spare flies the relief instead; ``ready`` from
    an operator makes the failed one a spare again."""
    async with px4_fleet(tmp_path, 4) as (fl, client, sims):
        mission, guards = await two_guard_mission(client, fl)
        victim = sorted(guards)[0]
        chosen = (await wait_order(client, mission, victim))["vehicle"]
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
            sims.handle(victim).set_battery(LOW)
            # launched as late as it may (about half a minute on), then 3 arming tries
            failed = await next_event(events, "failed", chosen, timeout_s=60.0)
            assert failed.data["relieves"] == victim
            launched = await next_event(events, "launched", timeout_s=20.0)
            assert launched.vehicle not in (chosen, *guards)
            assert launched.data["relieves"] == victim
            await next_event(events, "handed_over", launched.vehicle, timeout_s=120.0)
        assert await until_state(client, mission, chosen, "unavailable")
        del faults.refuse[ARM]
        ready = await client.post(
            f"/v1/fleet/{chosen}/commands", json={"command": "ready"}, headers=OP
        )
        assert ready.status_code == 200 and ready.json()["ok"] is True, ready.text
        assert await until_state(client, mission, chosen, "ready")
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
    async with px4_fleet(tmp_path, 3) as (fl, client, sims):
        mission, guards = await two_guard_mission(client, fl, ["d1", "d2", "d3"])
        victim = sorted(guards)[0]
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT}) as events:
            sims.handle(victim).set_battery(LOW)
            launched = await next_event(events, "launched", timeout_s=60.0)
            relief = launched.vehicle
            # still on the ground or climbing: the guard's leave-by comes now
            sims.handle(victim).set_battery(LEAVE_NOW)
            home = await next_event(events, "home", victim, timeout_s=20.0)
            assert home.data["note"] == "reserve: relief on its way"
            assert home.data["battery_percent"] >= RESERVE
            handed = await next_event(events, "handed_over", relief, timeout_s=60.0)
        plans = await client.get(f"/v1/missions/{mission}/plans", headers=OP)
        assert plans.status_code == 200, plans.text
        revisions = [p["properties"] for p in plans.json()["data"]]
        assert all(p["robots"] == 2 for p in revisions), [p["robots"] for p in revisions]
        assert revisions[-1]["revision"] == handed.data["revision"]
        new_guards = plan_guards(plans.json()["data"][-1])
        assert set(new_guards) == (set(guards) - {victim}) | {relief}
        assert await wait_until(lambda: at_guards(fl, new_guards), 30.0)


async def test_a_relief_that_came_late_shortens_the_overlap_not_the_guards_reserve(
    tmp_path: Path,
) -> None:
    """The relief waits beside the guard for a long overlap when the guard's battery drops
    past its leave-by: the guard leaves at once ("relieved: reserve", above its reserve), not
    when the overlap is over, and the relief takes the guard over. (Seen in the 3-hour
    benchmark: a relief that came late waited out the whole overlap, and its guard landed
    under its reserve.)"""
    async with px4_fleet(tmp_path, 3, overlap_s=600.0) as (fl, client, sims):
        mission, guards = await two_guard_mission(client, fl, ["d1", "d2", "d3"])
        victim = sorted(guards)[0]
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT}) as events:
            # a leave-by two minutes on is already too near for a ten-minute overlap: the
            # relief is launched at once
            sims.handle(victim).set_battery(30.0)
            launched = await next_event(events, "launched", timeout_s=30.0)
            relief = launched.vehicle
            waiting = await next_event(events, "waiting", relief, timeout_s=60.0)
            sims.handle(victim).set_battery(LEAVE_NOW)
            home = await next_event(events, "home", victim, timeout_s=20.0)
            assert home.data["note"] == "relieved: reserve"
            assert home.data["battery_percent"] >= RESERVE
            assert (home.at - waiting.at).total_seconds() < 300.0
            handed = await next_event(events, "handed_over", relief, timeout_s=60.0)
        plan = (await client.get(f"/v1/missions/{mission}/plans/latest", headers=OP)).json()
        assert plan["properties"]["revision"] == handed.data["revision"]
        assert set(plan_guards(plan)) == (set(guards) - {victim}) | {relief}


async def test_a_relief_moves_its_waiting_spot_when_a_re_plan_puts_a_guard_beside_it(
    tmp_path: Path,
) -> None:
    """The relief waits beside the low guard when the mission's next view brings the other
    guard within the separation of its spot (given to the relief flights as the schedule's
    round gives it): the relief flies to another spot, clear of that guard and of the one it
    relieves. (Seen in the 3-hour benchmark: a re-planned neighbour 4.9 m from a relief's spot,
    and the two refused by the safety gate for each other's target for two minutes.)"""
    async with px4_app(tmp_path, 3, overlap_s=600.0) as (app, client, sims):
        fl = link(app)
        mission, guards = await two_guard_mission(client, fl, ["d1", "d2", "d3"])
        victim = sorted(guards)[0]
        other = next(v for v in guards if v != victim)
        flights: ReliefFlights = getattr(app.state, FLIGHTS_ATTR)
        monitor: ReliefMonitor = getattr(app.state, RELIEF_ATTR)
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT}) as events:
            relief = await relief_waiting(events, sims, victim)
            sortie = flights.sortie(relief)
            assert sortie is not None and sortie.spot_en is not None
            spot = sortie.spot_en
            view = next(m for m in monitor.missions() if m.mission == mission)
            near = (spot[0] + 3.0, spot[1] - 2.0)
            moved = replace(
                view,
                guards=tuple((v, *near) if v == other else (v, e, n) for v, e, n in view.guards),
            )
            await flights.step(moved, None, dict(monitor.vehicles(view)), monitor.clock())
            sortie = flights.sortie(relief)
            assert sortie is not None and sortie.spot_en is not None
            new_spot = sortie.spot_en
            await next_event(events, "launched", relief, timeout_s=5.0)
        assert math.dist(new_spot, near) >= SEPARATION_M, (spot, new_spot, near)
        tired = next((e, n) for v, e, n in view.guards if v == victim)
        assert math.dist(new_spot, tired) >= SEPARATION_M, (new_spot, tired)


async def test_a_relief_that_fails_after_the_guard_left_for_its_reserve_re_plans_the_mission(
    tmp_path: Path,
) -> None:
    """As above, but the relief's goto is refused once the guard has left: the guard is
    empty, so the mission re-plans at once with the vehicles left (one guard), instead of
    planning the tired vehicle's guard as held until the next route update."""
    async with px4_fleet(tmp_path, 3) as (fl, client, sims):
        mission, guards = await two_guard_mission(client, fl, ["d1", "d2", "d3"])
        victim = sorted(guards)[0]
        kinds = {EventKind.RELIEF_FLIGHT, EventKind.PLAN}
        with fl.bus.subscription(kinds=kinds) as events:
            sims.handle(victim).set_battery(LOW)
            launched = await next_event(events, "launched", timeout_s=60.0)
            relief = launched.vehicle
            sims.handle(relief).faults.refuse[REPOSITION] = DENIED
            sims.handle(victim).set_battery(LEAVE_NOW)
            home = await next_event(events, "home", victim, timeout_s=20.0)
            assert home.data["note"] == "reserve: relief on its way"
            failed = await next_event(events, "failed", relief, timeout_s=60.0)
            assert failed.data["relieves"] == victim
            fewer = await next_plan(events, lambda p: p["trigger"] == "relief", timeout_s=20.0)
            assert fewer["robots"] == 1
        plan = (await client.get(f"/v1/missions/{mission}/plans/latest", headers=OP)).json()
        assert set(plan_guards(plan)) == set(guards) - {victim}


async def test_with_no_spare_left_the_guard_goes_home_at_its_reserve_and_the_plan_has_fewer(
    tmp_path: Path,
) -> None:
    """Three vehicles, two guards; the only spare cannot arm. The low guard does not trade its
    reserve for coverage: at its leave-by it flies home, and the mission re-plans with one
    guard (trigger ``relief``, ``robots`` 1; the schedule says it is short). Once it has
    landed and has a fresh battery, the mission re-plans with two guards again."""
    async with px4_fleet(tmp_path, 3) as (fl, client, sims):
        mission, guards = await two_guard_mission(client, fl, ["d1", "d2", "d3"])
        spare = next(v for v in ("d1", "d2", "d3") if v not in guards)
        victim = sorted(guards)[0]
        sims.handle(spare).faults.refuse[ARM] = DENIED
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT, EventKind.PLAN}) as events:
            sims.handle(victim).set_battery(LOW)
            await next_event(events, "failed", spare, timeout_s=60.0)
            gone = await next_event(events, "home", victim, timeout_s=60.0)
            assert gone.data["note"] == "reserve: no relief"
            assert gone.data["battery_percent"] >= RESERVE
            fewer = await next_plan(events, lambda p: p["trigger"] == "relief")
            assert fewer["robots"] == 1
            landed = await next_event(events, "landed", victim, timeout_s=90.0)
            assert landed.data["battery_percent"] >= RESERVE
        r = await reliefs_of(client, mission)
        assert r["guards"] == 1 and r["robots"] == 2
        assert await wait_until(lambda: not fl.fleet.telemetry(victim)[victim].armed, 70.0)
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT, EventKind.PLAN}) as events:
            assert sims.handle(victim).swap_battery(power_cycle_s=0.0)
            await next_event(events, "ready", victim, timeout_s=20.0)
            back = await next_plan(events, lambda p: p["robots"] == 2, timeout_s=30.0)
            assert back["trigger"] == "relief"


async def test_a_vehicle_not_ready_to_arm_is_armed_on_a_later_try(tmp_path: Path) -> None:
    """Every vehicle refuses its first arming (ArduCopter does until its EKF and pre-arm checks
    settle, seen on SITL right after boot and after a landing): the pilot tries again a few
    seconds on instead of leaving the guard empty until the next route update, and the
    vehicles reach their guards; the command log shows the refusal, then the arming."""
    async with px4_fleet(tmp_path, 2) as (fl, client, sims):
        for vid in ("d1", "d2"):
            sims.handle(vid).faults.refuse[ARM] = TEMPORARILY_REJECTED

        async def settle() -> None:
            await asyncio.sleep(1.5)
            for vid in ("d1", "d2"):
                del sims.handle(vid).faults.refuse[ARM]

        settling = asyncio.get_running_loop().create_task(settle())
        mission, guards = await two_guard_mission(client, fl, ["d1", "d2"])
        await settling
        assert set(guards) == {"d1", "d2"}
        log = await client.get(
            f"/v1/missions/{mission}/commands", params={"limit": 1000}, headers=OP
        )
        arms = [(c["vehicle"], c["result"]) for c in log.json()["data"] if c["command"] == "arm"]
        for vid in ("d1", "d2"):
            mine = [result for v, result in arms if v == vid]
            assert mine[0] == "refused" and "ok" in mine, arms
