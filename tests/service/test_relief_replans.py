"""A re-plan while a relief waits beside its guard (simulated PX4s over MAVSDK): the relief
takes the moved guard over at once instead of both flying on."""

from __future__ import annotations

import asyncio
from dataclasses import replace
from pathlib import Path

from service.events import Event, EventKind
from service.relief_flights import ATTR as FLIGHTS_ATTR
from service.relief_flights import ReliefFlights
from service.relief_monitor import MONITOR_ATTR as RELIEF_ATTR
from service.relief_monitor import ReliefMonitor
from tests.service.fleet_support import link
from tests.service.relief_support import (
    OP,
    RESERVE,
    plan_guards,
    px4_app,
    relief_waiting,
    two_guard_mission,
)


async def test_a_re_plan_that_moves_the_guard_hands_it_to_the_waiting_relief_at_once(
    tmp_path: Path,
) -> None:
    """The relief waits beside the low guard (a ten-minute overlap) when the mission's next
    view moves that guard 40 m: the tired vehicle goes home at once ("relieved: its guard
    moved", above its reserve) and the relief is handed the guard, with no new waiting spot.
    (The 3-hour benchmark's run R: the relief flew to a spot beside the moved guard while the
    tired vehicle flew to the guard; the tired one's reserve came first and the guard was
    empty for 19 s, twice.)"""
    async with px4_app(tmp_path, 3, overlap_s=600.0) as (app, client, sims):
        fl = link(app)
        mission, guards = await two_guard_mission(client, fl, ["d1", "d2", "d3"])
        victim = sorted(guards)[0]
        flights: ReliefFlights = getattr(app.state, FLIGHTS_ATTR)
        monitor: ReliefMonitor = getattr(app.state, RELIEF_ATTR)
        with fl.bus.subscription(kinds={EventKind.RELIEF_FLIGHT}) as events:
            relief = await relief_waiting(events, sims, victim)
            view = next(m for m in monitor.missions() if m.mission == mission)
            moved = replace(
                view,
                guards=tuple(
                    (v, e + 40.0, n) if v == victim else (v, e, n) for v, e, n in view.guards
                ),
            )
            await flights.step(moved, None, dict(monitor.vehicles(view)), monitor.clock())
            sortie = flights.sortie(relief)
            assert sortie is not None and sortie.phase == "handing", sortie
            seen: list[Event] = []
            while not seen or (seen[-1].vehicle, seen[-1].data["action"]) != (
                relief,
                "handed_over",
            ):
                event = await asyncio.wait_for(events.get(), 60.0)
                if event.type is EventKind.RELIEF_FLIGHT:
                    seen.append(event)
        actions = [(e.vehicle, e.data["action"]) for e in seen]
        assert (relief, "launched") not in actions, actions  # no new waiting spot
        home = next(e for e in seen if (e.vehicle, e.data["action"]) == (victim, "home"))
        assert home.data["note"] == "relieved: its guard moved"
        assert home.data["battery_percent"] >= RESERVE
        handed = seen[-1]
        plan = (await client.get(f"/v1/missions/{mission}/plans/latest", headers=OP)).json()
        assert plan["properties"]["revision"] == handed.data["revision"]
        assert set(plan_guards(plan)) == (set(guards) - {victim}) | {relief}
