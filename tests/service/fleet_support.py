"""Helpers of the fleet-coupled service tests: simulated vehicles, a fleet file, the full app.

* :func:`start_sims` -- fast simulated vehicles (40 m/s, 15 m/s climb) on loopback UDP, homes
  on a row ``spacing_m`` apart (wider than the missions' separation), in a background thread.
* :func:`write_fleet_file` -- the fleet file of those vehicles.
* :data:`FAST` -- :class:`FleetOptions` for them (2 s heartbeat timeout, short deadlines).
* :func:`running_app` -- ``async with running_app(settings) as (app, client)``: the production
  app (:func:`service.assembly.build_app`) with its lifespan, and an httpx client on it.
* :func:`uvicorn_server` -- the production app behind a real uvicorn on loopback.
* :func:`sampler` -- samples every vehicle's telemetry in the background (separation checks).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Callable, Sequence
from pathlib import Path
from typing import Any

import httpx
import uvicorn
from fastapi import FastAPI

from fleet.altitude import distance_3d_m, distance_m, offset_position
from fleet.fleetfile import dump_fleet
from fleet.health import HealthConfig
from fleet.sim import FAST_OVERRIDES, SimConfig, SimFleet, SimFleetThread, fleet_configs
from fleet.types import GeoPosition, HealthState, VehicleSpec
from service.assembly import build_app
from service.dispatch import DispatchConfig
from service.fleet_link import FleetLink, FleetOptions, link_of
from service.settings import Settings

FAST_SIM: dict[str, float] = dict(FAST_OVERRIDES)

FAST = FleetOptions(
    health=HealthConfig(heartbeat_timeout_s=2.0, heartbeat_late_s=1.4, poll_interval_s=0.1),
    dispatch=DispatchConfig(airspace_wait_s=15.0, first_command_wait_s=20.0, poll_s=0.05),
    connect_timeout_s=15.0,
    command_timeout_s=4.0,
    telemetry_period_s=0.5,
)


class Sims:
    """Running simulated vehicles (stop them with :meth:`stop`)."""

    def __init__(self, runner: SimFleetThread, fleet: SimFleet) -> None:
        self.runner = runner
        self.fleet = fleet

    def specs(self) -> list[VehicleSpec]:
        return [
            VehicleSpec(f"d{h.sysid}", h.url, h.autopilot, h.sysid, h.config.home)
            for h in self.fleet.handles
        ]

    def handle(self, vehicle_id: str) -> Any:
        return next(h for h in self.fleet.handles if f"d{h.sysid}" == vehicle_id)

    def ready(self) -> bool:
        now = time.monotonic()
        return all(h.vehicle.ekf_uses_gps(now) for h in self.fleet.handles)

    def stop(self) -> None:
        self.runner.stop()


#: The autopilots' own speeds and accelerations (the simulator's defaults), with only the
#: start-up shortened: for the tests that fly at real speeds over short distances.
REAL_SIM: dict[str, float] = {
    "gps_fix_delay_s": 0.3,
    "ekf_origin_delay_s": 0.6,
    "ekf_gps_delay_s": 1.0,
    "heartbeat_hz": 2.0,
    "auto_disarm_s": 60.0,
}


def start_sims(
    count: int,
    home: GeoPosition,
    *,
    autopilot: str = "mixed",
    spacing_m: float = 15.0,
    overrides: dict[str, float] | None = None,
) -> Sims:
    settings = FAST_SIM if overrides is None else overrides
    return start_sim_configs(fleet_configs(count, autopilot, home, spacing_m=spacing_m, **settings))


def start_sim_configs(configs: Sequence[SimConfig]) -> Sims:
    """Simulated vehicles of the given configurations (e.g. homes in a real city's streets)."""
    runner = SimFleetThread(configs)
    return Sims(runner, runner.start())


def write_fleet_file(path: Path, sims: Sims) -> Path:
    path.write_text(dump_fleet(sims.specs(), header="simulated vehicles of a test"))
    return path


def scenario_home(origin: tuple[float, float, float], east_m: float, north_m: float) -> GeoPosition:
    lat, lon, alt = origin
    return offset_position(GeoPosition(lat, lon, alt), north_m=north_m, east_m=east_m)


@contextlib.asynccontextmanager
async def running_app(
    settings: Settings, options: FleetOptions = FAST
) -> AsyncIterator[tuple[FastAPI, httpx.AsyncClient]]:
    app = build_app(settings, fleet_options=options)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(
            transport=transport, base_url="http://test", timeout=60.0
        ) as client:
            yield app, client


def with_fleet(settings: Settings, path: Path, sims: Sims) -> Settings:
    """``settings`` with a fleet file of ``sims`` written at ``path``."""
    return settings.model_copy(update={"fleet_file": write_fleet_file(path, sims)})


@contextlib.asynccontextmanager
async def fleet_app(
    settings: Settings, path: Path, sims: Sims
) -> AsyncIterator[tuple[httpx.AsyncClient, FleetLink]]:
    """The app on a fleet file of ``sims`` (at ``path``), once every vehicle is ready."""
    async with running_app(with_fleet(settings, path, sims)) as (app, client):
        fl = link(app)
        await wait_fleet_ready(fl, sims)
        yield client, fl


def at_guards(
    link: FleetLink, guards: dict[str, list[float]], *, within_m: float = 2.5, alt_m: float = 2.0
) -> bool:
    """Whether every vehicle is within ``within_m`` of its guard ``[lon, lat, alt AMSL]`` and
    ``alt_m`` of its altitude, by the fleet's telemetry."""
    for vid, (lon, lat, alt) in guards.items():
        pos = link.fleet.telemetry(vid)[vid].position
        if pos is None or distance_m(pos.lat, pos.lon, lat, lon) > within_m:
            return False
        if abs(pos.alt_amsl_m - alt) > alt_m:
            return False
    return True


async def wait_until(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        await asyncio.sleep(poll_s)
    return predicate()


async def wait_fleet_ready(link: FleetLink, sims: Sims, timeout_s: float = 20.0) -> None:
    """Every vehicle connected with a position and home, and every simulated EKF ready."""

    def ready() -> bool:
        telemetry = link.fleet.telemetry()
        return sims.ready() and all(
            link.fleet.health(v) is HealthState.CONNECTED
            and t.position is not None
            and t.home is not None
            for v, t in telemetry.items()
        )

    assert await wait_until(ready, timeout_s), {
        v: link.fleet.health_reason(v) for v in link.fleet.vehicle_ids
    }


def link(app: FastAPI) -> FleetLink:
    return link_of(app)


class Sampler:
    """Samples the simulated vehicles' true positions at ``hz`` (the simulator's own state)."""

    def __init__(self, sims: Sims, hz: float = 20.0) -> None:
        self.sims = sims
        self.period = 1.0 / hz
        self.samples: list[dict[str, tuple[GeoPosition, bool]]] = []
        self._task: asyncio.Task[None] | None = None

    def _snapshot(self) -> dict[str, tuple[GeoPosition, bool]]:
        out: dict[str, tuple[GeoPosition, bool]] = {}
        for h in self.sims.fleet.handles:
            v = h.vehicle
            out[f"d{h.sysid}"] = (v.position(), v.in_air)
        return out

    async def _run(self) -> None:
        while True:
            self.samples.append(self._snapshot())
            await asyncio.sleep(self.period)

    def start(self) -> Sampler:
        self._task = asyncio.get_running_loop().create_task(self._run())
        return self

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    def closest_pair(
        self, *, min_height_m: float = 0.0, ground_amsl_m: float = 0.0
    ) -> tuple[float, str, str, int]:
        """Least 3-D distance between two airborne vehicles over every sample."""
        best = (math.inf, "", "", -1)
        for k, sample in enumerate(self.samples):
            flying = [
                (vid, pos)
                for vid, (pos, air) in sample.items()
                if air and pos.alt_amsl_m - ground_amsl_m >= min_height_m
            ]
            for i in range(len(flying)):
                for j in range(i + 1, len(flying)):
                    d = distance_3d_m(flying[i][1], flying[j][1])
                    if d < best[0]:
                        best = (d, flying[i][0], flying[j][0], k)
        return best


@contextlib.asynccontextmanager
async def uvicorn_server(settings: Settings) -> AsyncIterator[str]:
    """The production app behind a real uvicorn on a free loopback port; yields its URL."""
    app = build_app(settings, fleet_options=FAST)
    config = uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="on")
    server = uvicorn.Server(config)
    task = asyncio.get_running_loop().create_task(server.serve())
    try:
        assert await wait_until(lambda: server.started, 30.0), "uvicorn did not start"
        port = server.servers[0].sockets[0].getsockname()[1]
        yield f"127.0.0.1:{port}"
    finally:
        server.should_exit = True
        await asyncio.wait_for(task, 30.0)
