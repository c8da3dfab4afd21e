"""MAVSDK adapter against simulated PX4 and ArduCopter vehicles over real loopback UDP."""

from __future__ import annotations

import asyncio
import math
import socket
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import development as mavlink2  # it has CURRENT_MODE

from fleet import autopilots as ap
from fleet.errors import (
    CommandError,
    CommandTimeout,
    ConnectionFailed,
    DuplicateSystemId,
    VehicleLost,
)
from fleet.mavsdk_adapter import MavsdkVehicle
from fleet.mavsdk_hub import MavsdkHub
from fleet.probe import probe_heartbeat
from fleet.sim import SimConfig, SimFleet
from fleet.types import Autopilot, GeoPosition, GotoTarget, GpsFix, HealthState, VehicleSpec

EARTH_RADIUS_M = 6_378_137.0


def offset(origin: GeoPosition, east_m: float, north_m: float, up_m: float) -> GeoPosition:
    lat = origin.lat + math.degrees(north_m / EARTH_RADIUS_M)
    lon = origin.lon + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(origin.lat))))
    return GeoPosition(lat, lon, origin.alt_amsl_m + up_m)


def distance_m(a: GeoPosition, b: GeoPosition) -> float:
    """3-D distance (haversine horizontally, independent of the simulator's own projection)."""
    phi1, phi2 = math.radians(a.lat), math.radians(b.lat)
    dphi, dlmb = phi2 - phi1, math.radians(b.lon - a.lon)
    h = math.sin(dphi / 2) ** 2 + math.cos(phi1) * math.cos(phi2) * math.sin(dlmb / 2) ** 2
    horizontal = 2 * 6_371_008.8 * math.asin(math.sqrt(h))
    return math.hypot(horizontal, a.alt_amsl_m - b.alt_amsl_m)


def angle_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


async def fly_up(
    vehicles: list[MavsdkVehicle], fleet: SimFleet, wait_until: Any, alt_m: float = 10.0
) -> None:
    """Arm and take off once every simulated EKF is ready; wait until all are up."""
    assert await wait_until(
        lambda: all(h.vehicle.ekf_uses_gps(time.monotonic()) for h in fleet.handles), 15.0
    )
    assert await wait_until(
        lambda: all(
            v.telemetry().position is not None and v.telemetry().home is not None for v in vehicles
        ),
        10,
    )
    await asyncio.gather(*(v.arm() for v in vehicles))
    await asyncio.gather(*(v.takeoff(alt_m) for v in vehicles))
    assert await wait_until(
        lambda: all((v.telemetry().alt_rel_m or 0.0) > alt_m - 0.5 for v in vehicles), 20.0
    )


async def test_mixed_fleet_arms_takes_off_and_reaches_distinct_targets_with_yaw(
    sim_fleet: SimFleet, connect_vehicles: Any, wait_until: Any
) -> None:
    """3 PX4 + 3 ArduPilot: arm, take off, goto distinct targets; within 2 m and facing yaw."""
    vehicles = await connect_vehicles(sim_fleet)
    assert [v.autopilot for v in vehicles] == [Autopilot.PX4] * 3 + [Autopilot.ARDUPILOT] * 3
    assert [v.sysid for v in vehicles] == [1, 2, 3, 4, 5, 6]
    # ArduPilot included: the adapter asked for the streams MAVSDK's health needs.
    assert await wait_until(lambda: all(v.health_all_ok() for v in vehicles), 15.0)
    await fly_up(vehicles, sim_fleet, wait_until)

    targets = []
    for i, v in enumerate(vehicles):
        home = v.telemetry().home
        assert home is not None
        position = offset(home, east_m=-40.0 + 25.0 * i, north_m=80.0 + 15.0 * i, up_m=20.0 + 2 * i)
        targets.append(GotoTarget(position, yaw_deg=(35.0 + 61.0 * i) % 360.0))
    await asyncio.gather(*(v.goto(t) for v, t in zip(vehicles, targets, strict=True)))

    def arrived() -> bool:
        for v, t in zip(vehicles, targets, strict=True):
            tel = v.telemetry()
            if tel.position is None or tel.heading_deg is None:
                return False
            if distance_m(tel.position, t.position) > 2.0:
                return False
            if angle_diff(tel.heading_deg, t.yaw_deg) > 3.0:
                return False
        return True

    assert await wait_until(arrived, 30.0), [v.telemetry() for v in vehicles]
    for v in vehicles:
        tel = v.telemetry()
        assert tel.armed and tel.in_air
        assert tel.gps_fix is GpsFix.FIX_3D
        assert tel.battery_percent is not None and 0 < tel.battery_percent <= 100
        assert tel.health is HealthState.CONNECTED and tel.heartbeat_age_s < 2.0
        assert tel.flight_mode == ("hold" if v.autopilot is Autopilot.PX4 else "guided")
    # The ArduPilot heading came from CONDITION_YAW (DO_REPOSITION's yaw is ignored there).
    for handle in sim_fleet.handles[3:]:
        assert handle.link.received.get("COMMAND_LONG", 0) > 0
        assert handle.vehicle.yaw_follows_track is False


async def test_ardupilot_health_stays_false_unless_streams_are_requested(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any, monkeypatch: Any
) -> None:
    """Issue 3's observation, reproduced: MAVSDK alone never asks ArduPilot for SYS_STATUS."""
    from dataclasses import replace

    from fleet import autopilots

    silent = replace(autopilots.ARDUPILOT, needs_stream_requests=False)
    monkeypatch.setitem(autopilots._REGISTRY, autopilots.MAV_AUTOPILOT_ARDUPILOTMEGA, silent)
    fleet = make_sim_fleet(1, "ardupilot")
    (vehicle,) = await connect_vehicles(fleet)
    assert not await wait_until(vehicle.health_all_ok, 3.0)
    assert vehicle.telemetry().position is None
    monkeypatch.undo()
    await vehicle._request_streams(5.0)  # what connect() does for the real ArduPilot flavour
    assert await wait_until(vehicle.health_all_ok, 10.0)
    assert await wait_until(lambda: vehicle.telemetry().position is not None, 5.0)


async def test_takeoff_whose_ack_is_lost_succeeds_although_the_copy_is_refused(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any
) -> None:
    """ArduCopter: the first NAV_TAKEOFF's ACK is lost, MAVSDK resends, the copy is answered
    FAILED ("already flying") while the vehicle climbs: the takeoff succeeds."""
    fleet = make_sim_fleet(1, "ardupilot")
    (vehicle,) = await connect_vehicles(fleet)
    assert await wait_until(lambda: fleet.handles[0].vehicle.ekf_uses_gps(time.monotonic()), 15.0)
    assert await wait_until(lambda: vehicle.telemetry().home is not None, 10.0)
    await vehicle.arm()
    fleet.handles[0].faults.drop_next_ack.add(22)  # MAV_CMD_NAV_TAKEOFF
    await vehicle.takeoff(8.0)
    assert 22 not in fleet.handles[0].faults.drop_next_ack  # the fault did fire
    assert await wait_until(lambda: (vehicle.telemetry().alt_rel_m or 0.0) > 7.5, 20.0)


async def test_goto_to_twelve_vehicles_goes_out_in_parallel(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any
) -> None:
    """With every ACK 1 s late, a goto to 12 vehicles takes about one goto, not twelve."""
    fleet = make_sim_fleet(12, "mixed")
    vehicles = await connect_vehicles(fleet)
    await fly_up(vehicles, fleet, wait_until)
    for handle in fleet.handles:
        handle.faults.ack_delay_s = 1.0
    targets = [
        GotoTarget(offset(v.telemetry().home, 10.0 * i, 30.0, 15.0), 90.0)
        for i, v in enumerate(vehicles)
    ]
    start = time.monotonic()
    await asyncio.gather(*(v.goto(t) for v, t in zip(vehicles, targets, strict=True)))
    elapsed = time.monotonic() - start
    # Each goto is 2 (PX4) or 3 (ArduPilot) commands of >= 1 s; 12 in series would be >= 24 s
    # and 6 at a time (the default executor here) >= 4 s.
    assert 1.0 <= elapsed < 4.0 + 1.0, elapsed


async def test_packet_loss_20_percent_commands_succeed_or_time_out_within_deadline(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any
) -> None:
    """20 % loss both ways: every command succeeds or raises CommandTimeout by its deadline."""
    fleet = make_sim_fleet(2, "mixed")
    deadline_s = 5.0
    vehicles = await connect_vehicles(fleet, command_timeout_s=deadline_s, lost_after_s=4.0)
    for handle in fleet.handles:
        handle.set_packet_loss(0.2)
    assert await wait_until(
        lambda: all(h.vehicle.ekf_uses_gps(time.monotonic()) for h in fleet.handles), 15.0
    )
    # a home as well: the goto targets below are offsets from it, and a PX4 streams
    # HOME_POSITION at 0.5 Hz only once its EKF has an origin (a loss or two: seconds)
    assert await wait_until(
        lambda: all(
            v.telemetry().position is not None and v.telemetry().home is not None for v in vehicles
        ),
        15.0,
    )

    outcomes: list[str] = []

    async def timed(coro: Any) -> None:
        start = time.monotonic()
        try:
            await coro
            outcomes.append("ok")
        except CommandTimeout as exc:
            assert exc.deadline_s == deadline_s and 1 <= exc.attempts <= 3
            outcomes.append("timeout")
        elapsed = time.monotonic() - start
        assert elapsed <= deadline_s + 1.0, elapsed

    for v in vehicles:
        await timed(v.arm())
        await timed(v.takeoff(8.0))
    assert await wait_until(lambda: all(v.telemetry().in_air for v in vehicles), 15.0)
    for round_ in range(3):
        for v in vehicles:
            home = v.telemetry().home
            assert home is not None
            await timed(v.goto(GotoTarget(offset(home, 10.0 * round_, 20.0, 12.0), 45.0 * round_)))
            await timed(v.hold())
    assert len(outcomes) == 4 + 12
    assert outcomes.count("ok") >= len(outcomes) // 2, outcomes
    assert all(h.faults.dropped > 10 for h in fleet.handles)  # loss really happened


async def test_refused_commands_raise_command_error(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any, sim_home: GeoPosition
) -> None:
    """Arming/takeoff without GPS, PreArm, a refused ACK, gotos not flying: CommandErrors."""
    configs = [
        SimConfig(sysid=1, autopilot=Autopilot.PX4, home=sim_home, has_gps=False),
        SimConfig(
            sysid=2,
            autopilot=Autopilot.ARDUPILOT,
            home=sim_home,
            gps_fix_delay_s=0.2,
            ekf_origin_delay_s=0.3,
            ekf_gps_delay_s=60.0,
        ),
        SimConfig(sysid=3, autopilot=Autopilot.PX4, home=sim_home),
        SimConfig(
            sysid=4,
            autopilot=Autopilot.ARDUPILOT,
            home=sim_home,
            gps_fix_delay_s=0.0,
            ekf_origin_delay_s=0.0,
            ekf_gps_delay_s=0.0,
        ),
    ]
    fleet = make_sim_fleet(configs=configs)
    no_gps, ekf_not_ready, healthy, grounded = await connect_vehicles(fleet)

    with pytest.raises(CommandError) as no_gps_error:
        await no_gps.arm()
    assert no_gps_error.value.result == "COMMAND_DENIED"
    assert no_gps_error.value.vehicle_id == "d1" and no_gps_error.value.command == "arm"
    assert not no_gps.telemetry().armed
    assert no_gps.telemetry().gps_fix is GpsFix.NONE and no_gps.telemetry().position is None

    with pytest.raises(CommandError) as prearm:  # ArduCopter: "PreArm: Need Position Estimate"
        await ekf_not_ready.arm()
    assert prearm.value.result == "FAILED"

    fleet[2].faults.refuse[400] = 4  # MAV_CMD_COMPONENT_ARM_DISARM -> MAV_RESULT_FAILED
    with pytest.raises(CommandError) as refused:
        await healthy.arm()
    assert refused.value.result == "FAILED"

    target = GotoTarget(offset(sim_home, 0.0, 20.0, 10.0), 0.0)
    with pytest.raises(CommandError) as disarmed:
        await healthy.goto(target)
    assert disarmed.value.result == "NOT_ARMED"
    with pytest.raises(CommandError) as no_gps_takeoff:
        await no_gps.takeoff(5.0)  # PX4 refuses a takeoff without GPS
    assert no_gps_takeoff.value.result == "COMMAND_DENIED"

    # ArduCopter armed on the ground: the DO_REPOSITION itself is refused on the wire.
    await grounded.arm()
    with pytest.raises(CommandError) as not_flying:
        await grounded.goto(target)
    assert not_flying.value.result == "FAILED" and not_flying.value.command == "goto"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.mark.parametrize(
    "url",
    [
        "udpout://127.0.0.1:{port}",
        "tcpout://127.0.0.1:{port}",
        "serial:///dev/does-not-exist:57600",
        "udpout://127.0.0.1",
    ],
)
async def test_unreachable_or_bad_url_raises_connection_failed(
    mavsdk_hub: MavsdkHub, url: str
) -> None:
    """Nothing answering (or an unusable URL) fails within the timeout, with the URL named."""
    url = url.format(port=_free_udp_port())
    vehicle = MavsdkVehicle(mavsdk_hub, VehicleSpec("ghost", url))
    start = time.monotonic()
    with pytest.raises(ConnectionFailed) as error:
        await vehicle.connect(timeout_s=1.0)
    assert time.monotonic() - start < 3.0
    assert error.value.url == url and error.value.vehicle_id == "ghost"
    with pytest.raises(ConnectionFailed):
        await vehicle.arm()  # never connected


async def test_serial_link_needs_sysid_and_a_device(mavsdk_hub: MavsdkHub) -> None:
    """A serial URL is not probed: without a sysid it is refused, a missing device fails."""
    url = "serial:///dev/does-not-exist:57600"
    with pytest.raises(ConnectionFailed, match="sysid"):
        await MavsdkVehicle(mavsdk_hub, VehicleSpec("s1", url)).connect(1.0)
    start = time.monotonic()
    with pytest.raises(ConnectionFailed, match="MAVSDK refused"):
        await MavsdkVehicle(mavsdk_hub, VehicleSpec("s2", url, sysid=3)).connect(2.0)
    assert time.monotonic() - start < 3.0
    assert mavsdk_hub.owner_of(3) is None  # the claim was released


async def test_duplicate_system_id_is_refused(
    make_sim_fleet: Any, mavsdk_hub: MavsdkHub, sim_home: GeoPosition
) -> None:
    """A second vehicle announcing a sysid already in the hub raises DuplicateSystemId."""
    configs = [
        SimConfig(sysid=7, autopilot=Autopilot.PX4, home=sim_home),
        SimConfig(sysid=7, autopilot=Autopilot.ARDUPILOT, home=sim_home),
    ]
    fleet = make_sim_fleet(configs=configs)
    first = MavsdkVehicle(mavsdk_hub, VehicleSpec("a", fleet[0].url, sysid=7))
    second = MavsdkVehicle(
        mavsdk_hub, VehicleSpec("b", fleet[1].url)
    )  # no expected id: still caught
    try:
        await first.connect(5.0)
        with pytest.raises(DuplicateSystemId) as error:
            await second.connect(5.0)
        assert error.value.sysid == 7 and error.value.vehicle_ids == ("a", "b")
        assert not second.connected
        # The first is untouched: still one ArduPilot-free PX4 system behind sysid 7.
        assert first.autopilot is Autopilot.PX4 and first.heartbeat_age_s() < 2.0
        # Once the first lets go, the id is free again.
        await first.close()
        await second.connect(5.0)
        assert second.sysid == 7 and second.autopilot is Autopilot.ARDUPILOT
    finally:
        await first.close()
        await second.close()


async def test_a_heartbeat_from_another_autopilot_on_its_sysid_is_not_its_mode(
    make_sim_fleet: Any,
    connect_vehicles: Any,
    wait_until: Any,
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A PX4 on an ArduCopter's sysid (in the suite: another test's vehicle streaming to a
    port this ground station was given) shows no PX4 mode on it, and the operator is told."""
    fleet = make_sim_fleet(1, "ardupilot", first_sysid=2)
    (vehicle,) = await connect_vehicles(fleet)
    assert await wait_until(lambda: vehicle.flight_mode == "stabilize", 5.0)
    (ground_station,) = fleet[0].link.peers  # MAVSDK's socket, as the vehicle hears it
    px4 = mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)
    takeoff = ap.px4_custom_mode(ap.PX4_MAIN_AUTO, ap.PX4_SUB_AUTO_TAKEOFF)
    foreign = [
        px4.heartbeat_encode(2, ap.MAV_AUTOPILOT_PX4, 157, takeoff, 4).pack(px4),
        px4.current_mode_encode(0, takeoff, takeoff).pack(px4),
    ]
    seen = vehicle.modes_seen()[-1].seq
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(10):
            for data in foreign:
                sock.sendto(data, ground_station)
            await asyncio.sleep(0.1)
    finally:
        sock.close()
    assert await wait_until(lambda: "two systems use this id" in caplog.text, 3.0)
    assert vehicle.modes_seen(seen) == []  # mode.33816576 on the old adapter
    assert vehicle.flight_mode == "stabilize"


async def test_wrong_expected_system_id_fails(make_sim_fleet: Any, mavsdk_hub: MavsdkHub) -> None:
    """A URL whose vehicle is not the expected sysid is refused before MAVSDK sees it."""
    fleet = make_sim_fleet(1, "px4", first_sysid=9)
    vehicle = MavsdkVehicle(mavsdk_hub, VehicleSpec("x", fleet[0].url, sysid=3))
    start = time.monotonic()
    with pytest.raises(ConnectionFailed) as error:
        await vehicle.connect(10.0)
    assert time.monotonic() - start < 4.0  # does not wait out the whole timeout
    assert "expected 3, got 9" in error.value.reason
    assert mavsdk_hub.owner_of(9) is None and mavsdk_hub.owner_of(3) is None


async def test_heartbeat_cut_raises_vehicle_lost_and_restore_recovers(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any
) -> None:
    """Link cut: age grows, commands raise VehicleLost at once; restore: commands work again."""
    fleet = make_sim_fleet(2, "mixed")
    vehicles = await connect_vehicles(fleet, lost_after_s=1.5)
    await fly_up(vehicles, fleet, wait_until)
    cut, other = fleet[1], vehicles[0]
    lost = vehicles[1]
    cut.cut_link()
    assert await wait_until(lambda: lost.heartbeat_age_s() > 1.5, 5.0)
    assert lost.telemetry().health is HealthState.LOST
    assert other.heartbeat_age_s() < 1.5  # the other vehicle is not disturbed
    start = time.monotonic()
    with pytest.raises(VehicleLost) as error:
        await lost.hold()
    assert time.monotonic() - start < 0.5
    assert error.value.heartbeat_age_s > 1.5 and error.value.command == "hold"
    await other.hold()

    cut.restore_link()
    assert await wait_until(lambda: lost.heartbeat_age_s() < 1.0, 5.0)
    await lost.hold()
    # MAVSDK 4.1's Hold is ArduCopter BRAKE (seen on the wire); shown with the next heartbeat.
    assert await wait_until(lambda: lost.telemetry().flight_mode == "brake", 3.0)


async def test_ardupilot_without_reposition_falls_back_to_position_target(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any
) -> None:
    """DO_REPOSITION UNSUPPORTED: the goto uses SET_POSITION_TARGET_GLOBAL_INT (yaw included)."""
    fleet = make_sim_fleet(1, "ardupilot")
    vehicles = await connect_vehicles(fleet)
    await fly_up(vehicles, fleet, wait_until)
    (vehicle,) = vehicles
    fleet[0].faults.refuse[192] = 3  # MAV_CMD_DO_REPOSITION -> MAV_RESULT_UNSUPPORTED
    home = vehicle.telemetry().home
    assert home is not None
    target = GotoTarget(offset(home, 60.0, -50.0, 18.0), 250.0)
    await vehicle.goto(target)
    received = fleet[0].link.received
    assert received.get("SET_POSITION_TARGET_GLOBAL_INT", 0) >= 1
    assert received.get("COMMAND_INT", 0) >= 1  # the reposition was tried first

    def there() -> bool:
        tel = vehicle.telemetry()
        return (
            tel.position is not None
            and tel.heading_deg is not None
            and distance_m(tel.position, target.position) < 2.0
            and angle_diff(tel.heading_deg, 250.0) < 3.0
        )

    assert await wait_until(there, 15.0), vehicle.telemetry()


async def test_ardupilot_reboot_streams_are_requested_again(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any
) -> None:
    """After a reboot (a heartbeat gap) the adapter asks ArduPilot for its streams again."""
    fleet = make_sim_fleet(1, "ardupilot")
    (vehicle,) = await connect_vehicles(fleet, lost_after_s=1.0)
    assert await wait_until(lambda: vehicle.telemetry().position is not None, 10.0)
    handle = fleet[0]
    assert handle.link.rates_hz  # streams were requested on connect
    handle.reboot(duration_s=2.0)
    assert handle.link.rates_hz == {}  # power-on: only HEARTBEAT again
    assert await wait_until(lambda: vehicle.heartbeat_age_s() > 1.0, 5.0)
    assert await wait_until(lambda: bool(handle.link.rates_hz), 10.0)
    assert vehicle.heartbeat_age_s() < 1.0


async def test_land_and_return_to_launch(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any
) -> None:
    """RTL brings each flavour home and down (disarmed); land disarms on touchdown."""
    fleet = make_sim_fleet(2, "mixed", rtl_alt_m=15.0)
    vehicles = await connect_vehicles(fleet)
    await fly_up(vehicles, fleet, wait_until)
    for v in vehicles:
        await v.goto(GotoTarget(offset(v.telemetry().home, 30.0, 30.0, 12.0), 0.0))
    assert await wait_until(
        lambda: all(distance_m(v.telemetry().position, v.telemetry().home) > 30 for v in vehicles),
        10.0,
    )
    await vehicles[0].return_to_launch()
    await vehicles[1].land()
    assert await wait_until(lambda: not any(v.telemetry().armed for v in vehicles), 20.0)
    home_error = distance_m(vehicles[0].telemetry().position, vehicles[0].telemetry().home)
    assert home_error < 1.0
    assert vehicles[1].telemetry().flight_mode == "land"  # ArduCopter stays in LAND


async def test_a_landed_vehicle_arms_again_from_land_and_return(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any
) -> None:
    """Landed in LAND (ArduCopter) or after a return (PX4), both arm and take off again: the
    ArduCopter is put in GUIDED first (MAVSDK's arm() would move it to BRAKE, which
    ArduCopter refuses to arm in -- seen on SITL: "Arm: BRAKE mode not armable"), and the
    simulator refuses BRAKE as ArduCopter does."""
    fleet = make_sim_fleet(2, "mixed", rtl_alt_m=15.0)
    vehicles = await connect_vehicles(fleet)
    px4, copter = vehicles
    await fly_up(vehicles, fleet, wait_until)
    await px4.return_to_launch()
    await copter.land()
    assert await wait_until(lambda: not any(v.telemetry().armed for v in vehicles), 30.0)
    assert copter.telemetry().flight_mode == "land"
    await fly_up(vehicles, fleet, wait_until)
    assert copter.telemetry().flight_mode == "guided"


async def test_low_battery_shows_in_telemetry_and_refuses_arming(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any
) -> None:
    """A draining battery is reported in percent; at the critical level arming is refused."""
    fleet = make_sim_fleet(2, "mixed")
    vehicles = await connect_vehicles(fleet)
    assert await wait_until(
        lambda: all(v.telemetry().battery_percent == 100.0 for v in vehicles), 10.0
    )
    for handle in fleet.handles:
        handle.set_battery(8.0)
    assert await wait_until(
        lambda: all(v.telemetry().battery_percent == 8.0 for v in vehicles), 10.0
    )
    assert await wait_until(
        lambda: all(h.vehicle.ekf_uses_gps(time.monotonic()) for h in fleet.handles), 10.0
    )
    for vehicle in vehicles:
        # the refusal says why, in the autopilot's own words (its STATUSTEXT)
        with pytest.raises(CommandError, match="PreArm: Battery low"):
            await vehicle.arm()


async def test_closed_hub_refuses_connections(mavsdk_hub: MavsdkHub) -> None:
    """Connecting through a closed hub is a ConnectionFailed, not a RuntimeError."""
    mavsdk_hub.close()
    with pytest.raises(ConnectionFailed, match="closed"):
        await MavsdkVehicle(mavsdk_hub, VehicleSpec("z", "udpout://127.0.0.1:9")).connect(1.0)


def test_probe_reads_the_system_id_of_a_url(make_sim_fleet: Any) -> None:
    """The probe sees a vehicle's sysid and autopilot without MAVSDK."""
    fleet = make_sim_fleet(2, "mixed", first_sysid=40)
    result = probe_heartbeat(fleet[1].url, 3.0)
    assert (result.sysid, result.compid, result.mav_autopilot) == (41, 1, 3)
    with pytest.raises(TimeoutError):
        probe_heartbeat(f"udpout://127.0.0.1:{_free_udp_port()}", 0.5)
    with pytest.raises(ValueError):
        probe_heartbeat("ftp://127.0.0.1:21", 0.5)


def test_hub_and_vehicle_validate_their_arguments(sim_home: GeoPosition) -> None:
    """Bad sizes and timeouts are ValueErrors naming the argument."""
    with pytest.raises(ValueError, match="max_vehicles"):
        MavsdkHub(max_vehicles=0)
    hub = MavsdkHub(max_vehicles=1)
    try:
        spec = VehicleSpec("v", "udpout://127.0.0.1:1")
        for name in ("command_timeout_s", "lost_after_s", "stream_rate_hz", "attempts"):
            with pytest.raises(ValueError, match=name):
                MavsdkVehicle(hub, spec, **{name: 0})
    finally:
        hub.close()


async def test_closing_leaves_no_threads_or_ports(sim_home: GeoPosition, wait_until: Any) -> None:
    """Hub, vehicle and simulator threads end and the simulator's port is free after closing."""
    import threading

    from fleet.sim import SimFleetThread

    runner = SimFleetThread([SimConfig(sysid=1, autopilot=Autopilot.PX4, home=sim_home)])
    fleet = runner.start()
    port = fleet[0].port
    hub = MavsdkHub(max_vehicles=2)
    vehicle = MavsdkVehicle(hub, VehicleSpec("d1", fleet[0].url, sysid=1))
    await vehicle.connect(5.0)
    assert vehicle.heartbeat_age_s() < 2.0
    await vehicle.close()
    hub.close()
    runner.stop()

    def ours() -> list[str]:
        return [t.name for t in threading.enumerate() if t.name.startswith(("mavsdk", "sim-fleet"))]

    assert await wait_until(lambda: not ours(), 5.0), ours()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", port))  # free again


def heading(vehicle: MavsdkVehicle) -> float:
    """Its compass heading, NaN (never near any yaw) until telemetry has one."""
    value = vehicle.telemetry().heading_deg
    return math.nan if value is None else value


async def test_a_turn_on_the_way_re_aims_the_camera_and_keeps_the_target(
    make_sim_fleet: Any, connect_vehicles: Any, wait_until: Any
) -> None:
    """PX4 (the goto again with the new yaw) and ArduCopter (CONDITION_YAW alone): turned
    mid-leg, each faces the new yaw while still on its way, then stops on the goto's target."""
    fleet = make_sim_fleet(2, "mixed", max_speed_m_s=8.0, accel_m_s2=3.0)
    vehicles = await connect_vehicles(fleet)
    assert [v.autopilot for v in vehicles] == [Autopilot.PX4, Autopilot.ARDUPILOT]
    await fly_up(vehicles, fleet, wait_until)
    for v in vehicles:
        with pytest.raises(CommandError) as refused:
            await v.turn(90.0)  # no goto yet: nothing to keep flying to
        assert refused.value.result == "NOT_FLYING_GOTO"
    targets = []
    for i, v in enumerate(vehicles):
        home = v.telemetry().home
        assert home is not None
        targets.append(GotoTarget(offset(home, 30.0 * i, 160.0, 15.0), yaw_deg=0.0))
    await asyncio.gather(*(v.goto(t) for v, t in zip(vehicles, targets, strict=True)))
    assert await wait_until(
        lambda: all(angle_diff(heading(v), 0.0) < 3.0 for v in vehicles),
        10.0,
    )
    await asyncio.gather(*(v.turn(250.0) for v in vehicles))

    def facing_on_the_way() -> bool:
        return all(
            angle_diff(heading(v), 250.0) < 3.0
            and distance_m(v.telemetry().position or t.position, t.position) > 20.0
            for v, t in zip(vehicles, targets, strict=True)
        )

    assert await wait_until(facing_on_the_way, 10.0), [v.telemetry() for v in vehicles]

    def there() -> bool:
        return all(
            distance_m(v.telemetry().position or home, t.position) < 2.0
            and angle_diff(heading(v), 250.0) < 3.0
            for v, t in zip(vehicles, targets, strict=True)
        )

    assert await wait_until(there, 40.0), [v.telemetry() for v in vehicles]
    copter = fleet.handles[1]
    assert copter.vehicle.yaw_follows_track is False
    # held: no goto to keep, so a turn is refused rather than sending it anywhere
    await vehicles[0].hold()
    with pytest.raises(CommandError):
        await vehicles[0].turn(10.0)
