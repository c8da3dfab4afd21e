"""Start N simulated vehicles in one process: on the caller's asyncio loop or in a thread.

One ticker steps every vehicle at ``physics_hz`` (20 Hz by default) and sends the streams that
are due, so 24 vehicles cost a few per cent of one core.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

from fleet.sim.faults import Faults
from fleet.sim.protocol import VehicleLink, open_socket
from fleet.sim.vehicle import EARTH_RADIUS_M, SimConfig, SimVehicle
from fleet.types import Autopilot, GeoPosition

log = logging.getLogger(__name__)


@dataclass
class SimHandle:
    """One running simulated vehicle: its state, its faults and its URL."""

    link: VehicleLink

    @property
    def vehicle(self) -> SimVehicle:
        return self.link.vehicle

    @property
    def faults(self) -> Faults:
        return self.link.faults

    @property
    def config(self) -> SimConfig:
        return self.link.vehicle.config

    @property
    def sysid(self) -> int:
        return self.link.vehicle.sysid

    @property
    def autopilot(self) -> Autopilot:
        return self.link.vehicle.config.autopilot

    @property
    def port(self) -> int:
        return self.link.port

    @property
    def url(self) -> str:
        return self.link.url

    # Fault injection (callable from any thread).
    def cut_link(self) -> None:
        self.faults.link_cut = True

    def restore_link(self) -> None:
        self.faults.link_cut = False

    def set_packet_loss(self, fraction: float) -> None:
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"fraction must be in [0, 1], got {fraction}")
        self.faults.packet_loss = fraction

    def set_battery(self, percent: float) -> None:
        self.vehicle.battery_percent = max(0.0, min(100.0, percent))

    def swap_battery(self, power_cycle_s: float = 1.0) -> bool:
        """Put in a fresh battery: only a vehicle on the ground and disarmed takes one (False
        otherwise, the battery unchanged). Pulling the battery powers the autopilot down: it is
        silent ``power_cycle_s`` and comes back as after a reboot (start-up delays, streams
        to request again); 0 is a hot swap (a second battery or a tether kept it powered)."""
        if power_cycle_s < 0:
            raise ValueError(f"power_cycle_s must be >= 0, got {power_cycle_s}")
        with self.link.lock:
            swapped = self.vehicle.swap_battery()
        if swapped and power_cycle_s > 0:
            self.link.reboot(power_cycle_s)
        return swapped

    @property
    def battery_failsafes(self) -> list[str]:
        """The autopilot's battery failsafe levels reached so far (``low``, ``critical``,
        ``emergency``), across swaps: a benchmark's proof that none ever triggered."""
        return list(self.vehicle.battery.triggered)

    def reboot(self, duration_s: float = 1.0) -> None:
        self.link.reboot(duration_s)

    # Someone else flies the vehicle (callable from any thread): see SimVehicle.take_over. The
    # change shows in the next HEARTBEAT, at once on ArduCopter, at its rate on PX4, as on the
    # real ones.
    def take_over(self, mode: str, text: str = "") -> None:
        """A pilot's mode switch or another ground station's mode change."""
        with self.link.lock:
            self.vehicle.take_over(mode, text)
            self.link.announce_mode()

    def rc_override(self) -> None:
        with self.link.lock:
            self.vehicle.rc_override()
            self.link.announce_mode()

    def failsafe(self, kind: str) -> None:
        with self.link.lock:
            self.vehicle.failsafe(kind)
            self.link.announce_mode()


def _factory(link: VehicleLink) -> Callable[[], VehicleLink]:
    return lambda: link


class SimFleet:
    """Simulated vehicles on loopback UDP ports, stepped by one ticker on an asyncio loop."""

    def __init__(
        self,
        configs: Sequence[SimConfig],
        *,
        base_port: int = 0,
        physics_hz: float = 20.0,
        host: str = "127.0.0.1",
    ) -> None:
        if not configs:
            raise ValueError("configs must not be empty")
        sysids = [c.sysid for c in configs]
        if base_port and not 1024 <= base_port <= 65535 - len(configs):
            raise ValueError(f"base_port must be in [1024, {65535 - len(configs)}] or 0")
        if physics_hz <= 0 or physics_hz > 100:
            raise ValueError(f"physics_hz must be in (0, 100], got {physics_hz}")
        # Equal sysids are allowed on purpose: the duplicate-sysid tests need them.
        del sysids
        self._configs = list(configs)
        self._base_port = base_port
        self._physics_hz = physics_hz
        self._host = host
        self.handles: list[SimHandle] = []
        self._ticker: asyncio.Task[None] | None = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        now = time.monotonic()
        try:
            for i, cfg in enumerate(self._configs):
                vehicle = SimVehicle(cfg, boot_s=now)
                link = VehicleLink(vehicle, Faults(seed=cfg.sysid * 7919 + i))
                port = self._base_port + i if self._base_port else 0
                link.sock = open_socket(self._host, port)
                try:
                    await loop.create_datagram_endpoint(_factory(link), sock=link.sock)
                except BaseException:
                    link.sock.close()
                    raise
                self.handles.append(SimHandle(link))
        except BaseException:
            self._close_transports()
            raise
        self._ticker = asyncio.create_task(self._tick_forever(), name="sim-fleet-ticker")

    async def _tick_forever(self) -> None:
        period = 1.0 / self._physics_hz
        while True:
            now = time.monotonic()
            for handle in self.handles:
                try:
                    handle.link.tick(now)
                except Exception:
                    log.exception("sysid %d: tick failed", handle.sysid)
            await asyncio.sleep(max(0.0, period - (time.monotonic() - now)))

    async def stop(self) -> None:
        if self._ticker is not None:
            self._ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._ticker
            self._ticker = None
        self._close_transports()

    def _close_transports(self) -> None:
        for handle in self.handles:
            if handle.link.transport is not None:
                handle.link.transport.close()

    async def __aenter__(self) -> SimFleet:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    def __getitem__(self, index: int) -> SimHandle:
        return self.handles[index]

    def __len__(self) -> int:
        return len(self.handles)

    @property
    def urls(self) -> list[str]:
        return [h.url for h in self.handles]


class SimFleetThread:
    """A :class:`SimFleet` on its own event loop in a daemon thread (sync or async callers)."""

    def __init__(self, configs: Sequence[SimConfig], **kwargs: float | int | str) -> None:
        self._fleet = SimFleet(configs, **kwargs)  # type: ignore[arg-type]
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._run, name="sim-fleet", daemon=True)
        self._started = threading.Event()
        self._error: BaseException | None = None

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._fleet.start())
        except BaseException as exc:
            self._error = exc
            self._started.set()
            return
        self._started.set()
        self._loop.run_forever()
        self._loop.run_until_complete(self._fleet.stop())
        self._loop.close()

    def start(self, timeout_s: float = 10.0) -> SimFleet:
        self._thread.start()
        if not self._started.wait(timeout_s):
            raise TimeoutError("simulated fleet did not start")
        if self._error is not None:
            self._thread.join(timeout_s)
            raise self._error
        return self._fleet

    def stop(self, timeout_s: float = 10.0) -> None:
        if self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout_s)

    def call(self, fn: object) -> None:
        """Run ``fn()`` on the simulator's loop (for state changes that must not race a tick)."""
        self._loop.call_soon_threadsafe(fn)  # type: ignore[arg-type]


@contextmanager
def running_fleet(configs: Sequence[SimConfig], **kwargs: float | int | str) -> Iterator[SimFleet]:
    """``with running_fleet(configs) as fleet:`` — vehicles run in a thread until the block ends."""
    runner = SimFleetThread(configs, **kwargs)
    fleet = runner.start()
    try:
        yield fleet
    finally:
        runner.stop()


# Vehicles fast enough for tests and benchmarks to take seconds, still plausible for MAVSDK:
# 40 m/s with no acceleration limit, quick climbs and yaw, ArduPilot start-up (GPS/EKF) in
# about a second, 2 Hz beats. Without it a simulated vehicle flies at its autopilot's defaults.
FAST_OVERRIDES: dict[str, float] = {
    "max_speed_m_s": 40.0,
    "climb_rate_m_s": 15.0,
    "descent_rate_m_s": 12.0,
    "takeoff_rate_m_s": 15.0,
    "accel_m_s2": math.inf,
    "accel_z_m_s2": math.inf,
    "rtl_alt_m": 30.0,
    "yaw_rate_deg_s": 360.0,
    "gps_fix_delay_s": 0.3,
    "ekf_origin_delay_s": 0.6,
    "ekf_gps_delay_s": 1.0,
    "heartbeat_hz": 2.0,
    "auto_disarm_s": 60.0,
}


def fleet_configs(
    count: int,
    autopilot: str,
    home: GeoPosition,
    *,
    first_sysid: int = 1,
    spacing_m: float = 5.0,
    **overrides: float,
) -> list[SimConfig]:
    """``count`` vehicles on a row east of ``home``, ``spacing_m`` apart.

    ``autopilot`` is ``px4``, ``ardupilot`` or ``mixed`` (PX4 first half, ArduPilot second).
    ``overrides`` are :class:`SimConfig` fields (speeds, start-up delays ...).
    """
    if count < 1 or first_sysid + count - 1 > 254:
        raise ValueError(f"count must be in [1, {255 - first_sysid}], got {count}")
    if autopilot not in ("px4", "ardupilot", "mixed"):
        raise ValueError(f"autopilot must be px4, ardupilot or mixed, got {autopilot!r}")
    configs = []
    for i in range(count):
        if autopilot == "mixed":
            kind = Autopilot.PX4 if i < (count + 1) // 2 else Autopilot.ARDUPILOT
        else:
            kind = Autopilot(autopilot)
        east = i * spacing_m
        lon = home.lon + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(home.lat))))
        configs.append(
            SimConfig(
                sysid=first_sysid + i,
                autopilot=kind,
                home=GeoPosition(home.lat, lon, home.alt_amsl_m),
                **overrides,  # type: ignore[arg-type]
            )
        )
    return configs
