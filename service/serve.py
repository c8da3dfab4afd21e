"""``paradeguard serve``: build the settings from flags and ``PARADEGUARD_*``, run uvicorn.

The app is :func:`service.assembly.build_app`: every router, the fleet of ``--fleet`` (MAVSDK),
the mission service, dispatch and the event stream.

Flags override the environment; anything not given comes from ``PARADEGUARD_*`` or the
defaults of :class:`service.settings.Settings`. A misconfiguration (no token outside
``--insecure-dev``, a placeholder token, a malformed tokens file) exits with status 2 before
anything listens; so does a malformed fleet file (named with its line or key).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from pydantic import ValidationError

from service.errors import ConfigError
from service.settings import Settings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``serve`` sub-command's flags."""
    parser.add_argument("--fleet", metavar="FILE", help="fleet file (PARADEGUARD_FLEET_FILE)")
    parser.add_argument("--db", metavar="FILE", help="SQLite database (PARADEGUARD_DB_PATH)")
    parser.add_argument(
        "--tokens", metavar="FILE", help="bearer tokens file (PARADEGUARD_TOKENS_FILE)"
    )
    parser.add_argument("--host", help="listen address (PARADEGUARD_HOST, 127.0.0.1)")
    parser.add_argument("--port", type=int, help="listen port (PARADEGUARD_PORT, 8000)")
    parser.add_argument(
        "--insecure-dev",
        action="store_true",
        default=None,
        help="start without tokens (anonymous operator) or with placeholder tokens",
    )
    parser.add_argument(
        "--log-level",
        default="info",
        choices=["critical", "error", "warning", "info", "debug"],
        help="uvicorn log level",
    )


def build_settings(args: argparse.Namespace) -> Settings:
    """Settings from the environment, overridden by the flags that were given."""
    flags: dict[str, Any] = {
        "fleet_file": args.fleet,
        "db_path": args.db,
        "tokens_file": args.tokens,
        "host": args.host,
        "port": args.port,
        "insecure_dev": args.insecure_dev,
    }
    return Settings(**{name: value for name, value in flags.items() if value is not None})


def run(args: argparse.Namespace) -> int:
    """Start the service; returns the exit status (2 for a configuration error)."""
    import uvicorn

    from fleet.errors import FleetFileError
    from fleet.fleetfile import load_fleet_file
    from service.assembly import build_app

    try:
        settings = build_settings(args)
        app = build_app(settings)
        if settings.fleet_file is not None:
            load_fleet_file(settings.fleet_file)  # a malformed file stops us before listening
    except (ConfigError, ValidationError, FleetFileError) as exc:
        print(f"paradeguard serve: {exc}", file=sys.stderr)
        return 2
    from service.log_redaction import uvicorn_log_config

    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_level=args.log_level,
        log_config=uvicorn_log_config(),  # no token value in an access or error log line
    )
    return 0
