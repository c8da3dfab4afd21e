"""Fixtures: simulated vehicles on free loopback UDP ports, and MAVSDK hubs/adapters to them.

Fixtures for reuse across the fleet tests:

* ``sim_home`` -- the :class:`GeoPosition` simulated fleets stand around.
* ``fast_sim`` -- :class:`SimConfig` overrides that make vehicles fast (40 m/s, 15 m/s climb,
  ArduPilot start-up delays of ~1 s, 2 Hz heartbeats) so tests take seconds.
* ``make_sim_fleet(count=6, autopilot="mixed", *, configs=None, first_sysid=1, **overrides)``
  -- starts a :class:`SimFleet` in a background thread; every fleet it made is stopped at
  teardown. ``configs`` replaces the generated ones (e.g. to give two vehicles one sysid).
* ``sim_fleet`` -- 6 fast vehicles, 3 PX4 then 3 ArduPilot, sysids 1..6.
* ``mavsdk_hub`` -- a :class:`MavsdkHub` (one Mavsdk instance), closed at teardown.
* ``connect_vehicles(fleet, hub=None, **options)`` -- async: one connected
  :class:`MavsdkVehicle` per simulated vehicle (ids ``d1``..), closed at teardown.
* ``mavlink_client(port)`` -- a raw pymavlink UDP client to one simulated vehicle.
* ``wait_until(predicate, timeout_s)`` -- async polling helper.
"""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from fleet.mavsdk_adapter import MavsdkVehicle
from fleet.mavsdk_hub import MavsdkHub
from fleet.sim import FAST_OVERRIDES, SimConfig, SimFleet, SimFleetThread, fleet_configs
from fleet.types import GeoPosition, VehicleSpec

SIM_HOME = GeoPosition(47.397742, 8.545594, 488.0)
# the shared fast preset, with a shorter auto-disarm and the descent these tests were tuned to
FAST_SIM: dict[str, float] = {**FAST_OVERRIDES, "descent_rate_m_s": 10.0, "auto_disarm_s": 30.0}


@pytest.fixture
def sim_home() -> GeoPosition:
    return SIM_HOME


@pytest.fixture
def fast_sim() -> dict[str, float]:
    return dict(FAST_SIM)


MakeSimFleet = Callable[..., SimFleet]


@pytest.fixture
def make_sim_fleet() -> Iterator[MakeSimFleet]:
    runners: list[SimFleetThread] = []

    def make(
        count: int = 6,
        autopilot: str = "mixed",
        *,
        configs: list[SimConfig] | None = None,
        first_sysid: int = 1,
        **overrides: float,
    ) -> SimFleet:
        if configs is None:
            settings = {**FAST_SIM, **overrides}
            configs = fleet_configs(count, autopilot, SIM_HOME, first_sysid=first_sysid, **settings)
        runner = SimFleetThread(configs)
        runners.append(runner)
        return runner.start()

    yield make
    for runner in runners:
        runner.stop()


@pytest.fixture
def sim_fleet(make_sim_fleet: MakeSimFleet) -> SimFleet:
    return make_sim_fleet(6, "mixed")


@pytest.fixture
async def mavsdk_hub() -> AsyncIterator[MavsdkHub]:
    hub = MavsdkHub(max_vehicles=24)
    yield hub
    hub.close()


ConnectVehicles = Callable[..., Awaitable[list[MavsdkVehicle]]]


@pytest.fixture
async def connect_vehicles(mavsdk_hub: MavsdkHub) -> AsyncIterator[ConnectVehicles]:
    made: list[MavsdkVehicle] = []

    async def connect(
        fleet: SimFleet, hub: MavsdkHub | None = None, *, timeout_s: float = 15.0, **options: Any
    ) -> list[MavsdkVehicle]:
        hub = hub or mavsdk_hub
        vehicles = [
            MavsdkVehicle(hub, VehicleSpec(f"d{h.sysid}", h.url, sysid=h.sysid), **options)
            for h in fleet.handles
        ]
        made.extend(vehicles)
        await asyncio.gather(*(v.connect(timeout_s) for v in vehicles))
        return vehicles

    yield connect
    for vehicle in made:
        await vehicle.close()


class MavlinkClient:
    """A bare ground station on one UDP socket, talking to one simulated vehicle."""

    def __init__(self, port: int, sysid: int = 250) -> None:
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True

    def send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)

    def hello(self) -> None:
        """A GCS heartbeat: makes the vehicle talk to this client."""
        self.send(self.mav.heartbeat_encode(6, 8, 0, 0, 0, 3))

    def receive(self, timeout_s: float) -> list[Any]:
        """Every message received within ``timeout_s`` (GCS heartbeats sent every 0.5 s)."""
        end = time.monotonic() + timeout_s
        out: list[Any] = []
        next_hello = 0.0
        while (now := time.monotonic()) < end:
            if now >= next_hello:
                self.hello()
                next_hello = now + 0.5
            self.sock.settimeout(max(0.01, min(0.1, end - now)))
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, ConnectionRefusedError):
                continue
            out.extend(
                m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"
            )
        return out

    def wait_for(
        self, kind: str, timeout_s: float, where: Callable[[Any], bool] = lambda m: True
    ) -> Any | None:
        """The first ``kind`` message satisfying ``where`` within ``timeout_s``, else None."""
        end = time.monotonic() + timeout_s
        next_hello = 0.0
        while (now := time.monotonic()) < end:
            if now >= next_hello:
                self.hello()
                next_hello = now + 0.5
            self.sock.settimeout(max(0.01, min(0.1, end - now)))
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, ConnectionRefusedError):
                continue
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == kind and where(m):
                    return m
        return None

    def command_long(self, target: int, command: int, *params: float) -> Any | None:
        """Send a COMMAND_LONG and return its COMMAND_ACK (None if none within 2 s)."""
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.send(self.mav.command_long_encode(target, 1, command, 0, *p))
        return self.wait_for("COMMAND_ACK", 2.0, lambda m: m.command == command)

    def command_int(
        self, target: int, command: int, frame: int, params: list[float], x: int, y: int, z: float
    ) -> Any | None:
        p = [*params, 0, 0, 0, 0][:4]
        self.send(self.mav.command_int_encode(target, 1, frame, command, 0, 0, *p, x, y, z))
        return self.wait_for("COMMAND_ACK", 2.0, lambda m: m.command == command)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def mavlink_client() -> Iterator[Callable[[int], MavlinkClient]]:
    clients: list[MavlinkClient] = []

    def make(port: int) -> MavlinkClient:
        client = MavlinkClient(port)
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.close()


async def _wait_until(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.1) -> bool:
    """Poll ``predicate`` until true or ``timeout_s``; returns its last value."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        await asyncio.sleep(poll_s)
    return predicate()


@pytest.fixture
def wait_until() -> Callable[[Callable[[], bool], float], Awaitable[bool]]:
    """``await wait_until(predicate, timeout_s)``: poll until true; False on timeout."""
    return _wait_until
