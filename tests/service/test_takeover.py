"""The pilot and the autopilot win: a mode the service did not command stops its commands."""

from __future__ import annotations

import asyncio
import time
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from pydantic import SecretStr

from fleet.sim import Faults
from fleet.sim.protocol import CMD_DO_REPOSITION
from fleet.types import StatusText, Telemetry
from service.dispatch.takeover import Sending, foreign_mode, give_back_command, reason_of
from service.fleet_link import FleetLink
from service.missions import mission_public
from service.settings import Settings
from tests.service.fleet_support import (
    FAST,
    FAST_SIM,
    fleet_app,
    link,
    running_app,
    scenario_home,
    start_sims,
    wait_fleet_ready,
    wait_until,
    with_fleet,
)
from tests.service.test_dispatch import (
    HEADERS,
    OPERATOR,
    ORIGIN,
    hand_plan,
    mission_body,
    post_mission,
)

PX4_MODES = frozenset({"hold", "takeoff"})


@pytest.mark.parametrize(
    ("mode", "armed", "in_air", "accepted", "expected"),
    [
        ("posctl", True, True, None, "posctl"),
        ("hold", True, True, None, None),
        ("rtl", True, True, None, "rtl"),
        ("posctl", True, False, None, None),  # on the ground: not flying, nothing to take
        ("posctl", False, True, None, None),
        ("unknown", True, True, None, None),
        ("posctl", True, True, "posctl", None),  # the mode an operator resumed it in
    ],
)
def test_foreign_mode_rule(
    mode: str, armed: bool, in_air: bool, accepted: str | None, expected: str | None
) -> None:
    """Only a flying vehicle in a mode outside the client's own is taken."""
    t = Telemetry("d1", armed=armed, in_air=in_air, flight_mode=mode)
    assert foreign_mode(t, PX4_MODES, accepted) == expected
    assert foreign_mode(t, frozenset(), accepted) is None  # unknown flavour: cannot tell


def test_reason_is_the_recent_statustexts() -> None:
    """STATUSTEXTs of the last seconds are the reason; older ones are not."""
    texts = [StatusText(1, 10.0, 6, "old news"), StatusText(2, 99.0, 2, "Battery Failsafe - RTL")]
    assert reason_of("rtl", texts, 100.0) == "mode rtl: Battery Failsafe - RTL"
    assert "no STATUSTEXT" in reason_of("loiter", texts[:1], 100.0)


def test_a_heartbeat_before_the_answer_is_judged_only_when_the_mode_changed() -> None:
    """Before a command's answer: the mode it went out in says nothing (a take-off from LAND
    still shows LAND); another mode is news, and a mode-switching command may have undone it."""
    goto = Sending("goto", mode="guided")
    assert goto.stale(11.0, "guided") and not goto.stale(11.0, "rtl")
    assert goto.may_have_undone(11.0)
    goto.answered_s = 12.0
    assert goto.stale(11.5, "guided") and not goto.stale(12.5, "guided")
    assert goto.may_have_undone(11.5) and not goto.may_have_undone(12.5)
    assert not Sending("set_fence", "guided").may_have_undone(11.0)
    assert [give_back_command(m) for m in ("rtl", "smart_rtl", "land", "posctl", "loiter")] == [
        "return_to_launch",
        "return_to_launch",
        "land",
        "hold",
        "hold",
    ]


def test_a_snapshot_read_after_the_answer_still_shows_a_heartbeat_from_before_it() -> None:
    """Run Y of the 3-hour benchmark: a PX4 relief's take-off from LAND was taken for a
    takeover to LAND. The watch's snapshot of every vehicle was taken, its HEARTBEAT (still
    LAND) heard 2 ms before the take-off's answer; read a few ms later, the HEARTBEAT's
    age counted from then made it seem heard after the answer. Its time is the snapshot's."""
    heard = time.monotonic()
    t = Telemetry("d2", flight_mode="land", armed=True, in_air=True, heartbeat_age_s=0.0)
    takeoff = Sending("takeoff", mode="land", answered_s=heard + 0.002)
    time.sleep(0.02)  # the watch's pass over the other vehicles
    assert t.heard_at_s == pytest.approx(heard, abs=1e-3)
    assert takeoff.stale(t.heard_at_s, t.flight_mode)
    assert not takeoff.stale(time.monotonic() - t.heartbeat_age_s, t.flight_mode)  # the old way


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(db_path=tmp_path / "pg.db", tokens=SecretStr(f"{OPERATOR}:operator"))


async def test_pilot_and_failsafe_take_vehicles_until_resumed(
    tmp_path: Path, settings: Settings
) -> None:
    """Mid-flight, a PX4 pilot moves the sticks (Position) and an ArduCopter's battery
    failsafe starts RTL: within a second the service sends neither anything more, logs and
    shows why, and leaves the modes alone; ``resume`` hands d1 back and it flies again."""
    home = scenario_home(ORIGIN, 0.0, 0.0)
    sims = start_sims(2, home, spacing_m=15.0)  # d1 PX4, d2 ArduPilot
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            mission = await post_mission(client, fl, ["d1", "d2"])
            far = {
                "d1": ([(0.0, 0.0), (-100.0, 20.0), (-100.0, 180.0)], 0.0),
                "d2": ([(15.0, 0.0), (150.0, 20.0), (150.0, 180.0)], 0.0),
            }
            answer = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 1, far))
            assert answer.accepted == 2, answer

            def flying_leg(vid: str) -> bool:
                # answered: a goto still on its way would undo the mode (the next test)
                cmds = fl.dispatcher.store.commands(mission_id=mission.id, vehicle=vid)
                gotos = [c for c in cmds if c.command == "goto"]
                return any('"leg"' in c.payload for c in gotos) and all(
                    c.finished_at is not None for c in gotos
                )

            assert await wait_until(lambda: flying_leg("d1") and flying_leg("d2"), 30.0)
            t0 = datetime.now(UTC)
            t0_s = time.monotonic()
            sims.handle("d1").rc_override()
            sims.handle("d2").failsafe("battery")
            assert await wait_until(lambda: len(fl.dispatcher.taken_over) == 2, 3.0)
            d1, d2 = fl.dispatcher.taken_over["d1"], fl.dispatcher.taken_over["d2"]
            assert (d1.mode, d2.mode) == ("posctl", "rtl")
            assert "Pilot took over using sticks" in d1.reason
            assert "Battery Failsafe - RTL" in d2.reason
            assert max(d1.at_s, d2.at_s) - t0_s <= 1.0
            # nothing more goes to them, and their modes stay the pilot's / the autopilot's
            await wait_until(lambda: False, 3.0)
            for vid, mode in (("d1", "posctl"), ("d2", "rtl")):
                sent = [c.sent_at for c in fl.dispatcher.store.commands(vehicle=vid)]
                assert max(sent) <= t0 + timedelta(seconds=1.0), (vid, max(sent) - t0)
                assert sims.handle(vid).vehicle.mode_name == mode
            fleet = (await client.get("/v1/fleet", headers=HEADERS)).json()["data"]
            control = {v["id"]: (v["control"], v["control_reason"]) for v in fleet}
            assert control["d1"][0] == control["d2"][0] == "taken_over"
            assert "Battery Failsafe" in control["d2"][1]
            # a dispatch leaves them out, with the reason
            again = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 2, far))
            assert {x.error_type for x in again.results} == {"ManualControl"}
            # the operator hands d1 back: it flies the next order from Position mode
            r = await client.post(
                "/v1/fleet/d1/commands", json={"command": "resume"}, headers=HEADERS
            )
            assert r.json()["ok"], r.text
            back = {"d1": ([(-100.0, 100.0), (-60.0, 120.0)], 90.0)}
            # (from wherever the pilot left it: the path starts where it is now)
            answer = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 3, back))
            assert answer.accepted == 1, answer
            assert await wait_until(lambda: fl.dispatcher.state("d1") == "arrived", 30.0)
            assert sims.handle("d1").vehicle.mode_name == "hold"
            assert "d1" not in fl.dispatcher.taken_over and "d2" in fl.dispatcher.taken_over
    finally:
        sims.stop()


async def test_a_mode_a_goto_on_its_way_undid_is_given_back(
    tmp_path: Path, settings: Settings
) -> None:
    """A pilot's sticks (PX4) and a battery failsafe (ArduCopter) strike while the service's
    gotos are on their way; each goto runs 0.8 s late (a slow link), after the new mode, and
    its DO_REPOSITION switches the vehicle back to Hold / GUIDED. The HEARTBEATs in between
    tell the takeovers (they came before the answers but show a mode the vehicles were not in
    when the gotos went out), and the service gives each its mode back: RTL to the failsafe's
    vehicle, a hold (stop for the pilot) to the pilot's, logged with the reason. (Ignoring
    every HEARTBEAT before an answer, the failsafe's RTL was lost and the vehicle flew on.)"""
    home = scenario_home(ORIGIN, 0.0, 0.0)
    sims = start_sims(2, home, spacing_m=15.0)  # d1 PX4, d2 ArduPilot
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            mission = await post_mission(client, fl, ["d1", "d2"])
            first = {
                "d1": ([(0.0, 0.0), (-40.0, 20.0)], 0.0),
                "d2": ([(15.0, 0.0), (60.0, 20.0)], 0.0),
            }
            answer = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 1, first))
            assert answer.accepted == 2, answer
            assert await wait_until(
                lambda: all(fl.dispatcher.state(v) == "arrived" for v in ("d1", "d2")), 40.0
            )
            store = fl.dispatcher.store
            before = {v: len(store.commands(vehicle=v)) for v in ("d1", "d2")}
            for vid in ("d1", "d2"):
                sims.handle(vid).faults.command_delay_s = 0.8
            second = {
                "d1": ([(-40.0, 20.0), (-40.0, 80.0)], 0.0),
                "d2": ([(60.0, 20.0), (60.0, 80.0)], 0.0),
            }
            dispatch = asyncio.get_running_loop().create_task(
                fl.dispatcher.dispatch(mission, hand_plan(mission.id, 2, second))
            )

            def goto_on_its_way(vid: str) -> bool:
                new = store.commands(vehicle=vid)[before[vid] :]
                return any(c.command == "goto" and c.finished_at is None for c in new)

            assert await wait_until(lambda: goto_on_its_way("d1") and goto_on_its_way("d2"), 10.0)
            sims.handle("d1").rc_override()
            sims.handle("d2").failsafe("battery")
            assert await wait_until(lambda: len(fl.dispatcher.taken_over) == 2, 3.0)
            d1, d2 = fl.dispatcher.taken_over["d1"], fl.dispatcher.taken_over["d2"]
            assert (d1.mode, d2.mode) == ("posctl", "rtl")
            assert "Battery Failsafe - RTL" in d2.reason
            await dispatch

            def given_back(vid: str, command: str) -> list[str]:
                rows = store.commands(vehicle=vid)[before[vid] :]
                return [c.payload for c in rows if c.command == command and c.result == "ok"]

            assert await wait_until(
                lambda: bool(given_back("d1", "hold") and given_back("d2", "return_to_launch")),
                10.0,
            ), store.commands(vehicle="d2")[before["d2"] :]
            assert "give back posctl" in given_back("d1", "hold")[0]
            assert "give back rtl" in given_back("d2", "return_to_launch")[0]
            for vid in ("d1", "d2"):
                sims.handle(vid).faults.command_delay_s = 0.0
            # the failsafe's RTL stands (and nothing else goes to either vehicle)
            assert await wait_until(lambda: sims.handle("d2").vehicle.mode_name == "rtl", 5.0)
            assert sims.handle("d1").vehicle.mode_name == "hold"
            assert set(fl.dispatcher.taken_over) == {"d1", "d2"}
    finally:
        sims.stop()


async def test_a_failsafe_shown_by_one_heartbeat_between_two_checks_is_given_back(
    tmp_path: Path, settings: Settings
) -> None:
    """ArduCopter SITL's crossing: a failsafe's RTL strikes as a goto's DO_REPOSITION
    arrives, and the goto switches the vehicle back to GUIDED 2 ms later. ArduCopter sends a
    HEARTBEAT at each mode change, so the link has one showing RTL, between two of the
    dispatcher's 50 ms checks (the latest mode alone missed it 3 times in 4 and the vehicle
    flew on). The takeover is seen, and the RTL given back."""
    home = scenario_home(ORIGIN, 0.0, 0.0)
    sims = start_sims(2, home, spacing_m=15.0)  # d1 PX4, d2 ArduPilot
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            mission = await post_mission(client, fl, ["d2"])
            first = {"d2": ([(15.0, 0.0), (60.0, 20.0)], 0.0)}
            answer = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 1, first))
            assert answer.accepted == 1, answer
            assert await wait_until(lambda: fl.dispatcher.state("d2") == "arrived", 40.0)
            store = fl.dispatcher.store
            before = len(store.commands(vehicle="d2"))
            faults = sims.handle("d2").faults
            faults.switch_lead_s = 0.002
            faults.switch_before = {CMD_DO_REPOSITION: "rtl"}
            second = {"d2": ([(60.0, 20.0), (60.0, 80.0)], 0.0)}
            await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 2, second))
            assert await wait_until(lambda: "d2" in fl.dispatcher.taken_over, 5.0), (
                fl.fleet.modes_seen("d2")[-4:]
            )
            assert not faults.switch_before  # the RTL did strike
            assert fl.dispatcher.taken_over["d2"].mode == "rtl"

            def given_back() -> list[str]:
                rows = store.commands(vehicle="d2")[before:]
                rtl = "return_to_launch"
                return [c.payload for c in rows if c.command == rtl and c.result == "ok"]

            assert await wait_until(lambda: bool(given_back()), 10.0), store.commands(vehicle="d2")[
                before:
            ]
            assert "give back rtl" in given_back()[0]
            assert await wait_until(lambda: sims.handle("d2").vehicle.mode_name == "rtl", 5.0)
    finally:
        sims.stop()


async def test_each_vehicle_returns_at_its_own_altitude(tmp_path: Path, settings: Settings) -> None:
    """A dispatch sets each vehicle's RTL altitude one separation apart above the tallest
    building (PX4 RTL_RETURN_ALT in m, ArduCopter RTL_ALT in cm); when both failsafe home at
    once they climb to those altitudes, not to one."""
    home = scenario_home(ORIGIN, 0.0, 0.0)
    sims = start_sims(2, home, spacing_m=15.0)
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            mission = await post_mission(client, fl, ["d1", "d2"])
            orders = {
                "d1": ([(0.0, 0.0), (-40.0, 20.0)], 0.0),
                "d2": ([(15.0, 0.0), (90.0, 20.0)], 0.0),
            }
            answer = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 1, orders))
            assert answer.accepted == 2, answer
            # 30 m camera altitude over a 20 m building, separation 10: 40 m and 50 m
            expected = {"d1": 40.0, "d2": 50.0}

            def set_on_vehicles() -> bool:
                return all(
                    abs((sims.handle(v).config.rtl_alt_m or 0) - alt) < 0.01
                    for v, alt in expected.items()
                )

            assert await wait_until(set_on_vehicles, 10.0), [
                sims.handle(v).config.rtl_alt_m for v in expected
            ]
            logged = [
                c for c in fl.dispatcher.store.commands() if c.command == "set_return_altitude"
            ]
            assert sorted(c.vehicle for c in logged) == ["d1", "d2"]
            assert all(c.result == "ok" for c in logged)
            assert await wait_until(
                lambda: all(fl.dispatcher.state(v) == "arrived" for v in orders), 30.0
            )
            # a second dispatch of the same mission does not set them again
            answer = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 2, orders))
            assert answer.accepted == 2, answer
            await wait_until(lambda: False, 1.0)
            again = [
                c for c in fl.dispatcher.store.commands() if c.command == "set_return_altitude"
            ]
            assert len(again) == 2
            for v in orders:
                sims.handle(v).failsafe("battery")
            peaks = {v: 0.0 for v in orders}

            def climbed() -> bool:
                for v in orders:
                    peaks[v] = max(peaks[v], sims.handle(v).vehicle.up_m)
                return all(peaks[v] >= expected[v] - 0.5 for v in orders)

            assert await wait_until(climbed, 15.0, poll_s=0.02), peaks
            assert peaks["d1"] < expected["d2"] - 5.0  # d1 stayed on its own altitude
    finally:
        sims.stop()


async def test_the_mission_fence_goes_to_each_vehicle_and_comes_off_at_shutdown(
    tmp_path: Path, settings: Settings
) -> None:
    """The first dispatch uploads the mission's geofence (grown by the separation) and its
    ceiling to each vehicle as its own fence, and sets the mission's transit speed; flown
    out of the fence (a pilot, say) the autopilot's fence failsafe takes it home and the
    service lets it; when the service stops the fences are cleared and the speeds and return
    altitudes restored."""
    home = scenario_home(ORIGIN, 0.0, 0.0)
    sims = start_sims(2, home, spacing_m=15.0)
    try:
        async with fleet_app(settings, tmp_path / "f.toml", sims) as (client, fl):
            body = {**mission_body(["d1", "d2"]), "cruise_speed_m_s": 8.0}
            r = await client.post("/v1/missions", json=body, headers=HEADERS)
            mission = mission_public(fl.missions.store.require_mission(r.json()["id"]))  # type: ignore[union-attr]
            orders = {
                "d1": ([(0.0, 0.0), (-40.0, 20.0)], 0.0),
                "d2": ([(15.0, 0.0), (90.0, 20.0)], 0.0),
            }
            answer = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, 1, orders))
            assert answer.accepted == 2, answer

            def fenced() -> bool:
                return all(sims.handle(v).vehicle.fence_active() for v in orders)

            assert await wait_until(fenced, 10.0)
            # the mission's transit speed is on both vehicles, and their deadlines follow it
            assert await wait_until(
                lambda: all(fl.fleet.performance(v).cruise_m_s == 8.0 for v in orders), 5.0
            )
            assert all(sims.handle(v).config.max_speed_m_s == pytest.approx(8.0) for v in orders)
            d1 = sims.handle("d1").vehicle
            assert d1.fence is not None and len(d1.fence) == 4
            # 150 m ceiling + one separation above the mission's ground (= home here)
            assert d1.fence_ceiling_m == pytest.approx(160.0, abs=0.1)
            assert await wait_until(lambda: fl.dispatcher.state("d1") == "arrived", 30.0)
            # d1 flown out past the fence (FENCE 150 m west of the origin, +10 m margin)
            west = d1.enu_to_geo(-260.0, 20.0, d1.up_m)
            d1.take_over("posctl")  # the pilot flies it...
            d1.nav = d1.nav.GOTO
            d1.target_enu = (*d1.geo_to_en(west.lat, west.lon), d1.up_m)  # ...out west
            assert await wait_until(lambda: d1.fence_breached, 30.0)
            assert d1.mode_name == "rtl"
            assert await wait_until(lambda: "d1" in fl.dispatcher.taken_over, 3.0)
        # the app has stopped: fences cleared, the vehicles' own speed back (FAST: 40 m/s)
        assert all(sims.handle(v).vehicle.fence is None for v in orders)
        assert sims.handle("d2").config.max_speed_m_s == pytest.approx(40.0)
        # ... and their own return altitudes (FAST: 30 m; the mission had set 40 and 50)
        assert [sims.handle(v).config.rtl_alt_m for v in orders] == pytest.approx([30.0, 30.0])
    finally:
        sims.stop()


#: MAV_CMD_NAV_TAKEOFF, MAV_RESULT_TEMPORARILY_REJECTED
TAKEOFF, TEMPORARILY_REJECTED = 22, 1


def _up(t: Telemetry) -> bool:
    return t.armed or t.in_air


def _refused_takeoffs(fl: FleetLink) -> int:
    rows = fl.dispatcher.store.commands(vehicle="d1")
    return sum(1 for c in rows if c.command == "takeoff" and c.result == "refused")


async def _refuse_one_takeoff(fl: FleetLink, faults: Faults) -> None:
    """The next take-off is refused (not ready yet), then accepted."""
    before = _refused_takeoffs(fl)
    faults.refuse[TAKEOFF] = TEMPORARILY_REJECTED
    assert await wait_until(lambda: _refused_takeoffs(fl) > before, 20.0)
    del faults.refuse[TAKEOFF]


async def test_a_take_off_from_the_land_a_landing_left_is_not_a_takeover(
    tmp_path: Path, settings: Settings
) -> None:
    """A PX4 landed by the service stays in LAND. Its next take-off is refused once (not
    ready yet), so the vehicle waits armed in LAND, HEARTBEATs saying so after the refusal's
    ACK; the take-off sent again flies at once while its ACK is late (1.5 s) and the next
    HEARTBEAT a second away: in the air, "LAND" in the last HEARTBEAT, no answer yet. That is
    the service's own command at work, not a takeover: the vehicle flies on to its guard.
    (The 3-hour benchmark took such a relief for taken over; nobody flew it, and
    it hovered until its battery failsafe.)"""
    overrides = {**FAST_SIM, "heartbeat_hz": 1.0}
    sims = start_sims(1, scenario_home(ORIGIN, 0.0, 0.0), autopilot="px4", overrides=overrides)
    # PX4's own 1 Hz: a loaded machine must not make one late HEARTBEAT a lost vehicle
    health = replace(FAST.health, heartbeat_timeout_s=5.0, heartbeat_late_s=3.0)
    try:
        fleet_settings = with_fleet(settings, tmp_path / "f.toml", sims)
        async with running_app(fleet_settings, replace(FAST, health=health)) as (app, client):
            fl = link(app)
            await wait_fleet_ready(fl, sims)
            mission = await post_mission(client, fl, ["d1"])
            faults = sims.handle("d1").faults
            for seq in (1, 2):
                refusal = None
                if seq > 1:
                    faults.ack_delay_s = 1.5
                    refusal = asyncio.get_running_loop().create_task(
                        _refuse_one_takeoff(fl, faults)
                    )
                order = {"d1": ([(0.0, 0.0), (-30.0, 10.0 * seq)], 0.0)}
                answer = await fl.dispatcher.dispatch(mission, hand_plan(mission.id, seq, order))
                assert answer.accepted == 1, answer
                if refusal is not None:
                    await refusal
                assert await wait_until(lambda: fl.dispatcher.state("d1") == "arrived", 40.0), (
                    seq,
                    fl.dispatcher.state("d1"),
                    fl.dispatcher.taken_over.get("d1"),
                )
                assert "d1" not in fl.dispatcher.taken_over
                faults.ack_delay_s = 0.0
                landed = await fl.dispatcher.land("d1", mission_id=mission.id, reason="test")
                assert landed.ok, landed
                assert await wait_until(lambda: not _up(fl.fleet.telemetry("d1")["d1"]), 30.0)
                assert sims.handle("d1").vehicle.mode_name == "land"
    finally:
        sims.stop()
