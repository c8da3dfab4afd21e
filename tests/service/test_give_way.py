"""Two vehicles each waiting for the other's airspace give way (MAVSDK over UDP loopback to
simulated PX4s): the 3-hour benchmark's home area, where a take-off column stood on a flight
home's way and each waited for the other until one order failed."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from pydantic import SecretStr

from fleet.types import GeoPosition
from service.dispatch.legs import step_away
from service.fleet_link import FleetLink, FleetOptions
from service.schemas import MissionPublic
from service.settings import Settings
from tests.service.fleet_support import (
    FAST,
    Sampler,
    Sims,
    link,
    running_app,
    scenario_home,
    start_sims,
    wait_fleet_ready,
    wait_until,
    with_fleet,
)
from tests.service.test_dispatch import (
    FRAME,
    MIN_SEP,
    OPERATOR,
    ORIGIN,
    hand_plan,
    post_mission,
)

#: One transit layer (guard altitude 30 m, separation 10 m): the layers cannot keep two
#: crossing flights apart, as with many vehicles under a low ceiling.
ONE_LAYER = dataclasses.replace(FAST, dispatch=dataclasses.replace(FAST.dispatch, max_alt_m=45.0))


@contextlib.asynccontextmanager
async def mission_of_two(
    tmp_path: Path, sims: Sims, options: FleetOptions
) -> AsyncIterator[tuple[FleetLink, MissionPublic]]:
    """The app flying ``sims`` (d1, d2; stopped at the end) and a mission of both."""
    settings = Settings(db_path=tmp_path / "pg.db", tokens=SecretStr(f"{OPERATOR}:operator"))
    try:
        async with running_app(with_fleet(settings, tmp_path / "f.toml", sims), options) as (
            app,
            client,
        ):
            fl = link(app)
            await wait_fleet_ready(fl, sims)
            yield fl, await post_mission(client, fl, ["d1", "d2"])
    finally:
        sims.stop()


@contextlib.asynccontextmanager
async def _d1_at_its_guard(
    tmp_path: Path, options: FleetOptions
) -> AsyncIterator[tuple[FleetLink, MissionPublic, Sims]]:
    """Two simulated PX4s (homes x = 0, 15), the app, a mission of both, and d1 flown up
    first to its guard (-60, 0), west of both homes."""
    sims = start_sims(2, scenario_home(ORIGIN, 0.0, 0.0), spacing_m=15.0)
    async with mission_of_two(tmp_path, sims, options) as (fl, mission):
        first = {"d1": ([(0.0, 0.0), (-60.0, 0.0)], 90.0)}
        answer = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 1, first))
        assert answer.accepted == 1, answer
        assert await wait_until(lambda: fl.dispatcher.state("d1") == "arrived", 60.0)
        yield fl, mission, sims


def path_enu(points: list[tuple[float, float]]) -> list[GeoPosition]:
    """A flight path through ENU ``points`` (the mission's frame), as ``Dispatcher.fly``
    takes it."""
    lonlat = FRAME.to_lonlat([list(p) for p in points])
    return [GeoPosition(float(lat), float(lon), ORIGIN[2]) for lon, lat in lonlat]


def _at(east: float, north: float, up: float = 30.0) -> GeoPosition:
    lon, lat = FRAME.to_lonlat([[east, north]])[0]
    return GeoPosition(float(lat), float(lon), ORIGIN[2] + up)


def test_a_hop_only_from_within_the_separation_and_far_enough_to_move() -> None:
    """From 7 m: straight away, to the separation plus the margin, at its own altitude. From
    10.5 m (outside the 10 m separation, inside its margin): none -- real SITL vehicles were
    given a 1-2 m hop every 25 ms there, each "arrived" at once. Right above: none."""
    other = _at(0.0, 0.0, 40.0)
    spot = step_away(_at(7.0, 0.0), other, 10.0, 4.0)
    assert spot is not None
    east, north = FRAME.to_enu([[spot.lon, spot.lat]])[0]
    assert (east, north) == pytest.approx((14.0, 0.0), abs=0.01)
    assert spot.alt_amsl_m == pytest.approx(ORIGIN[2] + 30.0)
    assert step_away(_at(0.0, 10.5), other, 10.0, 4.0) is None
    assert step_away(_at(0.0, 0.0, 20.0), other, 10.0, 4.0) is None


async def test_two_vehicles_waiting_for_each_other_give_way_and_both_arrive(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """d2 takes off from its home to the only layer, bound west along y = 0; d1, low on
    battery, flies east along the same line at that layer. d2's column stands on d1's way,
    and d1's leg is what d2's way meets: each waits for the other. d2 (more battery) moves a
    separation out of the way, d1 passes, and both arrive; no two airborne vehicles ever come
    closer than the separation (the simulator's truth at 20 Hz)."""
    caplog.set_level(logging.INFO, logger="service.dispatch.pilot")
    async with _d1_at_its_guard(tmp_path, ONE_LAYER) as (fl, mission, sims):
        sims.handle("d1").set_battery(40.0)
        sampler = Sampler(sims).start()
        west = await fl.dispatcher.fly(
            mission, "d2", path_enu([(15.0, 0.0), (-100.0, 0.0)]), 270.0, seq=2, revision=0
        )
        east = await fl.dispatcher.fly(
            mission, "d1", path_enu([(-60.0, 0.0), (100.0, 0.0)]), 90.0, seq=2, revision=0
        )

        def both() -> bool:
            return all(fl.dispatcher.state(v) == "arrived" for v in ("d1", "d2"))

        # without giving way one order fails after the airspace wait (15 s + the legs)
        assert await wait_until(both, 90.0), {
            v: (fl.dispatcher.state(v), fl.dispatcher.pilot(v).failure) for v in ("d1", "d2")
        }
        await sampler.stop()
        assert (await west).ok and (await east).ok
        gave = [r.getMessage() for r in caplog.records if "gave way" in r.getMessage()]
        assert gave and all(m.startswith("d2 gave way to d1") for m in gave), gave
        assert len(gave) <= 4, gave  # (SITL: a hop every 25 ms, and both orders failed)
        closest, a, b, k = sampler.closest_pair(min_height_m=2.0, ground_amsl_m=ORIGIN[2])
        assert closest >= MIN_SEP - 0.5, f"{a} and {b} came {closest:.1f} m apart (sample {k})"
        # d1's first stop, short of d2's take-off column (x = 15) while d2 waited in it,
        # keeps the stop margin too: a real vehicle overshoots a stop (PX4 SITL by 1.2 m,
        # and 8.9 m apart when it stopped at exactly the separation). (Its later stops are
        # short of d2 giving way below it.)
        stops = [
            json.loads(c.payload)
            for c in fl.dispatcher.store.commands(vehicle="d1")
            if c.command == "goto" and json.loads(c.payload).get("partial")
        ]
        assert stops, "d1 was never stopped short"
        east, north = FRAME.to_enu([[stops[0]["lon"], stops[0]["lat"]]])[0]
        margin = MIN_SEP + fl.dispatcher.config.stop_margin_m
        assert math.hypot(east - 15.0, north) >= margin - 0.3, (east, north, margin)


async def test_a_descent_the_gate_refuses_beside_a_climb_that_waits_for_it_gives_way(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The 3-hour benchmark's standoff (run M): d1, low on battery, is home at its layer and
    descends onto its guard altitude there; d2 holds 7 m from that point at the guard altitude,
    so the safety gate refuses d1's descent for d2's target. d2 is sent on; its climb column
    meets d1 above it, so it waits for d1. Neither vertical move gets d2 out of d1's column
    (up meets d1, down is under the guard altitude): d2 hops level away from d1 to the
    separation plus the stop margin, d1 descends, and both arrive, never closer than the
    separation."""
    caplog.set_level(logging.INFO, logger="service.dispatch.pilot")
    async with _d1_at_its_guard(tmp_path, FAST) as (fl, mission, sims):
        beside = await fl.dispatcher.fly(
            mission, "d2", path_enu([(15.0, 0.0), (7.0, 0.0)]), 0.0, seq=2, revision=0
        )
        assert (await beside).ok
        assert await wait_until(lambda: fl.dispatcher.state("d2") == "arrived", 60.0)
        sims.handle("d1").set_battery(40.0)
        sampler = Sampler(sims).start()
        home = await fl.dispatcher.fly(
            mission, "d1", path_enu([(-60.0, 0.0), (0.0, 0.0)]), 90.0, seq=3, revision=0
        )

        def refused() -> bool:
            return any(
                "refused by safety gate" in r.getMessage() and "d1 waits" in r.getMessage()
                for r in caplog.records
            )

        assert await wait_until(refused, 60.0), "d1's descent was never refused"
        on = await fl.dispatcher.fly(
            mission, "d2", path_enu([(7.0, 0.0), (-60.0, 60.0)]), 270.0, seq=4, revision=0
        )

        def both() -> bool:
            return all(fl.dispatcher.state(v) == "arrived" for v in ("d1", "d2"))

        # without giving way one order fails after the airspace wait (15 s + the legs)
        assert await wait_until(both, 90.0), {
            v: (fl.dispatcher.state(v), fl.dispatcher.pilot(v).failure) for v in ("d1", "d2")
        }
        await sampler.stop()
        assert (await home).ok and (await on).ok
        gave = [r.getMessage() for r in caplog.records if "gave way" in r.getMessage()]
        assert gave and all(m.startswith("d2 gave way to d1: hop") for m in gave), gave
        assert len(gave) <= 2, gave
        closest, a, b, k = sampler.closest_pair(min_height_m=2.0, ground_amsl_m=ORIGIN[2])
        assert closest >= MIN_SEP - 0.5, f"{a} and {b} came {closest:.1f} m apart (sample {k})"
