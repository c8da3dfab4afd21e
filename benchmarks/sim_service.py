"""The production app on simulated vehicles, in this process, for the service benchmarks.

:func:`service_on_sims` starts the simulated fleet (in its own thread), writes its fleet file,
builds the app (:func:`service.assembly.build_app`: SQLite on a temporary file, the planner,
the dispatcher, MAVSDK over loopback UDP) with bench-friendly fleet options, waits until every
vehicle is connected with a position, and yields an ASGI httpx client, the fleet link, the
simulated fleet and the operator's headers.

:func:`real_speed_configs` is the fleet of the service benchmarks that fly at the real
autopilots' default speeds, run ``speedup`` times faster than life (:func:`scale_to_speedup`).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import tempfile
import time
from collections.abc import AsyncIterator, Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import httpx
from pydantic import SecretStr

from fleet.fleetfile import dump_fleet
from fleet.health import HealthConfig
from fleet.manager import Fleet
from fleet.sim import SimConfig, SimFleet, SimFleetThread
from fleet.types import Autopilot, GeoPosition, HealthState, VehicleSpec
from service.assembly import build_app
from service.dispatch import DispatchConfig
from service.fleet_link import FleetLink, FleetOptions, link_of
from service.settings import Settings

__all__ = [
    "real_speed_configs",
    "scale_speeds",
    "scale_to_speedup",
    "scaled_fleet_options",
    "service_on_sims",
    "wait",
]

OPERATOR = "bench-operator-7d1c2b9e8f4a6c3d"
HEADERS = {"Authorization": f"Bearer {OPERATOR}"}


async def wait(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.02) -> bool:
    """Poll ``predicate`` until true (False after ``timeout_s``)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        await asyncio.sleep(poll_s)
    return bool(predicate())


def scale_speeds(config: SimConfig, factor: float) -> None:
    """``config``'s speeds ``factor`` times, its accelerations ``factor**2`` (in place)."""
    for name in ("max_speed_m_s", "climb_rate_m_s", "descent_rate_m_s", "takeoff_rate_m_s"):
        setattr(config, name, getattr(config, name) * factor)
    for name in ("accel_m_s2", "accel_z_m_s2"):
        setattr(config, name, getattr(config, name) * factor * factor)


def scale_to_speedup(config: SimConfig, speedup: float) -> SimConfig:
    """``config`` (in place, and returned) flown ``speedup`` times faster than life: speeds and
    the yaw rate x X, accelerations x X^2 -- the same trajectories in 1/X of the time -- as
    :mod:`benchmarks.real_speeds` flies them, and the battery drains X times faster (its
    endurance and the autopilots' battery timers / X: the same percentages at the same points
    of the flight); the ArduPilot start-up delays, the heartbeat and the auto-disarm are the
    bench's (they shape no flight, only how soon it starts)."""
    x = speedup
    scale_speeds(config, x)
    config.yaw_rate_deg_s = (config.yaw_rate_deg_s or 60.0) * x
    config.battery_time_scale = x
    config.gps_fix_delay_s = config.ekf_origin_delay_s = config.ekf_gps_delay_s = 0.5
    config.heartbeat_hz = 2.0
    config.auto_disarm_s = 120.0
    return config


def real_speed_configs(homes: Sequence[GeoPosition], speedup: float) -> list[SimConfig]:
    """A mixed fleet at the autopilots' default speeds, one vehicle per home (sysid 1..n, PX4
    first half, ArduCopter second, as :func:`fleet.sim.fleet_configs`), scaled by
    :func:`scale_to_speedup`."""
    half = (len(homes) + 1) // 2
    return [
        scale_to_speedup(
            SimConfig(
                sysid=i + 1,
                autopilot=Autopilot.PX4 if i < half else Autopilot.ARDUPILOT,
                home=home,
            ),
            speedup,
        )
        for i, home in enumerate(homes)
    ]


#: The fleet options of a benchmark's service: quick health checks, short waits.
BENCH_OPTIONS = FleetOptions(
    health=HealthConfig(heartbeat_timeout_s=2.0, heartbeat_late_s=1.4, poll_interval_s=0.1),
    dispatch=DispatchConfig(airspace_wait_s=15.0, poll_s=0.05),
    connect_timeout_s=20.0,
    command_timeout_s=4.0,
)


#: The dispatch durations that are seconds of flight (another vehicle moving out of the way,
#: an autopilot settling before a new arming): a run ``X`` times faster than life waits
#: ``1/X`` of them. Not the motion deadline's margin and the stall time: they allow for
#: telemetry and the loop, which keep their wall-clock rates at any speed-up (scaled to
#: 0.7 s and 1.3 s at 15x, pilots failed vehicles hovering at their guards and flights home
#: -- 12.9 min of the 3-hour event with a guard unheld, 7 landings under the reserve). The
#: camera's look on the way is one per seconds of flight too (the yaw rates are scaled).
FLIGHT_DURATIONS = ("airspace_wait_s", "launch_retry_s", "transit_watch_s")


def scaled_fleet_options(speedup: float) -> FleetOptions:
    """:data:`BENCH_OPTIONS` with the dispatcher's life defaults of :data:`FLIGHT_DURATIONS`
    divided by ``speedup`` (the first-command wait and the polling are the service's, not the
    flight's, and stay)."""
    life = DispatchConfig()
    scaled = {n: getattr(life, n) / speedup for n in FLIGHT_DURATIONS}
    return dataclasses.replace(
        BENCH_OPTIONS, dispatch=dataclasses.replace(BENCH_OPTIONS.dispatch, **scaled)
    )


def sims_settings(
    tmp: Path,
    sims: SimFleet,
    tokens: str,
    db_name: str = "bench.db",
    overrides: Mapping[str, Any] | None = None,
) -> Settings:
    """Settings of a service on ``sims``: their fleet file and a database in ``tmp``, and
    ``overrides`` (other :class:`Settings` fields, validated as the environment's would be)."""
    specs = [
        VehicleSpec(f"d{h.sysid}", h.url, h.autopilot, h.sysid, h.config.home) for h in sims.handles
    ]
    fleet_file = tmp / "fleet.toml"
    fleet_file.write_text(dump_fleet(specs))
    return Settings(
        db_path=tmp / db_name,
        fleet_file=fleet_file,
        tokens=SecretStr(tokens),
        **dict(overrides or {}),
    )


def sims_ready(sims: SimFleet, fleet: Fleet) -> bool:
    """Every simulated EKF uses GPS and every vehicle is connected with a position."""
    now = time.monotonic()
    return all(h.vehicle.ekf_uses_gps(now) for h in sims.handles) and all(
        fleet.health(v) is HealthState.CONNECTED and t.position is not None
        for v, t in fleet.telemetry().items()
    )


@contextlib.asynccontextmanager
async def service_on_sims(
    configs: Sequence[SimConfig],
    settings: Mapping[str, Any] | None = None,
    options: FleetOptions | None = None,
) -> AsyncIterator[tuple[httpx.AsyncClient, FleetLink, SimFleet, dict[str, str]]]:
    """The app on ``configs``' simulated fleet (module docstring); ``settings`` overrides
    :class:`Settings` fields (a benchmark's relief timings scaled to its speed-up), ``options``
    the fleet options (:data:`BENCH_OPTIONS`)."""
    runner = SimFleetThread(configs)
    sims = runner.start()
    try:
        with tempfile.TemporaryDirectory(prefix="pg-bench-") as tmp:
            settings_ = sims_settings(Path(tmp), sims, f"{OPERATOR}:operator", overrides=settings)
            app = build_app(settings_, fleet_options=options or BENCH_OPTIONS)
            async with app.router.lifespan_context(app):
                link = link_of(app)
                fleet = link.fleet
                if not await wait(lambda: sims_ready(sims, fleet), 30.0):
                    raise RuntimeError("the simulated fleet did not come up")
                transport = httpx.ASGITransport(app=app)
                async with httpx.AsyncClient(
                    transport=transport, base_url="http://bench", timeout=60.0
                ) as client:
                    yield client, link, sims, dict(HEADERS)
    finally:
        runner.stop()
