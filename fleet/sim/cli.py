"""``paradeguard sim-fleet``: start N simulated vehicles on loopback and print their URLs."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math

from fleet.sim.runner import SimFleet, fleet_configs
from fleet.types import GeoPosition


def parse_home(text: str) -> GeoPosition:
    """``LAT,LON[,ALT]`` (degrees, degrees, metres AMSL; ALT defaults to 0)."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (2, 3):
        raise argparse.ArgumentTypeError("home must be LAT,LON or LAT,LON,ALT")
    try:
        values = [float(p) for p in parts]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"home: {exc}") from exc
    try:
        return GeoPosition(values[0], values[1], values[2] if len(values) == 3 else 0.0)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"home: {exc}") from exc


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicles", type=int, default=6, help="number of vehicles (1-254)")
    parser.add_argument(
        "--autopilot",
        choices=("px4", "ardupilot", "mixed"),
        default="px4",
        help="flavour; mixed = PX4 first half, ArduPilot second half",
    )
    parser.add_argument(
        "--home",
        type=parse_home,
        default=GeoPosition(47.397742, 8.545594, 488.0),
        help="LAT,LON[,ALT] of the first vehicle; the others stand in a row east",
    )
    parser.add_argument(
        "--base-port",
        type=int,
        default=14600,
        help="UDP port of the first vehicle (then +1 each); 0 = any free port",
    )
    parser.add_argument("--first-sysid", type=int, default=1, help="system id of the first vehicle")
    parser.add_argument("--spacing", type=float, default=5.0, help="metres between vehicles")
    parser.add_argument("--speed", type=float, default=12.0, help="max horizontal speed, m/s")
    parser.add_argument(
        "--startup-scale",
        type=float,
        default=1.0,
        help="scale ArduPilot's GPS/EKF start-up delays (10/20/40 s); 0 = none",
    )
    parser.add_argument(
        "--endurance-min",
        type=float,
        default=25.0,
        help="minutes of hover on a full battery (life-like)",
    )
    parser.add_argument(
        "--battery-time-scale",
        type=float,
        default=1.0,
        help="batteries drain this many times faster than life (a sped-up run)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=math.inf,
        help="stop after this many seconds (default: until Ctrl-C)",
    )


def _configs(args: argparse.Namespace) -> list:  # type: ignore[type-arg]
    overrides: dict[str, float] = {
        "max_speed_m_s": args.speed,
        "endurance_min": args.endurance_min,
        "battery_time_scale": args.battery_time_scale,
    }
    configs = fleet_configs(
        args.vehicles,
        args.autopilot,
        args.home,
        first_sysid=args.first_sysid,
        spacing_m=args.spacing,
        **overrides,
    )
    for cfg in configs:
        for name in ("gps_fix_delay_s", "ekf_origin_delay_s", "ekf_gps_delay_s"):
            setattr(cfg, name, (getattr(cfg, name) or 0.0) * args.startup_scale)
    return configs


async def _serve(args: argparse.Namespace) -> None:
    fleet = SimFleet(_configs(args), base_port=args.base_port)
    async with fleet:
        for handle in fleet.handles:
            print(f"{handle.autopilot.value:9s} sysid {handle.sysid:3d}  {handle.url}", flush=True)
        if math.isfinite(args.duration):
            await asyncio.sleep(args.duration)
        else:
            await asyncio.Event().wait()


def run(args: argparse.Namespace) -> int:
    if args.startup_scale < 0:
        print("--startup-scale must be >= 0")
        return 2
    try:
        configs_ok = _configs(args)
    except ValueError as exc:
        print(f"sim-fleet: {exc}")
        return 2
    del configs_ok
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(_serve(args))
    return 0
