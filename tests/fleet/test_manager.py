"""Fleet manager with real simulated vehicles through the real MAVSDK adapter (loopback UDP)."""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from functools import partial
from typing import Any

import pytest

from fleet.altitude import distance_3d_m, offset_position
from fleet.errors import DuplicateSystemId
from fleet.health import HealthConfig
from fleet.manager import Fleet, summarize
from fleet.mavsdk_adapter import MavsdkVehicle
from fleet.mavsdk_hub import MavsdkHub
from fleet.safety import KeepOut, SafetyConfig, SafetyGate, SafetyRule
from fleet.sim import SimFleet, fleet_configs
from fleet.types import Autopilot, GeoPosition, GotoTarget, HealthEvent, HealthState, VehicleSpec

# Watchdog for tests: the simulated vehicles beat at 2 Hz (conftest FAST_SIM); 3 s (six missed
# beats) keeps a loaded 2-core CI machine from declaring a healthy vehicle lost.
HEALTH = HealthConfig(heartbeat_timeout_s=3.0, heartbeat_late_s=2.0, poll_interval_s=0.1)
HEARTBEAT_PERIOD_S = 0.5
# Scheduling slack on a loaded 2-core machine, on top of the timeout and one poll.
SLACK_S = 1.0


def gate_around(home: GeoPosition) -> SafetyGate:
    def square(north: float, east: float, half: float) -> tuple[tuple[float, float], ...]:
        corners = [(-1, -1), (-1, 1), (1, 1), (1, -1)]
        points = [offset_position(home, north + dn * half, east + de * half) for dn, de in corners]
        return tuple((p.lat, p.lon) for p in points)

    return SafetyGate(
        SafetyConfig(
            geofence=square(0.0, 0.0, 300.0),
            ground_amsl_m=home.alt_amsl_m,
            min_alt_m=5.0,
            max_alt_m=100.0,
            min_separation_m=6.0,
            keep_outs=(KeepOut("hall", square(-60.0, 0.0, 10.0)),),
        )
    )


def specs_of(sims: SimFleet) -> list[VehicleSpec]:
    return [
        VehicleSpec(f"d{h.sysid}", h.url, h.autopilot, h.sysid, h.config.home) for h in sims.handles
    ]


async def connected_fleet(sims: SimFleet, hub: MavsdkHub, wait_until: Any) -> Fleet:
    fleet = Fleet(
        specs_of(sims),
        partial(MavsdkVehicle, hub),
        safety=gate_around(sims[0].config.home),
        health=HEALTH,
    )
    outcomes = await fleet.connect(timeout_s=15.0)
    assert all(o.ok for o in outcomes.values()), outcomes
    assert await wait_until(
        lambda: all(fleet.health(v) is HealthState.CONNECTED for v in fleet.vehicle_ids), 10.0
    ), {v: fleet.health_reason(v) for v in fleet.vehicle_ids}
    return fleet


async def fly_up(fleet: Fleet, sims: SimFleet, wait_until: Any, alt_m: float = 10.0) -> None:
    """Arm and take off through the fleet once every simulated EKF is ready."""
    assert await wait_until(
        lambda: all(h.vehicle.ekf_uses_gps(time.monotonic()) for h in sims.handles), 15.0
    )
    assert await wait_until(
        lambda: all(t.position and t.home for t in fleet.telemetry().values()), 10.0
    )
    armed = await fleet.arm()
    assert all(o.ok for o in armed.values()), summarize(armed)
    took_off = await fleet.takeoff(alt_m)
    assert all(o.ok for o in took_off.values()), summarize(took_off)
    assert await wait_until(
        lambda: all((t.alt_rel_m or 0.0) > alt_m - 0.5 for t in fleet.telemetry().values()), 20.0
    )


def near(fleet: Fleet, vehicle_id: str, position: GeoPosition, within_m: float) -> bool:
    now = fleet.telemetry(vehicle_id)[vehicle_id].position
    return now is not None and distance_3d_m(now, position) <= within_m


async def test_batch_goto_to_six_mixed_vehicles_returns_a_result_per_vehicle(
    sim_fleet: SimFleet, mavsdk_hub: MavsdkHub, wait_until: Any
) -> None:
    """3 PX4 + 3 ArduPilot: one accepted outcome per vehicle, and each flies to its own target."""
    async with await connected_fleet(sim_fleet, mavsdk_hub, wait_until) as fleet:
        assert [fleet.adapter(v).autopilot for v in fleet.vehicle_ids] == (
            [Autopilot.PX4] * 3 + [Autopilot.ARDUPILOT] * 3
        )
        await fly_up(fleet, sim_fleet, wait_until)
        home = sim_fleet[0].config.home
        targets = {
            f"d{i + 1}": GotoTarget(
                offset_position(home, north_m=40.0 + 10.0 * i, east_m=-30.0 + 15.0 * i, up_m=20.0),
                yaw_deg=60.0 * i,
            )
            for i in range(6)
        }
        outcomes = await fleet.goto_many(targets)
        assert list(outcomes) == list(targets)
        assert [(o.vehicle_id, o.command, o.ok) for o in outcomes.values()] == [
            (v, "goto", True) for v in targets
        ]
        assert summarize(outcomes) == "6 of 6 accepted"
        assert await wait_until(
            lambda: all(near(fleet, v, t.position, 2.0) for v, t in targets.items()), 20.0
        ), fleet.telemetry()
        assert fleet.current_targets() == {v: (t.position,) for v, t in targets.items()}


async def test_safety_refused_targets_are_values_and_the_others_still_go(
    sim_fleet: SimFleet, mavsdk_hub: MavsdkHub, wait_until: Any
) -> None:
    """Geofence, separation and keep-out refusals come back with their reason; 3 others fly."""
    async with await connected_fleet(sim_fleet, mavsdk_hub, wait_until) as fleet:
        home = sim_fleet[0].config.home
        await fly_up(fleet, sim_fleet, wait_until)
        start = {v: t.position for v, t in fleet.telemetry().items()}
        assert all(p is not None for p in start.values())

        def at(north: float, east: float) -> GotoTarget:
            return GotoTarget(offset_position(home, north, east, up_m=25.0), yaw_deg=0.0)

        targets = {
            "d1": at(400.0, 0.0),  # 100 m outside the 300 m geofence
            "d2": at(50.0, 10.0),
            "d3": at(50.0, 12.0),  # 2 m from d2's target: 4 m short of the 6 m separation
            "d4": at(-60.0, 0.0),  # in the middle of keep-out "hall"
            "d5": at(50.0, 40.0),
            "d6": at(80.0, -20.0),
            "ghost": at(0.0, 0.0),
        }
        outcomes = await fleet.goto_many(targets)
        assert list(outcomes) == list(targets)
        assert {v for v, o in outcomes.items() if o.ok} == {"d2", "d5", "d6"}
        refused = {v: o for v, o in outcomes.items() if o.error_type == "SafetyViolation"}
        assert set(refused) == {"d1", "d3", "d4"}
        assert f"({SafetyRule.GEOFENCE})" in (refused["d1"].error or "")
        assert "100.0 m outside the geofence" in (refused["d1"].error or "")
        assert f"({SafetyRule.SEPARATION})" in (refused["d3"].error or "")
        assert "2.0 m (horizontal) from d2's target" in (refused["d3"].error or "")
        assert "4.0 m short" in (refused["d3"].error or "")
        assert "inside keep-out 'hall'" in (refused["d4"].error or "")
        assert outcomes["ghost"].error_type == "UnknownVehicle"
        assert summarize(outcomes) == (
            "3 of 7 accepted, d1 refused by the safety gate, d3 refused by the safety gate, "
            "d4 refused by the safety gate, ghost unknown"
        )
        assert await wait_until(
            lambda: all(near(fleet, v, targets[v].position, 2.0) for v in ("d2", "d5", "d6")), 20.0
        )
        for vehicle_id in ("d1", "d3", "d4"):  # never sent: still where they took off to
            position = start[vehicle_id]
            assert position is not None and near(fleet, vehicle_id, position, 2.0)


async def test_land_and_return_to_launch_drop_the_target_claims(
    sim_fleet: SimFleet, mavsdk_hub: MavsdkHub, wait_until: Any
) -> None:
    """Land (a PX4 and an ArduPilot vehicle) and RTL through the fleet: accepted, claims gone."""
    async with await connected_fleet(sim_fleet, mavsdk_hub, wait_until) as fleet:
        home = sim_fleet[0].config.home
        await fly_up(fleet, sim_fleet, wait_until)
        targets = {
            v: GotoTarget(offset_position(home, 40.0, 20.0 * i, up_m=20.0), yaw_deg=0.0)
            for i, v in enumerate(("d1", "d2", "d4"))
        }
        sent = await fleet.goto_many(targets)
        assert all(o.ok for o in sent.values()), summarize(sent)
        assert set(targets) <= set(fleet.current_targets())

        landed = await fleet.land(["d1", "d4"])
        assert all(o.ok for o in landed.values()), summarize(landed)
        returned = await fleet.return_to_launch("d2")
        assert returned["d2"].ok, summarize(returned)
        claims = fleet.current_targets()
        # the goto targets are released; a vehicle still airborne is claimed at its live position
        assert all(targets[v].position not in claims.get(v, ()) for v in ("d1", "d2", "d4"))
        assert await wait_until(
            lambda: all((fleet.telemetry(v)[v].alt_rel_m or 0.0) < 1.0 for v in ("d1", "d4")),
            30.0,
        ), {v: fleet.telemetry(v)[v].alt_rel_m for v in ("d1", "d4")}
        assert "rtl" in fleet.telemetry("d2")["d2"].flight_mode.lower()


async def test_a_timed_out_and_a_refused_goto_are_values_in_the_batch(
    sim_fleet: SimFleet, mavsdk_hub: MavsdkHub, wait_until: Any
) -> None:
    """No ACK (d3) and DENIED (d5) are values; unconfirmed or in-flight gotos claim both spots."""

    def factory(spec: VehicleSpec) -> Any:
        return MavsdkVehicle(mavsdk_hub, spec, command_timeout_s=2.0, attempts=2)

    home = sim_fleet[0].config.home
    fleet = Fleet(specs_of(sim_fleet), factory, safety=gate_around(home), health=HEALTH)
    async with fleet:
        assert all(o.ok for o in (await fleet.connect(timeout_s=15.0)).values())
        assert await wait_until(
            lambda: all(fleet.health(v) is HealthState.CONNECTED for v in fleet.vehicle_ids), 10.0
        )
        await fly_up(fleet, sim_fleet, wait_until)
        d3_before = fleet.telemetry("d3")["d3"].position
        assert d3_before is not None
        sim_fleet[2].faults.drop_acks = {192}  # MAV_CMD_DO_REPOSITION: executed, never ACKed
        sim_fleet[4].faults.refuse = {192: 2}  # answered MAV_RESULT_DENIED
        targets = {
            f"d{i + 1}": GotoTarget(offset_position(home, 60.0, -40.0 + 16.0 * i, 20.0), 90.0)
            for i in range(6)
        }
        start = time.monotonic()
        outcomes = await fleet.goto_many(targets)
        elapsed = time.monotonic() - start
        assert summarize(outcomes) == "4 of 6 accepted, d3 timed out, d5 refused by the vehicle"
        assert outcomes["d3"].error_type == "CommandTimeout"
        assert outcomes["d5"].error_type == "CommandError"
        assert "DENIED" in (outcomes["d5"].error or "")
        assert elapsed < 2.0 + SLACK_S + 1.0, elapsed  # the adapter's deadline, not a hang

        claims = fleet.current_targets()
        assert claims["d3"] == (d3_before, targets["d3"].position)
        assert claims["d1"] == (targets["d1"].position,)
        assert targets["d5"].position not in claims["d5"]  # refused: keeps its old claim
        sim_fleet[2].faults.drop_acks = set()
        near_old = GotoTarget(offset_position(d3_before, 2.0, 0.0), 0.0)
        again = await fleet.goto_many({"d1": near_old})
        assert again["d1"].error_type == "SafetyViolation"
        assert "from d3's possible current target" in (again["d1"].error or "")
        assert again["d1"].other_vehicle == "d3"

        # A batch checked while another batch's goto is still in flight sees its target.
        sim_fleet[0].faults.ack_delay_s = 1.0
        spot = GotoTarget(offset_position(home, 100.0, 0.0, 20.0), 0.0)
        first = asyncio.create_task(fleet.goto_many({"d1": spot}))
        await asyncio.sleep(0.1)
        assert not first.done()
        second = await fleet.goto_many({"d2": GotoTarget(offset_position(spot.position, 0, 3), 0)})
        assert second["d2"].error_type == "SafetyViolation"
        assert "from d1's possible current target" in (second["d2"].error or "")
        assert (await first)["d1"].ok
        assert fleet.current_targets()["d1"] == (spot.position,)


async def test_heartbeat_cut_marks_one_vehicle_lost_and_its_return_connected(
    sim_fleet: SimFleet, mavsdk_hub: MavsdkHub, wait_until: Any, caplog: pytest.LogCaptureFixture
) -> None:
    """Cut d3: lost within the timeout, refused; restored: connected and logged; others intact."""
    async with await connected_fleet(sim_fleet, mavsdk_hub, wait_until) as fleet:
        seen: list[HealthEvent] = []
        fleet.on_health_event(seen.append)
        removed: list[HealthEvent] = []
        fleet.on_health_event(removed.append)()  # registered and removed at once: never called
        events = fleet.subscribe()
        caplog.set_level(logging.INFO, logger="fleet.health")

        cut_at = time.monotonic()
        sim_fleet[2].cut_link()
        lost = await events.next(timeout_s=HEALTH.heartbeat_timeout_s + 3.0)
        while lost.vehicle_id != "d3" or lost.current is not HealthState.LOST:
            lost = await events.next(timeout_s=HEALTH.heartbeat_timeout_s + 3.0)
        delay = lost.at_s - cut_at
        assert delay >= HEALTH.heartbeat_timeout_s - HEARTBEAT_PERIOD_S - 0.1, delay
        assert delay <= HEALTH.heartbeat_timeout_s + HEALTH.poll_interval_s + SLACK_S, delay
        assert "no heartbeat for" in lost.reason
        assert fleet.health("d3") is HealthState.LOST
        snapshot = fleet.telemetry("d3")["d3"]
        assert snapshot.health is HealthState.LOST
        assert snapshot.heartbeat_age_s >= HEALTH.heartbeat_timeout_s

        refused = await fleet.arm("d3")
        assert refused["d3"].error_type == "VehicleLost"
        assert "vehicle lost" in (refused["d3"].error or "")

        sim_fleet[2].restore_link()
        back = await events.next(timeout_s=5.0)
        while back.vehicle_id != "d3":
            back = await events.next(timeout_s=5.0)
        assert (back.previous, back.current) == (HealthState.LOST, HealthState.CONNECTED)
        assert fleet.health("d3") is HealthState.CONNECTED
        events.close()

        assert removed == []
        others = [e for e in seen if e.vehicle_id != "d3"]
        assert not [e for e in others if e.current is HealthState.LOST], others
        assert all(fleet.health(f"d{i}") is HealthState.CONNECTED for i in (1, 2, 4, 5, 6))
        assert [e.vehicle_id for e in seen if e.current is HealthState.LOST] == ["d3"]
        back_logs = [r for r in caplog.records if "is back" in r.getMessage()]
        assert [getattr(r, "vehicle_id", None) for r in back_logs] == ["d3"]
        lost_logs = [
            r for r in caplog.records if r.name == "fleet.health" and r.levelno == logging.WARNING
        ]
        assert [getattr(r, "vehicle_id", None) for r in lost_logs] == ["d3"]


async def test_two_vehicles_with_one_system_id_are_refused(
    make_sim_fleet: Any, mavsdk_hub: MavsdkHub, fast_sim: dict[str, float], sim_home: GeoPosition
) -> None:
    """Two simulated vehicles both announcing sysid 7: connecting the fleet raises."""
    configs = fleet_configs(2, "px4", sim_home, first_sysid=7, **fast_sim)
    configs[1].sysid = 7
    sims = make_sim_fleet(configs=configs)
    specs = [VehicleSpec(f"v{i}", h.url) for i, h in enumerate(sims.handles)]
    async with Fleet(
        specs, partial(MavsdkVehicle, mavsdk_hub), safety=gate_around(sim_home), health=HEALTH
    ) as fleet:
        with pytest.raises(DuplicateSystemId) as error:
            await fleet.connect(timeout_s=10.0)
    assert error.value.sysid == 7
    assert set(error.value.vehicle_ids) == {"v0", "v1"}


async def test_unreachable_vehicle_is_an_outcome_and_the_others_connect(
    make_sim_fleet: Any, mavsdk_hub: MavsdkHub, wait_until: Any
) -> None:
    """A URL nobody answers is a ConnectionFailed outcome; the fleet runs with the rest."""
    sims = make_sim_fleet(1, "px4")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        silent_port = probe.getsockname()[1]
    specs = [*specs_of(sims), VehicleSpec("mute", f"udpout://127.0.0.1:{silent_port}", sysid=42)]
    async with Fleet(specs, partial(MavsdkVehicle, mavsdk_hub), health=HEALTH) as fleet:
        outcomes = await fleet.connect(timeout_s=3.0)
        assert outcomes["d1"].ok
        assert outcomes["mute"].error_type == "ConnectionFailed"
        assert "no heartbeat" in (outcomes["mute"].error or "")
        assert summarize(outcomes) == "1 of 2 accepted, mute not connected"
        assert await wait_until(lambda: fleet.health("d1") is HealthState.CONNECTED, 5.0)
        assert fleet.health("mute") is HealthState.LOST
        # No safety gate configured: a goto is refused, never sent around the gate.
        target = GotoTarget(offset_position(sims[0].config.home, 20.0, 0.0, 15.0), 0.0)
        refused = await fleet.goto_many({"d1": target, "mute": target})
        assert refused["d1"].error_type == "SafetyViolation"
        assert "no safety gate is configured" in (refused["d1"].error or "")
        assert refused["mute"].error_type == "VehicleLost"


@pytest.mark.parametrize(
    ("specs", "error", "message"),
    [
        (
            [
                VehicleSpec("a", "udpout://127.0.0.1:1", sysid=3),
                VehicleSpec("b", "udpout://127.0.0.1:2", sysid=3),
            ],
            DuplicateSystemId,
            "system id 3 is used by several vehicles: a, b",
        ),
        (
            [VehicleSpec("a", "udpout://127.0.0.1:1"), VehicleSpec("a", "udpout://127.0.0.1:2")],
            ValueError,
            "duplicate vehicle ids: a",
        ),
    ],
)
async def test_fleet_refuses_duplicate_ids_in_its_specs(
    mavsdk_hub: MavsdkHub, specs: list[VehicleSpec], error: type[Exception], message: str
) -> None:
    """Duplicate system ids or vehicle ids in the specs are refused before anything connects."""
    made: list[VehicleSpec] = []

    def factory(spec: VehicleSpec) -> Any:
        made.append(spec)
        return MavsdkVehicle(mavsdk_hub, spec)

    with pytest.raises(error, match=message):
        Fleet(specs, factory)
    assert made == []


async def test_fleet_from_a_ready_fleet_file_builds_one_adapter_per_vehicle(
    mavsdk_hub: MavsdkHub,
) -> None:
    """sitl_configs/sim-6.toml gives six MAVSDK adapters with the file's ids, unconnected."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "sitl_configs" / "sim-6.toml"
    async with Fleet.from_fleet_file(
        path, partial(MavsdkVehicle, mavsdk_hub), health=HEALTH
    ) as fleet:
        assert fleet.vehicle_ids == ("d1", "d2", "d3", "d4", "d5", "d6")
        assert all(fleet.health(v) is HealthState.LOST for v in fleet.vehicle_ids)
        outcomes = await asyncio.wait_for(fleet.hold(), 5.0)
        assert {o.error_type for o in outcomes.values()} == {"VehicleLost"}
