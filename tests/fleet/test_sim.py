"""The MAVLink vehicle simulator: wire behaviour (raw pymavlink client) and pure kinematics."""

from __future__ import annotations

import argparse
import math
import socket
import time
from typing import Any

import pytest

from fleet import autopilots as ap
from fleet.sim import Faults, SimConfig, SimVehicle, fleet_configs
from fleet.sim import cli as sim_cli
from fleet.sim.vehicle import ACCEPTED, DENIED, FAILED, UNSUPPORTED, Nav
from fleet.types import Autopilot, GeoPosition

MAV_CMD_ARM = 400
MAV_CMD_TAKEOFF = 22
MAV_CMD_SET_MODE = 176
MAV_CMD_REPOSITION = 192
MAV_CMD_CONDITION_YAW = 115
MAV_CMD_SET_MESSAGE_INTERVAL = 511
GUIDED = ap.COPTER_MODE_NUMBERS["guided"]


def slow_ardupilot(home: GeoPosition, **kw: Any) -> SimConfig:
    """ArduPilot flavour with start-up delays long enough to observe each stage."""
    settings: dict[str, Any] = {
        "gps_fix_delay_s": 0.0,
        "ekf_origin_delay_s": 60.0,
        "ekf_gps_delay_s": 60.0,
        "heartbeat_hz": 4.0,
        # quick flights: these tests watch the protocol rules, not the kinematics
        "max_speed_m_s": 40.0,
        "climb_rate_m_s": 10.0,
        "takeoff_rate_m_s": 10.0,
        "accel_m_s2": math.inf,
        "accel_z_m_s2": math.inf,
    }
    settings.update(kw)
    return SimConfig(sysid=1, autopilot=Autopilot.ARDUPILOT, home=home, **settings)


# ---- wire behaviour ------------------------------------------------------------------------
def test_px4_heartbeat_and_streams_from_power_on(make_sim_fleet: Any, mavlink_client: Any) -> None:
    """PX4 flavour: autopilot 12, quadrotor, Hold encoded as AUTO/LOITER, streams unasked."""
    fleet = make_sim_fleet(1, "px4", first_sysid=5)
    client = mavlink_client(fleet[0].port)
    kinds: dict[str, Any] = {}
    for msg in client.receive(1.5):
        kinds[msg.get_type()] = msg  # the latest of each (GPS fix comes after 0.3 s)
    hb = kinds["HEARTBEAT"]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (5, 1)
    assert (hb.autopilot, hb.type) == (ap.MAV_AUTOPILOT_PX4, 2)
    assert hb.base_mode & 1 and not hb.base_mode & 128  # custom mode enabled, disarmed
    assert ap.px4_decode_custom_mode(hb.custom_mode) == (ap.PX4_MAIN_AUTO, ap.PX4_SUB_AUTO_LOITER)
    for kind in (
        "SYS_STATUS",
        "GPS_RAW_INT",
        "GLOBAL_POSITION_INT",
        "ATTITUDE",
        "EXTENDED_SYS_STATE",
        "BATTERY_STATUS",
    ):
        assert kind in kinds, kind
    assert kinds["GPS_RAW_INT"].fix_type == 3
    assert kinds["GLOBAL_POSITION_INT"].lat == round(fleet[0].config.home.lat * 1e7)
    assert kinds["EXTENDED_SYS_STATE"].landed_state == 1


def test_a_peer_that_closed_its_port_is_not_streamed_to(
    make_sim_fleet: Any, mavlink_client: Any
) -> None:
    """A ground station that went away is dropped at the first ICMP "port unreachable", so a
    socket given its port next (in a test run: another fleet's, same sysids) hears nothing."""
    fleet = make_sim_fleet(1, "px4")
    client = mavlink_client(fleet[0].port)
    assert client.wait_for("HEARTBEAT", 2.0) is not None
    port = client.sock.getsockname()[1]
    client.close()
    time.sleep(0.5)  # PX4 streams at 10+ Hz: the ICMP answer comes at once
    reused = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        reused.bind(("127.0.0.1", port))
        reused.settimeout(1.5)
        with pytest.raises(TimeoutError):
            reused.recv(4096)  # the old code streamed here for PEER_TIMEOUT_S (10 s)
    finally:
        reused.close()
    assert not fleet[0].link.peers


def test_ardupilot_sends_only_heartbeat_until_streams_are_requested(
    make_sim_fleet: Any, mavlink_client: Any, sim_home: GeoPosition
) -> None:
    """ArduPilot flavour: HEARTBEAT only; REQUEST_DATA_STREAM / SET_MESSAGE_INTERVAL start more."""
    fleet = make_sim_fleet(configs=[slow_ardupilot(sim_home)])
    client = mavlink_client(fleet[0].port)
    first = {m.get_type() for m in client.receive(1.0)}
    assert first == {"HEARTBEAT"}
    hb = client.wait_for("HEARTBEAT", 1.0)
    assert hb.autopilot == ap.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == ap.COPTER_MODE_NUMBERS["stabilize"]

    client.send(client.mav.request_data_stream_encode(1, 1, 6, 5, 1))  # POSITION at 5 Hz
    pos = client.wait_for("GLOBAL_POSITION_INT", 2.0)
    assert pos is not None
    assert (pos.lat, pos.lon) == (0, 0)  # before the EKF origin
    ack = client.command_long(1, MAV_CMD_SET_MESSAGE_INTERVAL, 1, 100_000)  # SYS_STATUS 10 Hz
    assert ack is not None and ack.result == ACCEPTED
    assert client.wait_for("SYS_STATUS", 1.0) is not None
    assert fleet[0].link.rates_hz[1] == pytest.approx(10.0)


def test_ardupilot_start_up_refusals(
    make_sim_fleet: Any, mavlink_client: Any, sim_home: GeoPosition
) -> None:
    """Before the EKF is ready: GUIDED and arming fail, NAV_TAKEOFF outside GUIDED fails."""
    fleet = make_sim_fleet(configs=[slow_ardupilot(sim_home)])
    client = mavlink_client(fleet[0].port)
    ack = client.command_long(1, MAV_CMD_SET_MODE, 1, GUIDED)
    assert ack.result == FAILED
    client.send(client.mav.command_long_encode(1, 1, MAV_CMD_ARM, 0, 1, 0, 0, 0, 0, 0, 0))
    text = client.wait_for("STATUSTEXT", 2.0)
    assert text is not None and "Need Position Estimate" in text.text
    assert not fleet[0].vehicle.armed
    ack = client.command_long(1, MAV_CMD_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
    assert ack.result == FAILED  # STABILIZE, disarmed


def test_ardupilot_takeoff_goto_rules(
    make_sim_fleet: Any, mavlink_client: Any, sim_home: GeoPosition
) -> None:
    """GUIDED+armed takeoff; COMMAND_LONG reposition unsupported; frames; yaw via CONDITION_YAW."""
    fleet = make_sim_fleet(
        configs=[
            slow_ardupilot(
                sim_home,
                ekf_origin_delay_s=0.0,
                ekf_gps_delay_s=0.0,
                climb_rate_m_s=20.0,
                max_speed_m_s=50.0,
                yaw_rate_deg_s=720.0,
            )
        ]
    )
    v = fleet[0].vehicle
    client = mavlink_client(fleet[0].port)
    assert client.command_long(1, MAV_CMD_SET_MODE, 1, GUIDED).result == ACCEPTED
    assert client.command_long(1, MAV_CMD_ARM, 1).result == ACCEPTED
    # COMMAND_INT takeoff needs a relative-altitude frame.
    assert client.command_int(1, MAV_CMD_TAKEOFF, 0, [], 0, 0, 10.0).result == DENIED
    assert client.command_int(1, MAV_CMD_TAKEOFF, 3, [], 0, 0, 10.0).result == ACCEPTED
    deadline = time.monotonic() + 5.0
    while v.nav is not Nav.HOLD and time.monotonic() < deadline:
        time.sleep(0.05)
    assert v.up_m == pytest.approx(10.0, abs=0.1)

    target = v.enu_to_geo(0.0, 100.0, 0.0)
    lat, lon = round(target.lat * 1e7), round(target.lon * 1e7)
    ack = client.command_long(1, MAV_CMD_REPOSITION, -1, 1, 0, 0, target.lat, target.lon, 20)
    assert ack.result == UNSUPPORTED
    ack = client.command_int(1, MAV_CMD_REPOSITION, 6, [-1, 1, 0, math.radians(90)], lat, lon, 20)
    assert ack.result == ACCEPTED
    assert v.target_enu is not None and v.target_enu[2] == pytest.approx(20.0)  # relative frame
    assert v.yaw_target_deg is None and v.yaw_follows_track  # DO_REPOSITION's yaw is ignored
    assert client.command_long(1, MAV_CMD_CONDITION_YAW, 270, 0, 0, 0).result == ACCEPTED
    deadline = time.monotonic() + 8.0
    while (
        abs(v.north_m - 100.0) > 0.1 or abs(v.up_m - 20.0) > 0.1
    ) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert v.north_m == pytest.approx(100.0, abs=0.1) and v.up_m == pytest.approx(20.0, abs=0.1)
    assert v.heading_deg == pytest.approx(270.0, abs=0.5)
    # AMSL frame: z is above mean sea level.
    amsl = sim_home.alt_amsl_m + 30.0
    assert (
        client.command_int(1, MAV_CMD_REPOSITION, 0, [-1, 1, 0, 0], lat, lon, amsl).result
        == ACCEPTED
    )
    assert v.target_enu[2] == pytest.approx(30.0)


def test_position_target_only_in_guided_and_never_acked(
    make_sim_fleet: Any, mavlink_client: Any, sim_home: GeoPosition
) -> None:
    """SET_POSITION_TARGET_GLOBAL_INT: dropped silently outside GUIDED, applied in it, no ACK."""
    fleet = make_sim_fleet(
        configs=[
            slow_ardupilot(
                sim_home, ekf_origin_delay_s=0.0, ekf_gps_delay_s=0.0, climb_rate_m_s=30.0
            )
        ]
    )
    v = fleet[0].vehicle
    client = mavlink_client(fleet[0].port)
    assert client.command_long(1, MAV_CMD_SET_MODE, 1, GUIDED).result == ACCEPTED
    assert client.command_long(1, MAV_CMD_ARM, 1).result == ACCEPTED
    assert client.command_long(1, MAV_CMD_TAKEOFF, 0, 0, 0, 0, 0, 0, 5).result == ACCEPTED
    target = v.enu_to_geo(40.0, 0.0, 0.0)

    def setpoint() -> None:
        client.send(
            client.mav.set_position_target_global_int_encode(
                0,
                1,
                1,
                6,
                0b0000_1011_1111_1000,
                round(target.lat * 1e7),
                round(target.lon * 1e7),
                12.0,
                0,
                0,
                0,
                0,
                0,
                0,
                math.radians(45.0),
                0,
            )
        )

    assert (
        client.command_long(1, MAV_CMD_SET_MODE, 1, ap.COPTER_MODE_NUMBERS["loiter"]).result
        == ACCEPTED
    )
    setpoint()
    assert client.wait_for("COMMAND_ACK", 0.5) is None
    assert v.target_enu is None or v.target_enu[0] == pytest.approx(v.east_m)  # ignored
    assert client.command_long(1, MAV_CMD_SET_MODE, 1, GUIDED).result == ACCEPTED
    setpoint()
    assert client.wait_for("COMMAND_ACK", 0.5) is None
    assert v.target_enu is not None and v.target_enu[0] == pytest.approx(40.0, abs=0.01)
    assert v.yaw_target_deg == pytest.approx(45.0)


def test_px4_reposition_needs_flight_and_takes_amsl_and_yaw(
    make_sim_fleet: Any, mavlink_client: Any
) -> None:
    """PX4: goto ignored on the ground; z is AMSL whatever the frame; yaw (radians) honoured."""
    fleet = make_sim_fleet(
        1, "px4", gps_fix_delay_s=0.0, ekf_origin_delay_s=0.0, ekf_gps_delay_s=0.0
    )
    v = fleet[0].vehicle
    client = mavlink_client(fleet[0].port)
    home = fleet[0].config.home
    lat, lon = round(home.lat * 1e7), round(home.lon * 1e7) + 100
    ack = client.command_int(1, MAV_CMD_REPOSITION, 6, [-1, 1, 0, 1.0], lat, lon, home.alt_amsl_m)
    assert ack.result == ACCEPTED  # disarmed on the ground: ACKed, and ignored
    assert v.target_enu is None and v.nav is Nav.GROUND
    assert client.command_long(1, MAV_CMD_TAKEOFF).result == DENIED  # disarmed
    assert client.command_long(1, MAV_CMD_ARM, 1).result == ACCEPTED
    assert (
        client.command_long(
            1, MAV_CMD_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan
        ).result
        == ACCEPTED
    )
    assert v.target_enu is not None and v.target_enu[2] == pytest.approx(v.config.takeoff_alt_m)
    ack = client.command_int(
        1, MAV_CMD_REPOSITION, 6, [-1, 1, 0, math.radians(200)], lat, lon, home.alt_amsl_m + 25.0
    )
    assert ack.result == ACCEPTED
    assert v.target_enu[2] == pytest.approx(25.0)  # frame 6 (relative) ignored: AMSL
    assert v.yaw_target_deg == pytest.approx(200.0)
    assert client.command_long(1, MAV_CMD_CONDITION_YAW, 90).result == UNSUPPORTED
    hb = client.wait_for("HEARTBEAT", 2.0, lambda m: m.base_mode & 128)
    assert hb is not None and ap.px4_mode_name(hb.custom_mode) == "hold"


def test_parameters_and_empty_mission(make_sim_fleet: Any, mavlink_client: Any) -> None:
    """PARAM_REQUEST_LIST lists all, PARAM_SET echoes and takes effect; mission count is 0."""
    fleet = make_sim_fleet(1, "px4")
    client = mavlink_client(fleet[0].port)
    client.send(client.mav.param_request_list_encode(1, 1))
    names = set()
    for msg in client.receive(1.0):
        if msg.get_type() == "PARAM_VALUE":
            names.add(msg.param_id)
            count = msg.param_count
    assert "MIS_TAKEOFF_ALT" in names and len(names) == count
    client.send(client.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 7.5, 9))
    echo = client.wait_for("PARAM_VALUE", 2.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert echo is not None and echo.param_value == pytest.approx(7.5)
    assert fleet[0].config.takeoff_alt_m == pytest.approx(7.5)
    client.send(client.mav.param_request_read_encode(1, 1, b"MAV_SYS_ID", -1))
    sysid = client.wait_for("PARAM_VALUE", 2.0, lambda m: m.param_id == "MAV_SYS_ID")
    assert sysid is not None and sysid.param_type == 6  # INT32, bytewise-encoded on PX4
    client.send(client.mav.mission_request_list_encode(1, 1, 0))
    mission = client.wait_for("MISSION_COUNT", 2.0)
    assert mission is not None and mission.count == 0
    version = client.command_long(1, 512, 148)  # REQUEST_MESSAGE AUTOPILOT_VERSION
    assert version is not None and version.result == ACCEPTED


def test_faults_link_cut_refusal_delay_and_reboot(make_sim_fleet: Any, mavlink_client: Any) -> None:
    """Link cut silences the vehicle; refused/delayed ACKs; a reboot goes silent and resets."""
    fleet = make_sim_fleet(1, "ardupilot", ekf_origin_delay_s=0.0, ekf_gps_delay_s=0.0)
    handle = fleet[0]
    client = mavlink_client(handle.port)
    assert client.wait_for("HEARTBEAT", 2.0) is not None
    handle.cut_link()
    assert client.receive(1.2) == []
    handle.restore_link()
    assert client.wait_for("HEARTBEAT", 2.0) is not None

    handle.faults.refuse[MAV_CMD_ARM] = DENIED
    assert client.command_long(handle.sysid, MAV_CMD_ARM, 1).result == DENIED
    assert not handle.vehicle.armed
    handle.faults.refuse.clear()
    handle.faults.ack_delay_s = 0.6
    start = time.monotonic()
    ack = client.command_long(handle.sysid, MAV_CMD_ARM, 1)
    assert ack is not None and ack.result == ACCEPTED and time.monotonic() - start >= 0.55
    handle.faults.ack_delay_s = 0.0
    # a late command: not executed on arrival, executed (and answered) after the delay
    client.command_long(handle.sysid, MAV_CMD_ARM, 0)
    assert not handle.vehicle.armed
    handle.faults.command_delay_s = 0.6
    start = time.monotonic()
    arm = client.mav.command_long_encode(handle.sysid, 1, MAV_CMD_ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    client.send(arm)
    time.sleep(0.3)
    assert not handle.vehicle.armed
    ack = client.wait_for("COMMAND_ACK", 2.0, lambda m: m.command == MAV_CMD_ARM)
    assert ack is not None and ack.result == ACCEPTED and time.monotonic() - start >= 0.55
    assert handle.vehicle.armed
    handle.faults.clear()
    assert handle.faults.command_delay_s == 0.0
    with pytest.raises(ValueError, match="command_delay_s"):
        Faults(command_delay_s=-1.0)

    client.command_long(handle.sysid, MAV_CMD_SET_MESSAGE_INTERVAL, 33, 200_000)
    assert handle.link.rates_hz
    handle.reboot(duration_s=2.0)
    assert not handle.vehicle.armed and handle.link.rates_hz == {}
    assert client.receive(0.8) == []
    hb = client.wait_for("HEARTBEAT", 3.0)
    assert hb is not None and hb.custom_mode == ap.COPTER_MODE_NUMBERS["stabilize"]


def test_packet_loss_drops_about_the_given_fraction() -> None:
    """Faults.drops() loses close to ``packet_loss`` of the datagrams; link cut loses all."""
    faults = Faults(packet_loss=0.2, seed=3)
    lost = sum(faults.drops() for _ in range(20_000))
    assert 0.18 < lost / 20_000 < 0.22
    faults.link_cut = True
    assert all(faults.drops() for _ in range(100))
    faults.clear()
    assert not any(faults.drops() for _ in range(100))
    with pytest.raises(ValueError, match="packet_loss"):
        Faults(packet_loss=1.5)


# ---- pure kinematics -----------------------------------------------------------------------
NO_ACCEL: dict[str, float] = {"accel_m_s2": math.inf, "accel_z_m_s2": math.inf}


def flying_px4(home: GeoPosition, **kw: Any) -> SimVehicle:
    v = SimVehicle(SimConfig(sysid=1, autopilot=Autopilot.PX4, home=home, **kw), boot_s=0.0)
    assert v.cmd_arm(True, False, 1.0).result == ACCEPTED
    assert v.cmd_takeoff(None, relative=False, now_s=1.0).result == ACCEPTED
    t = 1.0
    while v.nav is Nav.TAKEOFF and t < 60:
        t += 0.05
        v.step(0.05, t)
    return v


def test_flies_toward_target_at_max_speed_then_holds(sim_home: GeoPosition) -> None:
    """Horizontal speed never exceeds the limit; the vehicle stops on the target."""
    v = flying_px4(sim_home, max_speed_m_s=10.0, climb_rate_m_s=5.0, **NO_ACCEL)
    target = v.enu_to_geo(60.0, 80.0, 0.0)  # 100 m away
    v.cmd_reposition(target.lat, target.lon, sim_home.alt_amsl_m + 10.0, None, 5, True)
    t, steps = 100.0, 0
    while steps < 400:
        e0, n0 = v.east_m, v.north_m
        v.step(0.05, t)
        t += 0.05
        steps += 1
        assert math.hypot(v.east_m - e0, v.north_m - n0) <= 10.0 * 0.05 + 1e-9
        if steps == 100:  # 5 s at 10 m/s: 50 m along the way
            assert math.hypot(v.east_m, v.north_m) == pytest.approx(50.0, abs=0.6)
    assert (v.east_m, v.north_m, v.up_m) == pytest.approx((60.0, 80.0, 10.0), abs=1e-6)
    assert v.vel_enu == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_yaw_turns_at_rate_the_short_way(sim_home: GeoPosition) -> None:
    """Yaw moves toward the target at ``yaw_rate_deg_s`` across north, the short way."""
    v = flying_px4(sim_home, yaw_rate_deg_s=30.0, heading_deg=350.0)
    v.cmd_reposition(None, None, None, math.radians(20.0), 5, True)
    v.step(0.5, 100.0)
    assert v.heading_deg == pytest.approx(5.0)  # 350 + 15, wrapped
    for i in range(10):
        v.step(0.5, 100.5 + 0.5 * i)
    assert v.heading_deg == pytest.approx(20.0)


def test_battery_drains_in_flight_and_low_battery_refuses_arming(sim_home: GeoPosition) -> None:
    """Flying drains the battery; at the critical level arming is refused."""
    v = flying_px4(sim_home, battery_drain_pct_s_flying=1.0)
    before = v.battery_percent
    v.step(2.0, 200.0)
    assert v.battery_percent == pytest.approx(before - 2.0)
    ground = SimVehicle(
        SimConfig(sysid=2, autopilot=Autopilot.PX4, home=sim_home, battery_percent=5.0), boot_s=0.0
    )
    outcome = ground.cmd_arm(True, False, 1.0)
    assert outcome.result == DENIED and "Battery" in outcome.text


def test_auto_disarm_land_and_rtl(sim_home: GeoPosition) -> None:
    """Armed without takeoff disarms itself; LAND disarms on touchdown; RTL comes home."""
    v = SimVehicle(
        SimConfig(
            sysid=1,
            autopilot=Autopilot.ARDUPILOT,
            home=sim_home,
            gps_fix_delay_s=0,
            ekf_origin_delay_s=0,
            ekf_gps_delay_s=0,
            auto_disarm_s=10.0,
        ),
        boot_s=0.0,
    )
    assert v.cmd_arm(True, False, 1.0).result == ACCEPTED
    v.step(0.1, 5.0)
    assert v.armed
    v.step(0.1, 11.5)
    assert not v.armed

    p = flying_px4(
        sim_home,
        climb_rate_m_s=10.0,
        descent_rate_m_s=10.0,
        max_speed_m_s=20.0,
        rtl_alt_m=15.0,
        **NO_ACCEL,
    )
    far = p.enu_to_geo(100.0, 0.0, 0.0)
    p.cmd_reposition(far.lat, far.lon, sim_home.alt_amsl_m + 5.0, None, 0, True)
    t = 300.0
    for _ in range(200):
        p.step(0.05, t)
        t += 0.05
    assert p.east_m == pytest.approx(100.0)
    assert p.cmd_rtl(t).result == ACCEPTED and p.mode_name == "rtl"
    peak = 0.0
    for _ in range(2000):
        p.step(0.05, t)
        t += 0.05
        peak = max(peak, p.up_m)
        if not p.armed:
            break
    assert not p.armed and peak == pytest.approx(15.0, abs=0.5)
    assert (p.east_m, p.north_m, p.up_m) == pytest.approx((0.0, 0.0, 0.0), abs=0.5)

    q = flying_px4(sim_home)
    assert q.cmd_land().result == ACCEPTED
    for _ in range(400):
        q.step(0.05, t)
        t += 0.05
    assert not q.armed and q.up_m == pytest.approx(0.0) and q.mode_name == "land"


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("sysid", 0),
        ("sysid", 255),
        ("max_speed_m_s", 0.0),
        ("heartbeat_hz", -1.0),
        ("battery_percent", 120.0),
    ],
)
def test_sim_config_rejects_bad_values(sim_home: GeoPosition, field: str, value: float) -> None:
    """Invalid SimConfig values are ValueErrors naming the field."""
    kwargs: dict[str, Any] = {"sysid": 1, "autopilot": Autopilot.PX4, "home": sim_home}
    kwargs[field] = value
    with pytest.raises(ValueError, match=field):
        SimConfig(**kwargs)


def test_fleet_configs_and_cli(sim_home: GeoPosition, capsys: pytest.CaptureFixture[str]) -> None:
    """mixed = PX4 first half; the CLI prints one udpout URL per vehicle and stops by itself."""
    configs = fleet_configs(5, "mixed", sim_home, first_sysid=10, spacing_m=10.0)
    assert [c.autopilot for c in configs] == [Autopilot.PX4] * 3 + [Autopilot.ARDUPILOT] * 2
    assert [c.sysid for c in configs] == [10, 11, 12, 13, 14]
    assert configs[1].home.lon > configs[0].home.lon
    with pytest.raises(ValueError, match="autopilot"):
        fleet_configs(2, "inav", sim_home)

    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    args = parser.parse_args(
        [
            "--vehicles",
            "3",
            "--autopilot",
            "mixed",
            "--home",
            "47.1,8.2,400",
            "--base-port",
            "0",
            "--duration",
            "0.5",
        ]
    )
    assert sim_cli.run(args) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if "udpout://" in line]
    assert len(lines) == 3 and "ardupilot" in lines[2]
    with pytest.raises(SystemExit):
        parser.parse_args(["--home", "95,8"])


def test_takeoff_altitude_frames(sim_home: GeoPosition) -> None:
    """PX4 NAV_TAKEOFF: NaN uses MIS_TAKEOFF_ALT, else param7 is AMSL; ArduCopter: relative."""
    px4 = SimVehicle(
        SimConfig(sysid=1, autopilot=Autopilot.PX4, home=sim_home, takeoff_alt_m=4.0), boot_s=0.0
    )
    px4.cmd_arm(True, False, 1.0)
    assert px4.cmd_takeoff(None, relative=False, now_s=1.0).result == ACCEPTED
    assert px4.target_enu is not None and px4.target_enu[2] == pytest.approx(4.0)
    assert px4.cmd_takeoff(sim_home.alt_amsl_m + 7.0, relative=False, now_s=1.0).result == ACCEPTED
    assert px4.target_enu[2] == pytest.approx(7.0)
    ardu = SimVehicle(
        SimConfig(
            sysid=2,
            autopilot=Autopilot.ARDUPILOT,
            home=sim_home,
            gps_fix_delay_s=0,
            ekf_origin_delay_s=0,
            ekf_gps_delay_s=0,
        ),
        boot_s=0.0,
    )
    assert ardu.cmd_set_mode(GUIDED, 0, 1.0).result == ACCEPTED
    ardu.cmd_arm(True, False, 1.0)
    assert ardu.cmd_takeoff(12.0, relative=True, now_s=1.0).result == ACCEPTED
    assert ardu.target_enu is not None and ardu.target_enu[2] == pytest.approx(12.0)
    assert ardu.cmd_takeoff(12.0, relative=True, now_s=1.0).result == FAILED  # already flying
