"""A relief's flight keeps to the transit layers its schedule counted (MAVSDK over UDP
loopback to simulated vehicles): the 3-hour benchmark's run Q, where a flight home given the
top layer took 149 s against the ~60 s counted and landed under its reserve."""

from __future__ import annotations

from pathlib import Path

from pydantic import SecretStr

from service.dispatch.layers import TYPICAL_LAYERS
from service.settings import Settings
from tests.service.fleet_support import (
    Sampler,
    fleet_app,
    scenario_home,
    start_sims,
    wait_until,
)
from tests.service.test_dispatch import MIN_SEP, OPERATOR, ORIGIN, hand_plan, post_mission
from tests.service.test_give_way import path_enu

GUARD_AMSL = ORIGIN[2] + 30.0


async def test_a_relief_flight_that_must_pass_over_two_layers_stays_on_the_counted_ones(
    tmp_path: Path,
) -> None:
    """d1 (home x = 0) and d2 (x = 15) take off on a plan: d2's track passes d1's column, so
    d1 flies layer 1 and d2 layer 2. d3 (x = 30) is then flown as a relief along a track over
    both their columns: uncapped it would go above them, to layer 3. It is given layer 2 at
    most (the schedule's count), and the airspace check keeps the three a separation apart
    while d3 takes its turn."""
    sims = start_sims(3, scenario_home(ORIGIN, 0.0, 0.0), spacing_m=15.0)
    settings = Settings(db_path=tmp_path / "pg.db", tokens=SecretStr(f"{OPERATOR}:operator"))
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            mission = await post_mission(client, fl, ["d1", "d2", "d3"])
            sampler = Sampler(sims).start()
            plan = {
                "d1": ([(0.0, 0.0), (0.0, -40.0)], 180.0),
                "d2": ([(15.0, 0.0), (-40.0, 3.0)], 270.0),
            }
            answer = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 1, plan))
            assert answer.accepted == 2, answer
            layer = {
                v: round((fl.dispatcher.pilot(v).order.layer_amsl_m - GUARD_AMSL) / MIN_SEP)  # type: ignore[union-attr]
                for v in ("d1", "d2")
            }
            assert layer == {"d1": 1, "d2": 2}, layer
            relief = await fl.dispatcher.fly(
                mission, "d3", path_enu([(30.0, 0.0), (-50.0, -5.0)]), 270.0, seq=2, revision=0
            )
            pilot = fl.dispatcher.pilot("d3")
            assert await wait_until(lambda: pilot.order is not None, 5.0)
            order = pilot.order
            assert order is not None
            assert order.layer_amsl_m == GUARD_AMSL + TYPICAL_LAYERS * MIN_SEP

            def all_arrived() -> bool:
                return all(fl.dispatcher.state(v) == "arrived" for v in ("d1", "d2", "d3"))

            assert await wait_until(all_arrived, 90.0), {
                v: (fl.dispatcher.state(v), fl.dispatcher.pilot(v).failure)
                for v in ("d1", "d2", "d3")
            }
            await sampler.stop()
            assert (await relief).ok
            closest, a, b, k = sampler.closest_pair(min_height_m=2.0, ground_amsl_m=ORIGIN[2])
            assert closest >= MIN_SEP - 0.5, f"{a} and {b} came {closest:.1f} m apart (sample {k})"
    finally:
        sims.stop()
