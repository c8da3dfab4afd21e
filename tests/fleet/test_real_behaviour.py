"""The simulator at the real autopilots' defaults, and what the adapter learns from a vehicle:
its speed parameters, its STATUSTEXTs, and modes someone else chose."""

from __future__ import annotations

import logging
import math
from typing import Any

import pytest

from fleet import autopilots as ap
from fleet.mavsdk_log import LOGGER_NAME, mavsdk_log_level
from fleet.sim import SimConfig, fleet_configs
from fleet.sim.vehicle import FAILSAFES, FLAVOUR_DEFAULTS, Nav, SimVehicle
from fleet.types import Autopilot, GeoPosition, Performance


def flying(home: GeoPosition, autopilot: Autopilot, **kw: Any) -> SimVehicle:
    """A vehicle of ``autopilot`` at its defaults, hovering 10 m up."""
    v = SimVehicle(SimConfig(sysid=1, autopilot=autopilot, home=home, **kw), boot_s=0.0)
    v.armed, v.nav, v.up_m = True, Nav.HOLD, 10.0
    v.target_enu = (0.0, 0.0, 10.0)
    return v


def fly(v: SimVehicle, seconds: float, dt: float = 0.05) -> list[tuple[float, float, float]]:
    """Step ``v`` for ``seconds``; the (east, north, horizontal speed) at every step."""
    track = []
    t = 100.0
    for _ in range(round(seconds / dt)):
        v.step(dt, t)
        t += dt
        track.append((v.east_m, v.north_m, math.hypot(v.vel_enu[0], v.vel_enu[1])))
    return track


@pytest.mark.parametrize("autopilot", [Autopilot.PX4, Autopilot.ARDUPILOT])
def test_defaults_are_the_autopilots_own(sim_home: GeoPosition, autopilot: Autopilot) -> None:
    """Unset speeds take the flavour's defaults, the same numbers the adapter's flavour has."""
    cfg = SimConfig(sysid=1, autopilot=autopilot, home=sim_home)
    expected = ap.flavour_for(autopilot).default_performance
    assert cfg.max_speed_m_s == expected.cruise_m_s
    assert cfg.climb_rate_m_s == expected.climb_m_s
    assert cfg.descent_rate_m_s == expected.descent_m_s
    assert cfg.accel_m_s2 == expected.accel_m_s2
    assert cfg.accel_z_m_s2 == expected.accel_z_m_s2
    assert cfg.takeoff_rate_m_s == expected.takeoff_m_s
    cruise = 5.0 if autopilot is Autopilot.PX4 else 10.0  # MPC_XY_CRUISE, WPNAV_SPEED
    assert FLAVOUR_DEFAULTS[autopilot]["max_speed_m_s"] == cruise


@pytest.mark.parametrize("autopilot", [Autopilot.PX4, Autopilot.ARDUPILOT])
def test_accelerates_cruises_and_brakes_onto_the_target(
    sim_home: GeoPosition, autopilot: Autopilot
) -> None:
    """From rest the speed grows at the acceleration, caps at the cruise speed, and the
    vehicle brakes in time to stop on the target (decimetres of overshoot at most)."""
    v = flying(sim_home, autopilot)
    cruise, accel = float(v.config.max_speed_m_s or 0), float(v.config.accel_m_s2 or 0)
    v.target_enu = (0.0, 200.0, 10.0)
    v.nav = Nav.GOTO
    track = fly(v, 60.0)
    speeds = [s for _, _, s in track]
    assert speeds[19] == pytest.approx(accel * 1.0, rel=0.05)  # after 1 s
    assert max(speeds) == pytest.approx(cruise, rel=1e-6)
    assert max(n for _, n, _ in track) <= 200.0 + 0.3
    assert track[-1][1] == pytest.approx(200.0, abs=0.02) and speeds[-1] < 0.01
    # the trip takes about d / v + v / a (accelerate and brake), not d / v
    arrived = next(i for i, (_, n, _) in enumerate(track) if n > 199.9) * 0.05
    assert arrived == pytest.approx(200.0 / cruise + cruise / accel, rel=0.08)


def test_a_new_target_at_right_angles_is_reached_in_an_arc(sim_home: GeoPosition) -> None:
    """A vehicle flying north at cruise speed, sent east, keeps going north for a while
    (overshoot of the old line, about v^2 / 2a) before it turns: no instant turns."""
    v = flying(sim_home, Autopilot.ARDUPILOT)
    v.target_enu = (0.0, 1000.0, 10.0)
    v.nav = Nav.GOTO
    fly(v, 10.0)  # at 10 m/s by now
    north_then = v.north_m
    v.target_enu = (300.0, north_then, 10.0)
    track = fly(v, 60.0)
    overshoot = max(n for _, n, _ in track) - north_then
    assert 10.0**2 / (2 * 2.5) * 0.5 < overshoot < 10.0**2 / (2 * 2.5) * 1.5
    assert track[-1][:2] == pytest.approx((300.0, north_then), abs=0.05)


@pytest.mark.parametrize("autopilot", [Autopilot.PX4, Autopilot.ARDUPILOT])
def test_pilot_and_failsafes_change_the_mode_without_a_command(
    sim_home: GeoPosition, autopilot: Autopilot
) -> None:
    """take_over / rc_override / failsafe set the native mode and queue a STATUSTEXT."""
    v = flying(sim_home, autopilot)
    v.rc_override()
    assert v.mode_name == ("posctl" if autopilot is Autopilot.PX4 else "loiter")
    assert v.nav is Nav.HOLD
    for kind, table in FAILSAFES.items():
        v = flying(sim_home, autopilot)
        v.failsafe(kind)
        mode, text = table[autopilot]
        assert v.mode_name == mode and v.statustexts == [(2, text)]
        assert v.nav is (Nav.LAND if mode == "land" else Nav.RTL)
    with pytest.raises(ValueError, match="failsafe kind"):
        v.failsafe("meteor")
    with pytest.raises(ValueError, match="mode"):
        v.take_over("warp")


async def test_adapter_reads_speeds_statustexts_and_foreign_modes(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any
) -> None:
    """Through MAVSDK: the speed parameters (in SI units, ArduPilot's cm/s converted), the
    HEARTBEAT rate raised to 4 Hz where the autopilot allows it, a failsafe's STATUSTEXT and
    the mode it chose."""
    configs = fleet_configs(2, "mixed", GeoPosition(47.397742, 8.545594, 488.0))
    configs[0].max_speed_m_s = 7.5  # a PX4 whose operator changed MPC_XY_CRUISE
    for cfg in configs:  # quick start-up, real kinematics
        cfg.gps_fix_delay_s = cfg.ekf_origin_delay_s = cfg.ekf_gps_delay_s = 0.2
    fleet = make_sim_fleet(configs=configs)
    px4, ardu = await connect_vehicles(fleet)
    assert px4.performance == Performance(7.5, 3.0, 1.5, 3.0, 3.0, 1.5, source="parameters")
    assert ardu.performance == Performance(10.0, 2.5, 1.5, 2.5, 1.0, 2.5, source="parameters")
    # ArduPilot sends HEARTBEAT at the rate asked; PX4 refuses (it keeps 1 Hz, CURRENT_MODE
    # carries its mode faster)
    assert [h.config.heartbeat_hz for h in fleet.handles] == [1.0, 4.0]
    assert px4.status_texts() == []
    fleet[1].vehicle.armed = True
    fleet[1].failsafe("battery")
    assert await wait_until(lambda: ardu.telemetry().flight_mode == "rtl", 2.0)
    assert await wait_until(lambda: len(ardu.status_texts()) == 1, 2.0)
    (text,) = ardu.status_texts()
    assert (text.seq, text.severity, text.text) == (1, 2, "Battery Failsafe - RTL")
    assert ardu.status_texts(after=1) == []


async def test_speed_parameters_unread_fall_back_to_the_flavour_defaults(
    make_sim_fleet: Any, connect_vehicles: Any
) -> None:
    """A vehicle that does not answer parameter reads flies at its autopilot's defaults."""
    fleet = make_sim_fleet(1, "px4")
    fleet[0].link.params.clear()  # answers no PARAM_REQUEST_READ
    (vehicle,) = await connect_vehicles(fleet, timeout_s=4.0)
    assert vehicle.performance == ap.PX4.default_performance
    assert vehicle.performance.source == "defaults"


def test_mavsdk_lines_go_to_logging_statustext_echoes_at_debug(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """MAVSDK's own lines are routed to the ``fleet.mavsdk`` logger, not printed."""
    from mavsdk.logging import LogLevel

    from fleet import mavsdk_log

    assert mavsdk_log_level(LogLevel.INFO, "MAVLink: critical: Battery Failsafe") == logging.DEBUG
    assert mavsdk_log_level(LogLevel.WARN, "Vehicle type changed") == logging.WARNING
    with caplog.at_level(logging.INFO, logger=LOGGER_NAME):
        assert mavsdk_log._handle(LogLevel.INFO, "Component Autopilot added.", None, 0)
        assert mavsdk_log._handle(LogLevel.INFO, "MAVLink: info: hello", None, 0)
    assert [r.getMessage() for r in caplog.records] == ["Component Autopilot added."]


async def test_fence_upload_sets_the_vehicle_fence_and_clears_it(
    make_sim_fleet: Any, connect_vehicles: Any
) -> None:
    """Through MAVSDK's geofence plugin (the mission protocol, fence type): the polygon
    arrives vertex by vertex, the ceiling parameter is set and ArduCopter's fence switched on
    (ceiling + polygon, not its circle); clearing removes and switches it off."""
    fleet = make_sim_fleet(2, "mixed")
    vehicles = await connect_vehicles(fleet)
    home = fleet[0].config.home
    ring = [
        (home.lat - 0.001, home.lon - 0.001),
        (home.lat - 0.001, home.lon + 0.002),
        (home.lat + 0.002, home.lon + 0.002),
        (home.lat + 0.002, home.lon - 0.001),
    ]
    for vehicle, handle in zip(vehicles, fleet.handles, strict=True):
        await vehicle.set_fence(ring, 160.0)
        sim = handle.vehicle
        assert sim.fence is not None and len(sim.fence) == len(ring)
        flat = [c for vertex in sim.fence for c in vertex]
        assert flat == pytest.approx([c for vertex in ring for c in vertex], abs=1e-7)
        assert sim.fence_ceiling_m == pytest.approx(160.0)
        assert sim.fence_active()
        await vehicle.set_fence(None)
        assert sim.fence is None and not sim.fence_active()
    assert fleet[1].link.params["FENCE_TYPE"].value == 5  # ArduCopter: ceiling + polygon


def test_leaving_the_fence_triggers_the_fence_failsafe(sim_home: GeoPosition) -> None:
    """A vehicle that crosses its fence (or its ceiling) returns home, once, saying so."""
    v = flying(sim_home, Autopilot.ARDUPILOT, max_speed_m_s=20.0)
    d = 50.0 / 111_320.0
    v.fence = [
        (sim_home.lat - d, sim_home.lon - d),
        (sim_home.lat - d, sim_home.lon + d),
        (sim_home.lat + d, sim_home.lon + d),
        (sim_home.lat + d, sim_home.lon - d),
    ]
    v.fence_enabled = True
    v.target_enu = (0.0, 30.0, 10.0)
    v.nav = Nav.GOTO
    fly(v, 5.0)
    assert v.mode_name == "stabilize" and not v.fence_breached  # as set up by flying()
    v.target_enu = (0.0, 200.0, 10.0)
    fly(v, 10.0)
    assert v.fence_breached and v.mode_name == "rtl"
    assert v.statustexts == [(2, "Fence Breached")]


async def test_cruise_speed_is_set_within_the_limit_and_restored(
    make_sim_fleet: Any, connect_vehicles: Any
) -> None:
    """A transit speed goes to the cruise parameter (ArduCopter in cm/s), capped by PX4's
    MPC_XY_VEL_MAX; ``None`` gives the vehicle its own speed back; performance follows."""
    configs = fleet_configs(2, "mixed", GeoPosition(47.397742, 8.545594, 488.0))
    for cfg in configs:
        cfg.gps_fix_delay_s = cfg.ekf_origin_delay_s = cfg.ekf_gps_delay_s = 0.2
    fleet = make_sim_fleet(configs=configs)
    px4, ardu = await connect_vehicles(fleet)
    assert await px4.set_cruise_speed(15.0) == 12.0  # MPC_XY_VEL_MAX
    assert await ardu.set_cruise_speed(15.0) == 15.0
    assert fleet[0].config.max_speed_m_s == pytest.approx(12.0)
    assert fleet[1].link.params["WPNAV_SPEED"].value == pytest.approx(1500.0)
    assert (px4.performance.cruise_m_s, ardu.performance.cruise_m_s) == (12.0, 15.0)
    assert await px4.set_cruise_speed(None) == 5.0
    assert await ardu.set_cruise_speed(None) == 10.0
    assert fleet[1].config.max_speed_m_s == pytest.approx(10.0)


@pytest.mark.parametrize("mode", ["brake", "land", "rtl"])
def test_arducopter_refuses_to_arm_in_brake_land_rtl_and_the_like(
    sim_home: GeoPosition, mode: str
) -> None:
    """ArduCopter's modes that do not allow arming (ArduCopter/mode.h ``allows_arming``; the
    ones the simulator can be set to) refuse it with its own text; GUIDED arms."""
    v = SimVehicle(SimConfig(sysid=1, autopilot=Autopilot.ARDUPILOT, home=sim_home), boot_s=0.0)
    now = 100.0  # past the EKF's start-up
    assert v.cmd_set_mode(ap.COPTER_MODE_NUMBERS[mode], 0, now).result == 0
    refused = v.cmd_arm(True, False, now)
    assert refused.result == 4 and refused.text == f"Arm: {mode.upper()} mode not armable"
    assert not v.armed
    assert v.cmd_set_mode(ap.COPTER_MODE_NUMBERS["guided"], 0, now).result == 0
    assert v.cmd_arm(True, False, now).result == 0 and v.armed
