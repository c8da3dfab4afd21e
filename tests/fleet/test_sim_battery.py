"""The simulated battery: drain by flight phase, what PX4 / ArduCopter report, their battery
failsafes at the default parameters, and a battery swap (state rules, then real MAVLink)."""

from __future__ import annotations

import argparse
import math
from typing import Any

import pytest

from fleet.sim import SimConfig, SimVehicle, cli
from fleet.sim.battery import ArduPilotBattery, Px4Battery
from fleet.sim.vehicle import ACCEPTED, FAILED, Nav
from fleet.types import Autopilot, GeoPosition

HOVER_PCT_S = 100.0 / (25.0 * 60.0)  # a 25-minute battery hovering
MAV_CMD_SET_MESSAGE_INTERVAL = 511


def flying(home: GeoPosition, autopilot: Autopilot = Autopilot.PX4, **kw: Any) -> SimVehicle:
    """Armed and hovering at the takeoff altitude (ArduCopter: GUIDED, EKF ready)."""
    v = SimVehicle(SimConfig(sysid=1, autopilot=autopilot, home=home, **kw), boot_s=0.0)
    t = 100.0  # past ArduCopter's start-up delays
    v.step(0.05, t)  # the monitor's first reading, before arming, as on a powered-up vehicle
    if autopilot is Autopilot.ARDUPILOT:
        assert v.cmd_set_mode(4, 0, t).result == ACCEPTED  # GUIDED
    assert v.cmd_arm(True, False, t).result == ACCEPTED
    assert v.cmd_takeoff(10.0, relative=True, now_s=t).result == ACCEPTED
    while v.nav is Nav.TAKEOFF:
        t += 0.05
        v.step(0.05, t)
    for _ in range(40):  # settle: no climb left in the hover
        t += 0.05
        v.step(0.05, t)
    return v


def run(v: SimVehicle, seconds: float, dt: float = 0.05) -> None:
    for _ in range(round(seconds / dt)):
        v.step(dt, 1000.0)


def drained_in(v: SimVehicle, seconds: float) -> float:
    before = v.battery_percent
    run(v, seconds)
    return before - v.battery_percent


def texts(v: SimVehicle) -> list[str]:
    return [text for _, text in v.statustexts]


def test_hover_drains_at_the_endurance_rate_forward_flight_and_climb_faster(
    sim_home: GeoPosition,
) -> None:
    """25 min of hover on a full battery: 1/1500 of it a second hovering, x1.1 at cruise speed
    (DrainRates.forward), x1.2 climbing at the full climb rate."""
    v = flying(sim_home, accel_m_s2=math.inf, accel_z_m_s2=math.inf)
    assert drained_in(v, 30.0) == pytest.approx(30.0 * HOVER_PCT_S, rel=1e-6)
    far = v.enu_to_geo(5000.0, 0.0, 0.0)
    v.cmd_reposition(far.lat, far.lon, None, None, 5, True)
    run(v, 1.0)  # at cruise speed (no acceleration limit)
    assert drained_in(v, 30.0) == pytest.approx(30.0 * HOVER_PCT_S * 1.1, rel=1e-3)
    v.cmd_reposition(None, None, sim_home.alt_amsl_m + 400.0, None, 5, True)
    run(v, 1.0)
    assert drained_in(v, 20.0) == pytest.approx(20.0 * HOVER_PCT_S * 1.2, rel=1e-3)


def test_ground_idle_drains_a_tenth_disarmed_nothing_and_time_scale_speeds_it_up(
    sim_home: GeoPosition,
) -> None:
    """Armed on the ground the motors idle (0.1 x hover); disarmed nothing drains; a battery
    8x faster than life drains 8x the rate, so 25 min last 25/8 wall minutes."""
    v = SimVehicle(
        SimConfig(sysid=1, autopilot=Autopilot.PX4, home=sim_home, auto_disarm_s=1e9), boot_s=0.0
    )
    assert drained_in(v, 10.0) == 0.0
    assert v.cmd_arm(True, False, 1.0).result == ACCEPTED
    assert drained_in(v, 10.0) == pytest.approx(10.0 * HOVER_PCT_S * 0.1, rel=1e-6)
    fast = flying(sim_home, battery_time_scale=8.0)
    assert drained_in(fast, 5.0) == pytest.approx(5.0 * HOVER_PCT_S * 8.0, rel=1e-6)


def test_px4_reports_time_remaining_current_and_consumed_like_px4(sim_home: GeoPosition) -> None:
    """BATTERY_STATUS as PX4's stream fills it: 4 cells, cA, mAh, energy -1, time remaining
    from the averaged consumption, LIPO, function ALL."""
    v = flying(sim_home, battery_percent=80.0)
    run(v, 300.0)  # the 50 s average has settled on the hover drain
    (
        ident, function, kind, temp, cells, current, consumed, energy, remaining, time_left,
        charge, _ext, _mode, _fault,
    ) = v.battery.battery_status_args()  # fmt: skip
    assert (ident, function, kind, temp, energy, charge) == (0, 1, 1, 32767, -1, 1)
    assert cells[:4] == [cells[0]] * 4 and cells[4:] == [65535] * 6
    percent = v.battery_percent
    assert remaining == round(percent)
    assert time_left == pytest.approx(percent / HOVER_PCT_S, rel=0.01)
    assert current == round(HOVER_PCT_S / 100.0 * 5.0 * 3600.0 * 100.0)  # 5000 mAh pack
    assert consumed == round((100.0 - percent) / 100.0 * 5000.0)


def test_ardupilot_sends_no_time_remaining_and_the_pack_voltage_in_one_cell(
    sim_home: GeoPosition,
) -> None:
    """ArduCopter with an analog monitor: time_remaining 0, voltage in cell 1, percent
    truncated, 3S SITL curve: 12.6 V full, 10.5 V (BATT_LOW_VOLT) near 24.5 %."""
    v = flying(sim_home, Autopilot.ARDUPILOT)
    v.battery_percent = 50.5
    args = v.battery.battery_status_args()
    assert args[9] == 0 and args[8] == 50
    assert args[4][0] == round(v.battery.voltage() * 1000) and args[4][1:] == [65535] * 9
    v.battery_percent = 100.0
    assert v.battery.voltage() == pytest.approx(12.6)
    v.battery_percent = 24.5
    assert v.battery.voltage() == pytest.approx(10.5, abs=0.01)


def test_px4_default_failsafe_warns_at_15_7_5_percent_and_keeps_flying(
    sim_home: GeoPosition,
) -> None:
    """COM_LOW_BAT_ACT 0 (PX4's default): the three warnings at BAT_LOW_THR, BAT_CRIT_THR,
    BAT_EMERGEN_THR, each once, and no mode change."""
    v = flying(sim_home, battery_time_scale=20.0)
    mode = v.mode_name
    v.battery_percent = 15.2
    run(v, 0.1)
    assert texts(v) == []
    run(v, 2.0)  # 20x: 1.3 %/s
    assert texts(v) == ["Low battery level, return advised"]
    assert v.battery.charge_state() == 2
    run(v, 8.0)
    assert texts(v) == [
        "Low battery level, return advised",
        "Critical battery level, land now",
        "Emergency battery level, land immediately",
    ]
    assert v.mode_name == mode and v.in_air
    assert v.battery.triggered == ["low", "critical", "emergency"]


def test_px4_return_then_land_when_configured(sim_home: GeoPosition) -> None:
    """COM_LOW_BAT_ACT 3: Return at critical, Land at emergency."""
    v = flying(sim_home, battery_percent=12.0, battery=Px4Battery(low_bat_act=3))
    assert texts(v) == []  # low already before arming: nothing new to say in flight
    v.battery_percent = 7.05
    run(v, 5.0)
    assert v.mode_name == "rtl"
    assert texts(v)[-1] == "Failsafe activated: battery critical, Return"
    v.battery_percent = 4.9
    run(v, 0.1)
    assert v.mode_name == "land"
    assert texts(v)[-1] == "Failsafe activated: battery emergency, Land"


def test_px4_no_action_for_a_level_already_reached_at_arming(sim_home: GeoPosition) -> None:
    """Armed at the critical level (arming allowed below it), the critical action is not
    taken; the next level's is."""
    v = flying(
        sim_home,
        battery_percent=6.9,
        battery_critical_percent=5.0,
        battery=Px4Battery(low_bat_act=3),
    )
    assert v.mode_name == "hold" and texts(v) == []
    v.battery_percent = 4.9
    run(v, 0.1)
    assert v.mode_name == "land"


def test_ardupilot_low_voltage_failsafe_after_its_timer_warns_only_by_default(
    sim_home: GeoPosition,
) -> None:
    """Below BATT_LOW_VOLT 10.5 V for BATT_LOW_TIMER 10 s: the two texts ArduCopter sends,
    BATT_FS_LOW_ACT 0 = no mode change."""
    v = flying(sim_home, Autopilot.ARDUPILOT)
    v.battery_percent = 24.6
    run(v, 5.0)  # under 10.5 V after ~1 s of hover, the 10 s timer not yet run out
    assert v.battery.voltage() < 10.5 and texts(v) == []
    run(v, 10.0)
    said = texts(v)
    assert len(said) == 2 and said[1] == "Battery Failsafe"
    assert said[0].startswith("Battery 1 is low 10.4") and said[0].endswith(" mAh")
    assert v.mode_name == "guided" and v.battery.charge_state() == 2


def test_ardupilot_low_failsafe_returns_when_configured_and_disarms_on_the_ground(
    sim_home: GeoPosition,
) -> None:
    """BATT_FS_LOW_ACT 2: RTL in the air; on the ground armed, a disarm and its text."""
    air = flying(sim_home, Autopilot.ARDUPILOT, battery=ArduPilotBattery(fs_low_act=2))
    air.battery_percent = 24.0
    run(air, 11.0)
    assert air.mode_name == "rtl" and "Battery Failsafe" in texts(air)
    ground = SimVehicle(
        SimConfig(sysid=2, autopilot=Autopilot.ARDUPILOT, home=sim_home, auto_disarm_s=1e9),
        boot_s=0.0,
    )
    assert ground.cmd_set_mode(4, 0, 100.0).result == ACCEPTED
    assert ground.cmd_arm(True, False, 100.0).result == ACCEPTED
    ground.battery_percent = 24.0
    run(ground, 11.0)
    assert not ground.armed and texts(ground)[-1] == "Battery Failsafe - Disarming"


def test_ardupilot_refuses_to_arm_below_its_low_voltage(sim_home: GeoPosition) -> None:
    v = SimVehicle(
        SimConfig(sysid=1, autopilot=Autopilot.ARDUPILOT, home=sim_home, battery_percent=20.0),
        boot_s=0.0,
    )
    assert v.cmd_set_mode(4, 0, 100.0).result == ACCEPTED
    outcome = v.cmd_arm(True, False, 100.0)
    assert outcome.result == FAILED and outcome.text == "PreArm: Battery 1 low voltage failsafe"


def test_a_swap_restores_a_full_battery_only_landed_and_disarmed(sim_home: GeoPosition) -> None:
    v = flying(sim_home, battery_percent=40.0)
    assert not v.swap_battery() and v.battery_percent < 40.0
    v.cmd_land()
    run(v, 30.0)
    assert v.nav is Nav.GROUND and not v.armed
    v.battery.warning = 1
    assert v.swap_battery()
    assert v.battery_percent == 100.0 and v.battery.warning == 0
    armed = SimVehicle(
        SimConfig(sysid=2, autopilot=Autopilot.PX4, home=sim_home, battery_percent=50.0),
        boot_s=0.0,
    )
    assert armed.cmd_arm(True, False, 1.0).result == ACCEPTED
    assert not armed.swap_battery() and armed.battery_percent == 50.0


def test_config_rejects_bad_battery_numbers(sim_home: GeoPosition) -> None:
    for kw, word in (
        ({"endurance_min": 0.0}, "endurance_min"),
        ({"battery_time_scale": -1.0}, "battery_time_scale"),
        ({"battery_drain_pct_s_flying": -0.1}, "battery_drain_pct_s_flying"),
    ):
        with pytest.raises(ValueError, match=word):
            SimConfig(sysid=1, autopilot=Autopilot.PX4, home=sim_home, **kw)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="BAT_CRIT_THR"):
        Px4Battery(crit_thr=0.2)


async def test_battery_status_and_sys_status_over_udp(
    make_sim_fleet: Any, mavlink_client: Any
) -> None:
    """On the wire: PX4's BATTERY_STATUS with time_remaining and SYS_STATUS battery fields;
    ArduPilot's BATTERY_STATUS (once requested) with time_remaining 0."""
    fleet = make_sim_fleet(2, "mixed", battery_percent=62.0)
    px4 = mavlink_client(fleet[0].port)
    status = px4.wait_for("BATTERY_STATUS", 3.0)
    assert status is not None and status.battery_remaining == 62
    assert status.time_remaining == pytest.approx(62.0 / HOVER_PCT_S, rel=0.01)
    assert status.battery_function == 1 and status.current_consumed == 1900
    sys_status = px4.wait_for("SYS_STATUS", 3.0)
    assert sys_status is not None and sys_status.battery_remaining == 62
    assert sys_status.voltage_battery == round(4 * (3.6 + 0.45 * 0.62) * 1000)
    ardu = mavlink_client(fleet[1].port)
    ardu.hello()
    ack = ardu.command_long(fleet[1].sysid, MAV_CMD_SET_MESSAGE_INTERVAL, 147, 200_000)
    assert ack is not None and ack.result == 0
    status = ardu.wait_for("BATTERY_STATUS", 3.0)
    assert status is not None and status.time_remaining == 0 and status.battery_remaining == 62
    assert status.current_consumed == round(0.38 * 3300)


async def test_swap_battery_hook_power_cycles_the_simulated_vehicle(
    make_sim_fleet: Any, mavlink_client: Any
) -> None:
    """SimHandle.swap_battery: refused while armed; landed and disarmed it is 100 % after a
    power cycle (heartbeats stop, then come back)."""
    fleet = make_sim_fleet(1, "px4", battery_percent=30.0)
    handle = fleet[0]
    client = mavlink_client(handle.port)
    assert client.wait_for("HEARTBEAT", 3.0) is not None
    with handle.link.lock:
        assert handle.vehicle.cmd_arm(True, False, 1e9).result == ACCEPTED
    assert not handle.swap_battery() and handle.vehicle.battery_percent == 30.0
    with handle.link.lock:
        handle.vehicle.cmd_arm(False, False, 1e9)
    booted = handle.vehicle.boot_s
    assert handle.swap_battery(power_cycle_s=1.0)
    assert handle.vehicle.battery_percent == 100.0
    assert handle.vehicle.boot_s > booted  # powered down with its battery, booting again
    status = client.wait_for("BATTERY_STATUS", 5.0, lambda m: m.battery_remaining == 100)
    assert status is not None
    assert handle.battery_failsafes == []


def test_sim_fleet_command_takes_the_battery_settings() -> None:
    """``paradeguard sim-fleet --endurance-min 20 --battery-time-scale 4``; bad values refused."""
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args(
        ["--vehicles", "2", "--endurance-min", "20", "--battery-time-scale", "4"]
    )
    configs = cli._configs(args)
    assert all(c.endurance_min == 20.0 and c.battery_time_scale == 4.0 for c in configs)
    assert cli.run(parser.parse_args(["--endurance-min", "0", "--duration", "0"])) == 2
