"""The ``paradeguard`` console command: one sub-command per module, imported only when used."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# sub-command -> (module, help). Each module offers ``add_arguments(parser)`` and
# ``run(args) -> int``; importing lazily keeps ``paradeguard --help`` fast and lets the fleet
# simulator run without the planner's heavy imports.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("service.studies", "run the report's parade studies offline; write figures"),
    "sim-fleet": ("fleet.sim.cli", "start N simulated MAVLink vehicles on loopback"),
    "serve": ("service.serve", "run the mission service (FastAPI on uvicorn)"),
    "demo": ("service.demo", "service + simulated fleet + the report's parade, on loopback"),
    "buildings": ("service.osm", "OSM (.osm.pbf, .osm) or GeoJSON buildings -> mission GeoJSON"),
    "tokens": ("service.tokens", "make, hash and check bearer tokens for the tokens file"),
    "spares": ("service.spares", "spare vehicles an event needs, with the relief schedule"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="paradeguard", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        sub_parser = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(sub_parser)
        sub_parser.set_defaults(_module=module)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    code: int = args._module.run(args)
    return code


if __name__ == "__main__":
    sys.exit(main())
