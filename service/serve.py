"""``paradeguard serve``: build the settings from flags and ``PARADEGUARD_*``, run uvicorn.

The app is :func:`service.assembly.build_app`: every router, the fleet of ``--fleet`` (MAVSDK),
the mission service, dispatch and the event stream.

Flags override the environment; anything not given comes from ``PARADEGUARD_*`` or the
defaults of :class:`service.settings.Settings`. A misconfiguration (no token outside
``--insecure-dev``, a placeholder token, a malformed tokens file) exits with status 2 before
anything listens; so does a malformed fleet file (named with its line or key) and a TLS
certificate and key that cannot be read or do not belong together.

With ``--ssl-certfile``/``--ssl-keyfile`` uvicorn serves HTTPS (and WSS) itself; past
``--max-connections`` concurrent connections it answers 503. The service's own log lines
(``service.*``, ``fleet.*``: token reloads, vehicle states) go to uvicorn's stderr handler,
token values blanked out like uvicorn's.
"""

from __future__ import annotations

import argparse
import ssl
import sys
from typing import Any

from pydantic import ValidationError

from service.errors import ConfigError
from service.settings import Settings

#: The largest WebSocket message a client may send.
WS_MAX_MESSAGE_BYTES = 64 * 1024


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
        "--ssl-certfile",
        metavar="FILE",
        help="TLS certificate chain, PEM (PARADEGUARD_SSL_CERTFILE); with --ssl-keyfile",
    )
    parser.add_argument(
        "--ssl-keyfile",
        metavar="FILE",
        help="TLS private key, PEM, unencrypted (PARADEGUARD_SSL_KEYFILE)",
    )
    parser.add_argument(
        "--max-connections",
        type=int,
        metavar="N",
        help="concurrent connections and WebSockets before 503 (PARADEGUARD_MAX_CONNECTIONS)",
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
        "ssl_certfile": args.ssl_certfile,
        "ssl_keyfile": args.ssl_keyfile,
        "max_connections": args.max_connections,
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
        check_tls(settings)
        app = build_app(settings)
        if settings.fleet_file is not None:
            load_fleet_file(settings.fleet_file)  # a malformed file stops us before listening
    except (ConfigError, ValidationError, FleetFileError) as exc:
        print(f"paradeguard serve: {exc}", file=sys.stderr)
        return 2
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_level=args.log_level,
        log_config=log_config(args.log_level),  # no token value in any log line
        ssl_certfile=None if settings.ssl_certfile is None else str(settings.ssl_certfile),
        ssl_keyfile=None if settings.ssl_keyfile is None else str(settings.ssl_keyfile),
        # uvicorn refuses a request once open connections >= the limit, counting the asking
        # one: +1 serves max_connections at once and refuses the one past them.
        limit_concurrency=settings.max_connections + 1,
        # the event stream only ever receives its token message: a client cannot make the
        # service buffer a 16 MiB frame (uvicorn's default)
        ws_max_size=WS_MAX_MESSAGE_BYTES,
    )
    return 0


class _EncryptedKey(Exception):
    pass


def _no_passphrase() -> str:
    # asked for only by an encrypted key; uvicorn would then prompt on the terminal
    raise _EncryptedKey


def check_tls(settings: Settings) -> None:
    """Load the TLS pair as uvicorn will, so a bad one stops ``serve`` before it listens.

    Raises
    ------
    ConfigError
        A file that cannot be read, a file that is not PEM, a key that is encrypted or is
        not the certificate's.
    """
    cert, key = settings.ssl_certfile, settings.ssl_keyfile
    if cert is None or key is None:
        return  # Settings refuse half a pair
    for what, path in (("certificate", cert), ("key", key)):
        try:
            with path.open("rb"):
                pass
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read the TLS {what} file: {exc.strerror}") from None
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        context.load_cert_chain(cert, key, password=_no_passphrase)
    except _EncryptedKey:
        raise ConfigError(f"{key}: the TLS key is encrypted; give it unencrypted") from None
    except (ssl.SSLError, OSError) as exc:
        raise ConfigError(
            f"{cert}, {key}: not a PEM certificate and its private key ({exc})"
        ) from None


def log_config(level: str) -> dict[str, Any]:
    """uvicorn's redacting log configuration, with the service's and fleet's loggers on its
    stderr handler at ``level`` (without a handler their reload and vehicle lines are lost)."""
    from service.log_redaction import uvicorn_log_config

    config = uvicorn_log_config()
    for name in ("service", "fleet"):
        config["loggers"].setdefault(
            name, {"handlers": ["default"], "level": level.upper(), "propagate": False}
        )
    return config
