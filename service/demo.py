"""``paradeguard demo``: the whole system in one command, on loopback.

What it does, in order:

1. starts ``--vehicles`` simulated MAVLink vehicles (:mod:`fleet.sim`, in a thread of this
   process, on free loopback UDP ports), on a grid of homes in the scenario's free space
   near the start of the parade route;
2. writes their fleet file and a tokens file with a fresh operator and observer token
   (:func:`secrets.token_hex`) into ``--dir`` (default ``./.demo/``);
3. runs the service (:func:`service.assembly.build_app` on uvicorn) on ``--host``/``--port``
   (the next free port when it is taken; ``0`` = any free port) with a fresh SQLite database;
4. prints the dashboard URL, the tokens and a link that signs the dashboard in as operator
   (``/#token=...``: the fragment never reaches the server), waits for the fleet, creates the
   scenario's mission (``auto_dispatch``) over HTTP, and plays the parade: one route update every
   ``step length / (1 m/s x --speedup)`` seconds -- a parade walks at about 1 m/s, so the
   report's ~47 m steps come every ~4.7 s at the default speed-up of 10;
5. after the last step it **loops** (the parade starts again from its first step, ``seq``
   keeps counting up) unless ``--once`` (then the vehicles hold at their last guards until
   Ctrl-C) or ``--no-serve-forever`` (then it lands and stops once they have arrived);
6. on Ctrl-C / SIGTERM (or after ``--duration``): stops feeding, commands ``land`` to every
   vehicle through the API (written to the command log), waits up to ``--land-timeout``
   seconds for them to touch down, stops uvicorn (the lifespan closes the fleet and the
   database), stops the simulator and prints what the database holds. A second Ctrl-C skips
   the wait for touch-down.

The simulated vehicles' speeds scale with ``--speedup`` from life-like values (5 m/s
horizontal, 2 m/s climb, 1.5 m/s descent), capped at what the simulator is tested with
(40, 15 and 12 m/s); the ArduPilot flavour's GPS/EKF start-up delays (10/20/40 s) shrink by
the same factor.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import os
import secrets
import signal
import socket
import sqlite3
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from fleet.fleetfile import dump_fleet
from fleet.health import HealthConfig
from fleet.sim import SimConfig, SimFleet, SimFleetThread
from fleet.types import Autopilot, GeoPosition, VehicleSpec
from planner.scenarios import SCENARIOS, ParadeScenario, get_scenario

logger = logging.getLogger(__name__)

#: Where the demo keeps its files unless ``--dir`` says otherwise.
DEFAULT_DIR = Path(".demo")
DB_NAME = "paradeguard.sqlite"

#: Walking pace of the parade in life, m/s: sets the time between two route updates.
PARADE_SPEED_M_S = 1.0
#: Life-like simulated vehicle rates (m/s, deg/s), multiplied by the speed-up ...
LIFE_RATES: dict[str, float] = {
    "max_speed_m_s": 5.0,
    "climb_rate_m_s": 2.0,
    "descent_rate_m_s": 1.5,
    "takeoff_rate_m_s": 1.5,
    "yaw_rate_deg_s": 45.0,
}
#: Accelerations (PX4's MPC_ACC_HOR, MPC_ACC_DOWN_MAX), m/s^2: time runs X times faster, so
#: they scale with X squared, up to the caps below.
LIFE_ACCELS: dict[str, float] = {"accel_m_s2": 3.0, "accel_z_m_s2": 3.0}
#: ... up to these caps (the rates the fleet and service tests fly the simulator at).
RATE_CAPS: dict[str, float] = {
    "max_speed_m_s": 40.0,
    "climb_rate_m_s": 15.0,
    "descent_rate_m_s": 12.0,
    "takeoff_rate_m_s": 15.0,
    "yaw_rate_deg_s": 360.0,
    "accel_m_s2": 100.0,
    "accel_z_m_s2": 100.0,
}
#: Battery drain while flying, %/s: a battery lasts ~2.8 h of wall-clock demo.
DEMO_DRAIN_PCT_S = 0.01
#: Distance between two vehicles' homes, m (more than the missions' 10 m separation).
HOME_SPACING_M = 15.0
#: Camera altitude above ground of the demo's missions, m.
CAMERA_ALT_M = 30.0


#: The planner's synthetic cities, and a real one read from OpenStreetMap.
SCENARIO_NAMES = (*sorted(SCENARIOS), "munich")


def demo_scenario(name: str) -> ParadeScenario:
    """The scenario called ``name`` (one of :data:`SCENARIO_NAMES`)."""
    if name == "munich":
        from service.munich import munich_scenario

        return munich_scenario()
    return get_scenario(name)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``demo`` sub-command's flags."""
    parser.add_argument("--vehicles", type=int, default=6, help="simulated vehicles (1-24)")
    parser.add_argument(
        "--autopilot",
        choices=("px4", "ardupilot", "mixed"),
        default="mixed",
        help="flavour; mixed = PX4 first half, ArduPilot second half (default)",
    )
    parser.add_argument(
        "--scenario",
        choices=SCENARIO_NAMES,
        default="report",
        help="report = the report's study (10 blocks, 37 steps); rotated = a street grid "
        "rotated 27 deg with concave blocks (25 steps); munich = a 2.7 km procession through "
        "Munich's Altstadt, OpenStreetMap (1,360 buildings, 70 steps)",
    )
    parser.add_argument(
        "--speedup",
        type=float,
        default=10.0,
        help="times faster than life: parade at 1 m/s x this, vehicles 5 m/s x this "
        "(capped at 40 m/s); default 10 = one route update every ~4.7 s (report)",
    )
    parser.add_argument(
        "--steps", type=int, default=None, help="play only the first N steps of the parade"
    )
    parser.add_argument("--robots", type=int, default=None, help="guards S (default: vehicles)")
    parser.add_argument("--candidates", type=int, default=1024, help="candidate positions n (1024)")
    parser.add_argument("--host", default="127.0.0.1", help="listen address (127.0.0.1)")
    parser.add_argument(
        "--port", type=int, default=8000, help="first port to try (8000; 0 = any free port)"
    )
    parser.add_argument(
        "--dir",
        type=Path,
        default=DEFAULT_DIR,
        help="where the fleet file, tokens file and database go (./.demo)",
    )
    parser.add_argument(
        "--db",
        type=Path,
        default=None,
        help=f"SQLite database (default DIR/{DB_NAME}, replaced at every start; a file "
        "given here must not exist yet)",
    )
    parser.add_argument(
        "--once", action="store_true", help="play the parade once, then hold until Ctrl-C"
    )
    parser.add_argument(
        "--no-serve-forever",
        dest="serve_forever",
        action="store_false",
        help="play the parade once, land and stop when the vehicles have arrived",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=math.inf,
        help="land and stop after this many seconds (default: until Ctrl-C)",
    )
    parser.add_argument(
        "--land-timeout",
        type=float,
        default=30.0,
        help="seconds to wait for touch-down when stopping (30)",
    )
    parser.add_argument(
        "--log-level",
        default="warning",
        choices=["critical", "error", "warning", "info", "debug"],
        help="log level of the service and uvicorn (warning)",
    )


# -- pure helpers ---------------------------------------------------------------------------


def step_interval_s(scenario: ParadeScenario, speedup: float) -> float:
    """Seconds between two route updates: the median head advance over the parade's pace."""
    advance = np.diff(np.asarray(scenario.head_m, dtype=np.float64))
    moving = advance[advance > 1e-6]
    step_m = float(np.median(moving)) if moving.size else 10.0
    return step_m / (PARADE_SPEED_M_S * speedup)


def scaled_rates(speedup: float) -> dict[str, float]:
    """The simulated vehicles' rates for ``speedup`` (life-like x speed-up, capped)."""
    rates = {name: min(RATE_CAPS[name], LIFE_RATES[name] * speedup) for name in LIFE_RATES}
    for name, life in LIFE_ACCELS.items():
        rates[name] = min(RATE_CAPS[name], life * speedup * speedup)
    return rates


def home_points_enu(
    scenario: ParadeScenario, count: int, spacing_m: float = HOME_SPACING_M
) -> np.ndarray[Any, np.dtype[np.float64]]:
    """``(count, 2)`` ENU homes: grid points ``spacing_m`` apart in the free space, nearest
    the route's start.

    Free space: inside the geofence (or the bounds) by 5 m, at least clearance + 5 m from
    every footprint and 20 m from the whole route (vehicles do not start in the crowd), its
    largest connected part.

    Raises
    ------
    ValueError
        Fewer than ``count`` such points exist.
    """
    import shapely
    from shapely.geometry import LineString, Polygon, box

    x0, y0, x1, y1 = scenario.bounds
    area = Polygon(scenario.geofence) if scenario.geofence is not None else box(x0, y0, x1, y1)
    footprints = shapely.union_all([Polygon(b.footprint) for b in scenario.buildings])
    free = area.buffer(-5.0).difference(footprints.buffer(10.0))
    free = free.difference(LineString(scenario.route).buffer(20.0))
    # one connected open area: in a real city, a courtyard walled in by buildings of unknown
    # height is no place to start from
    parts = list(shapely.get_parts(free))
    if parts:
        free = max(parts, key=lambda p: p.area)
    xs = np.arange(x0, x1 + 1e-9, spacing_m)
    ys = np.arange(y0, y1 + 1e-9, spacing_m)
    grid = np.array([(x, y) for y in ys for x in xs], dtype=np.float64)
    inside = shapely.contains_xy(free, grid[:, 0], grid[:, 1])
    points = grid[inside]
    if len(points) < count:
        raise ValueError(f"only {len(points)} free home positions for {count} vehicles")
    start = np.asarray(scenario.route[0], dtype=np.float64)
    order = np.argsort(np.linalg.norm(points - start, axis=1), kind="stable")
    return np.asarray(points[order[:count]])


def sim_configs(
    scenario: ParadeScenario, count: int, autopilot: str, speedup: float
) -> list[SimConfig]:
    """``count`` simulated vehicles (sysid 1..count) at :func:`home_points_enu`."""
    from service.scenario_geojson import scenario_frame

    if not 1 <= count <= 24:
        raise ValueError(f"--vehicles must be in [1, 24], got {count}")
    frame = scenario_frame(scenario)
    ground = scenario.geodetic_origin[2]
    lonlat = frame.to_lonlat(home_points_enu(scenario, count))
    rates = scaled_rates(speedup)
    configs = []
    for i, (lon, lat) in enumerate(lonlat.tolist()):
        if autopilot == "mixed":
            kind = Autopilot.PX4 if i < (count + 1) // 2 else Autopilot.ARDUPILOT
        else:
            kind = Autopilot(autopilot)
        ardu = kind is Autopilot.ARDUPILOT
        configs.append(
            SimConfig(
                sysid=i + 1,
                autopilot=kind,
                home=GeoPosition(lat, lon, ground),
                heartbeat_hz=2.0,
                auto_disarm_s=60.0,
                battery_drain_pct_s_flying=DEMO_DRAIN_PCT_S,
                gps_fix_delay_s=10.0 / speedup if ardu else 0.0,
                ekf_origin_delay_s=20.0 / speedup if ardu else 0.0,
                ekf_gps_delay_s=40.0 / speedup if ardu else 0.0,
                max_speed_m_s=rates["max_speed_m_s"],
                climb_rate_m_s=rates["climb_rate_m_s"],
                descent_rate_m_s=rates["descent_rate_m_s"],
                takeoff_rate_m_s=rates["takeoff_rate_m_s"],
                accel_m_s2=rates["accel_m_s2"],
                accel_z_m_s2=rates["accel_z_m_s2"],
                yaw_rate_deg_s=rates["yaw_rate_deg_s"],
            )
        )
    return configs


def write_tokens(path: Path) -> tuple[str, str]:
    """A new tokens file (mode 0600) with a random operator and observer token."""
    operator, observer = secrets.token_hex(16), secrets.token_hex(16)
    text = (
        "# paradeguard demo tokens (new at every start)\n"
        f"{operator} operator\n"
        f"{observer} observer\n"
    )
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as handle:
        handle.write(text)
    return operator, observer


def bind_socket(host: str, port: int, tries: int = 20) -> socket.socket:
    """A TCP socket bound to ``port`` or the next free one of ``tries`` (``0``: any)."""
    candidates = [0] if port == 0 else range(port, min(port + tries, 65_536))
    last: OSError | None = None
    for candidate in candidates:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, candidate))
        except OSError as exc:
            sock.close()
            last = exc
            continue
        return sock
    raise OSError(f"no free port in {port}..{port + tries - 1} on {host}: {last}")


def db_summary(path: Path) -> dict[str, int]:
    """Rows per table of a closed database, read-only (proves the file is intact)."""
    conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        if conn.execute("PRAGMA integrity_check").fetchone()[0] != "ok":
            raise sqlite3.DatabaseError(f"{path}: integrity check failed")
        tables = ("missions", "route_updates", "plans", "commands")
        return {t: int(conn.execute(f"SELECT COUNT(*) FROM {t}").fetchone()[0]) for t in tables}
    finally:
        conn.close()


# -- running --------------------------------------------------------------------------------


@dataclass
class DemoPaths:
    directory: Path
    db: Path
    fleet: Path
    tokens: Path


def _paths(args: argparse.Namespace) -> DemoPaths:
    directory = Path(args.dir)
    db = Path(args.db) if args.db is not None else directory / DB_NAME
    return DemoPaths(directory, db, directory / "fleet.toml", directory / "tokens.txt")


def _remove_db(path: Path) -> None:
    for suffix in ("", "-wal", "-shm"):
        with contextlib.suppress(FileNotFoundError):
            Path(f"{path}{suffix}").unlink()


def _say(text: str = "") -> None:
    print(text, flush=True)


class _Server:
    """uvicorn's Server without its own signal handling (the demo handles the signals)."""

    def __init__(self, app: Any, log_level: str) -> None:
        import uvicorn

        class Quiet(uvicorn.Server):
            @contextlib.contextmanager
            def capture_signals(self) -> Iterator[None]:
                yield

        from service.log_redaction import uvicorn_log_config

        config = uvicorn.Config(
            app,
            log_level=log_level,
            access_log=False,
            log_config=uvicorn_log_config(),
            lifespan="on",
            timeout_graceful_shutdown=5,
        )
        self.server = Quiet(config)


class Demo:
    """One run of the demo (see the module docstring); :meth:`run` returns the exit code."""

    def __init__(self, args: argparse.Namespace, scenario: ParadeScenario) -> None:
        self.args = args
        self.scenario = scenario
        self.paths = _paths(args)
        self.vehicle_ids = [f"d{i}" for i in range(1, args.vehicles + 1)]
        self.robots = args.robots or args.vehicles
        self.stop = asyncio.Event()
        self.signals = 0
        self.interval_s = step_interval_s(scenario, args.speedup)
        self.steps = list(range(scenario.steps if args.steps is None else args.steps))
        self.mission_id: int | None = None
        self.operator = ""
        self.last_plan: dict[str, Any] | None = None

    def _on_signal(self, sig: signal.Signals) -> None:
        self.signals += 1
        if self.signals == 1:
            _say(f"\n{sig.name}: stopping (landing the vehicles; {sig.name} again to hurry)")
        elif self.signals == 2:
            _say(f"{sig.name} again: not waiting for the vehicles to touch down")
        self.stop.set()

    async def run(self) -> int:
        import httpx

        from service.assembly import build_app
        from service.dispatch.config import DispatchConfig
        from service.fleet_link import FleetOptions
        from service.settings import Settings

        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self._on_signal, sig)
        args, paths = self.args, self.paths
        paths.directory.mkdir(parents=True, exist_ok=True)
        _remove_db(paths.db)
        configs = sim_configs(self.scenario, args.vehicles, args.autopilot, args.speedup)
        runner = SimFleetThread(configs)
        sims = await asyncio.to_thread(runner.start)
        server_task: asyncio.Task[None] | None = None
        server: Any = None
        code = 0
        try:
            specs = [
                VehicleSpec(f"d{h.sysid}", h.url, h.autopilot, h.sysid, h.config.home)
                for h in sims.handles
            ]
            paths.fleet.write_text(
                dump_fleet(specs, header="simulated vehicles of 'paradeguard demo'"),
                encoding="utf-8",
            )
            self.operator, observer = write_tokens(paths.tokens)
            settings = Settings(db_path=paths.db, fleet_file=paths.fleet, tokens_file=paths.tokens)
            options = FleetOptions(
                health=HealthConfig(heartbeat_timeout_s=3.0, heartbeat_late_s=1.5),
                dispatch=DispatchConfig(airspace_wait_s=20.0, first_command_wait_s=10.0),
                connect_timeout_s=20.0,
                command_timeout_s=4.0,
            )
            app = build_app(settings, fleet_options=options)
            sock = bind_socket(args.host, args.port)
            port = sock.getsockname()[1]
            server = _Server(app, args.log_level).server
            server_task = loop.create_task(server.serve(sockets=[sock]))
            while not server.started:
                if server_task.done() or self.stop.is_set():
                    break
                await asyncio.sleep(0.05)
            if not server.started:
                _say("paradeguard demo: the service did not start (see the log above)")
                return 1
            base = f"http://{args.host}:{port}"
            self._banner(base, observer)
            headers = {"Authorization": f"Bearer {self.operator}"}
            async with httpx.AsyncClient(base_url=base, headers=headers, timeout=60.0) as client:
                if await self._wait_fleet(client, sims):
                    code = await self._play(client)
                await self._land(client)
        finally:
            if server_task is not None:
                server.should_exit = True
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(server_task, 30.0)
            await asyncio.to_thread(runner.stop)
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
        self._summary()
        return code

    def _banner(self, base: str, observer: str) -> None:
        a = self.args
        _say("=" * 72)
        _say("parade-guard demo")
        _say(f"  dashboard:      {base}/")
        _say(f"  operator token: {self.operator}")
        _say(f"  signed-in link: {base}/#token={self.operator}")
        _say(f"  observer token: {observer}")
        _say(f"  API docs:       {base}/docs")
        _say(
            f"  {a.vehicles} simulated vehicles ({a.autopilot}), scenario {self.scenario.name}:"
            f" {self.scenario.description}"
        )
        _say(
            f"  {len(self.steps)} steps, one every {self.interval_s:.1f} s"
            f" (speed-up {a.speedup:g}), {'once' if a.once or not a.serve_forever else 'looping'}"
        )
        _say(f"  files:          {self.paths.fleet}, {self.paths.tokens}, {self.paths.db}")
        _say("  Ctrl-C lands the vehicles and stops.")
        _say("=" * 72)

    async def _sleep_or_stop(self, seconds: float) -> bool:
        """Sleep ``seconds``; True when asked to stop meanwhile."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.stop.wait(), max(0.0, seconds))
        return self.stop.is_set()

    async def _wait_fleet(self, client: Any, sims: SimFleet, timeout_s: float = 60.0) -> bool:
        """Every vehicle connected with a position (and each simulated EKF ready)."""
        _say(f"waiting for {len(self.vehicle_ids)} vehicles ...")
        end = time.monotonic() + timeout_s
        while not self.stop.is_set():
            r = await client.get("/v1/fleet")
            data = r.json()["data"] if r.status_code == 200 else []
            now = time.monotonic()
            ekf = all(h.vehicle.ekf_uses_gps(now) for h in sims.handles)
            ready = [v for v in data if v["health"] == "connected" and v["position"]]
            if ekf and len(ready) == len(self.vehicle_ids):
                _say(f"fleet ready: {', '.join(v['id'] for v in ready)}")
                return True
            if now > end:
                _say(f"paradeguard demo: only {len(ready)} vehicles ready after {timeout_s:g} s")
                return False
            await self._sleep_or_stop(0.2)
        return False

    async def _create_mission(self, client: Any) -> bool:
        from service.scenario_geojson import scenario_mission_body

        body = scenario_mission_body(
            self.scenario,
            vehicles=self.vehicle_ids,
            robots=self.robots,
            candidates=self.args.candidates,
            name=f"demo: {self.scenario.description}",
            camera={"fov_deg": 175.0, "range_m": 150.0, "altitude_m": CAMERA_ALT_M},
            auto_dispatch=True,
        )
        r = await client.post("/v1/missions", json=body)
        if r.status_code != 201:
            _say(f"paradeguard demo: mission refused ({r.status_code}): {r.text}")
            return False
        self.mission_id = int(r.json()["id"])
        _say(
            f"mission {self.mission_id} created: {self.robots} guards, {self.args.candidates} "
            "candidates, auto-dispatch"
        )
        return True

    async def _play(self, client: Any) -> int:
        from service.scenario_geojson import route_feature, scenario_frame

        if not await self._create_mission(client):
            return 1
        frame = scenario_frame(self.scenario)
        started = time.monotonic()
        deadline = started + self.args.duration
        loop_forever = self.args.serve_forever and not self.args.once
        seq = 0
        next_at = time.monotonic()
        while not self.stop.is_set():
            for k in self.steps:
                if await self._sleep_or_stop(min(next_at, deadline) - time.monotonic()):
                    return 0
                if time.monotonic() >= deadline:
                    self.stop.set()
                    return 0
                seq += 1
                # timestamped as observed now: the service plans ahead of the parade with it
                body = route_feature(
                    self.scenario.instances[k],
                    frame,
                    seq,
                    step=k,
                    timestamp=datetime.now(UTC).isoformat(),
                )
                r = await client.post(f"/v1/missions/{self.mission_id}/route", json=body)
                next_at += self.interval_s
                if r.status_code != 200:
                    _say(f"seq {seq} step {k + 1}: refused ({r.status_code}) {r.text[:200]}")
                    continue
                plan = r.json()
                self.last_plan = plan
                p = plan["properties"]
                bound = p.get("upper_bound")
                bound_text = "" if bound is None else f" (LP bound {bound:.3f})"
                _say(
                    f"seq {seq:4d}  step {k + 1:2d}/{self.scenario.steps}  min coverage "
                    f"{p['min_coverage']:.3f}{bound_text}  {p['robots']} guards  "
                    f"planned in {p['compute_ms']:.0f} ms"
                )
            if not loop_forever:
                break
            _say("parade over: starting again from its first step")
        if self.stop.is_set():
            return 0
        if self.args.serve_forever:
            _say("parade over: the vehicles hold at their guards; Ctrl-C lands them and stops")
            await self._sleep_or_stop(deadline - time.monotonic())
            return 0
        await self._wait_arrival(client, min(60.0, deadline - time.monotonic()))
        self.stop.set()
        return 0

    async def _wait_arrival(self, client: Any, timeout_s: float) -> None:
        """Until every guard of the last plan has its vehicle within 3 m (or ``timeout_s``)."""
        from fleet.altitude import distance_m

        if self.last_plan is None:
            return
        targets = {
            f["properties"]["vehicle"]: f["geometry"]["coordinates"]
            for f in self.last_plan["features"]
            if f["properties"]["kind"] == "guard"
        }
        end = time.monotonic() + max(0.0, timeout_s)
        while time.monotonic() < end and not self.stop.is_set():
            r = await client.get("/v1/fleet")
            where = {v["id"]: v["position"] for v in r.json()["data"]}
            if all(
                where.get(vid) is not None
                and distance_m(where[vid]["lat"], where[vid]["lon"], lat, lon) <= 3.0
                and abs(where[vid]["alt_amsl_m"] - alt) <= 2.0
                for vid, (lon, lat, alt) in targets.items()
            ):
                _say("every vehicle is at its guard")
                return
            await asyncio.sleep(0.25)

    async def _land(self, client: Any) -> None:
        """Land every vehicle through the API and wait for touch-down (bounded)."""
        self.stop.set()
        with contextlib.suppress(Exception):
            r = await client.get("/v1/fleet")
            flying = [v["id"] for v in r.json()["data"] if v["in_air"] or v["armed"]]
            if not flying:
                _say("no vehicle in the air")
                return
            _say(f"landing {', '.join(flying)} ...")
            answers = await asyncio.gather(
                *(client.post(f"/v1/fleet/{v}/commands", json={"command": "land"}) for v in flying)
            )
            refused = [
                f"{v}: {a.json().get('error') or a.status_code}"
                for v, a in zip(flying, answers, strict=True)
                if a.status_code != 200 or not a.json().get("ok")
            ]
            if refused:
                _say(f"land refused: {'; '.join(refused)}")
            end = time.monotonic() + self.args.land_timeout
            signals = self.signals
            resend_at = time.monotonic() + 2.0
            while time.monotonic() < end and self.signals == signals:
                r = await client.get("/v1/fleet")
                vehicles = r.json()["data"]
                airborne = [v["id"] for v in vehicles if v["in_air"]]
                if not airborne:
                    _say(f"landed: {len(flying)} of {len(flying)} vehicles on the ground")
                    return
                if time.monotonic() >= resend_at:
                    # a vehicle in the air and not landing (a goto raced the land): land again
                    again = [
                        v["id"] for v in vehicles if v["in_air"] and v["flight_mode"] != "land"
                    ]
                    for vid in again:
                        _say(f"{vid} is not landing: land again")
                        await client.post(f"/v1/fleet/{vid}/commands", json={"command": "land"})
                    resend_at = time.monotonic() + 2.0
                await asyncio.sleep(0.25)
            _say(f"still in the air when stopping: {', '.join(airborne)}")

    def _summary(self) -> None:
        try:
            counts = db_summary(self.paths.db)
        except (sqlite3.Error, OSError) as exc:
            _say(f"database {self.paths.db}: cannot read it: {exc}")
            return
        text = ", ".join(f"{n} {table}" for table, n in counts.items())
        _say(f"database {self.paths.db} closed: {text}")


def run(args: argparse.Namespace) -> int:
    """Run the demo; exit status 0 after a clean stop, 2 for bad options, 1 on failure."""
    problems = []
    if not 1 <= args.vehicles <= 24:
        problems.append(f"--vehicles must be in [1, 24], got {args.vehicles}")
    if not (math.isfinite(args.speedup) and 0.1 <= args.speedup <= 1000):
        problems.append(f"--speedup must be in [0.1, 1000], got {args.speedup}")
    if args.robots is not None and not 1 <= args.robots <= args.vehicles:
        problems.append(f"--robots must be in [1, --vehicles], got {args.robots}")
    if args.candidates < (args.robots or args.vehicles):
        problems.append("--candidates must be at least the number of guards")
    if args.duration <= 0 or args.land_timeout < 0:
        problems.append("--duration must be > 0 and --land-timeout >= 0")
    if args.db is not None and Path(args.db).exists():
        problems.append(f"--db {args.db} exists; the demo starts from an empty database")
    scenario = demo_scenario(args.scenario)
    if args.steps is not None and not 1 <= args.steps <= scenario.steps:
        problems.append(f"--steps must be in [1, {scenario.steps}], got {args.steps}")
    if problems:
        for problem in problems:
            print(f"paradeguard demo: {problem}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=args.log_level.upper(),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        return asyncio.run(Demo(args, scenario).run())
    except KeyboardInterrupt:  # a signal before the handlers were installed
        return 130
