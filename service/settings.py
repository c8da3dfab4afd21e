"""The service's settings: environment variables ``PARADEGUARD_*``, built by whoever starts it.

Nothing here runs at import time: ``paradeguard serve`` (or a test) builds a
:class:`Settings` and passes it to :func:`service.app.create_app`.

Tokens (see :mod:`service.tokens` for the file format) come from ``PARADEGUARD_TOKENS_FILE``
and/or ``PARADEGUARD_TOKENS`` (``"token:role[:name],..."``). Outside insecure-dev mode a
placeholder or short token is refused; in insecure-dev it is only warned about.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Self
from urllib.parse import urlsplit

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from service.errors import ConfigError
from service.tokens import check_secret, parse_tokens_env


class Settings(BaseSettings):
    """Every knob of the service; each is also ``PARADEGUARD_<NAME>`` in the environment."""

    model_config = SettingsConfigDict(
        env_prefix="PARADEGUARD_", extra="ignore", validate_default=True, frozen=True
    )

    db_path: Path = Field(default=Path("paradeguard.db"), description="SQLite database file")
    fleet_file: Path | None = Field(default=None, description="fleet file (vehicle ids and URLs)")
    tokens_file: Path | None = Field(
        default=None, description="bearer tokens file, 'TOKEN ROLE [NAME]' lines"
    )
    tokens: SecretStr | None = Field(
        default=None, description="bearer tokens, 'token:role[:name],...'"
    )
    insecure_dev: bool = Field(default=False, description="allow no tokens / placeholder tokens")
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65_535)

    # planner defaults, used where a mission leaves them out
    default_candidates: int = Field(default=1024, ge=1, le=100_000)
    planner_timeout_s: float = Field(default=10.0, gt=0.0, le=600.0)

    # the relief view (issue #14): what a vehicle's battery is worth when its fleet-file entry
    # does not say, and how far ahead the schedule looks (README "Endurance and relief")
    relief_reserve_percent: float = Field(
        default=20.0,
        ge=0.0,
        lt=100.0,
        description="battery percent a vehicle must still have on landing, where the fleet file"
        " gives no reserve_percent (20: above PX4's 15 % low-battery warning)",
    )
    relief_endurance_min: float = Field(
        default=25.0,
        gt=0.0,
        le=600.0,
        description="minutes of hover on a full battery, where the fleet file gives no"
        " endurance_min (the simulator's default)",
    )
    relief_swap_min: float = Field(
        default=10.0, ge=0.0, le=240.0, description="minutes from landed to ready again"
    )
    relief_horizon_min: float = Field(
        default=180.0, gt=0.0, le=1440.0, description="minutes ahead the relief schedule looks"
    )
    relief_period_s: float = Field(
        default=2.0, gt=0.0, le=60.0, description="seconds between relief schedule updates"
    )
    relief_fly: bool = Field(
        default=True,
        description="fly the relief schedule for missions with auto_dispatch (false: show it)",
    )
    relief_overlap_s: float = Field(
        default=30.0,
        ge=0.0,
        le=600.0,
        description="seconds a relief waits beside the guard before the tired vehicle leaves",
    )
    relief_margin_s: float = Field(
        default=30.0,
        ge=0.0,
        le=600.0,
        description="seconds a relief is planned on station before it is needed",
    )
    relief_stagger_s: float | None = Field(
        default=None,
        ge=0.0,
        le=3600.0,
        description="least seconds between the next reliefs' arrivals (paradeguard spares"
        " prints the event's); none: half the fleet's steady-state spacing",
    )

    # limits of the API edge
    max_missions: int = Field(default=10_000, ge=1)
    plans_page_size: int = Field(default=100, ge=1, le=10_000)
    max_body_bytes: int = Field(
        default=12 * 1024 * 1024,
        ge=1024,
        description="largest request body, bytes (413 past it, before it is all read); the"
        " default holds the largest mission the API accepts",
    )
    max_connections: int = Field(
        default=200, ge=1, description="concurrent HTTP connections and WebSockets (503 past it)"
    )
    max_requests_in_flight: int = Field(
        default=32,
        ge=1,
        description="HTTP requests handled at once (503 past it); with max_body_bytes it"
        " bounds the memory request bodies can take",
    )
    max_event_clients: int = Field(
        default=100, ge=1, description="concurrent event stream clients (refused past it)"
    )
    auth_failures_allowed: int = Field(
        default=20,
        ge=1,
        description="failed authentications one client address may make per window before"
        " it is answered 429",
    )
    auth_failure_window_s: float = Field(
        default=60.0, gt=0.0, description="the window of auth_failures_allowed, seconds"
    )

    # TLS, passed through to uvicorn (both or neither)
    ssl_certfile: Path | None = Field(default=None, description="TLS certificate chain (PEM)")
    ssl_keyfile: Path | None = Field(default=None, description="TLS private key (PEM)")

    # the dashboard's basemap: off by default (the page then loads nothing from another origin)
    basemap_url: str | None = Field(
        default=None,
        description="tile URL template of the dashboard's basemap, http(s) with {z}/{x}/{y}"
        " (and optionally {s}, {r}); none = no basemap",
    )
    basemap_attribution: str = Field(
        default="", max_length=500, description="the basemap's attribution, shown on the map"
    )
    basemap_max_zoom: int = Field(
        default=19, ge=0, le=24, description="the tile server's highest zoom level"
    )

    @field_validator("basemap_url")
    @classmethod
    def _tile_template(cls, url: str | None) -> str | None:
        if url is None or not url.strip():
            return None
        url = url.strip()
        parts = urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError(f"not an http(s) URL: {url!r}")
        for name in ("{z}", "{x}", "{y}"):
            if name not in url:
                raise ValueError(f"a tile URL template needs {name}: {url!r}")
        unknown = set(re.findall(r"\{[^}]*\}", url)) - {"{z}", "{x}", "{y}", "{s}", "{r}"}
        if unknown:
            raise ValueError(f"unknown placeholders {sorted(unknown)} in {url!r}")
        if "{s}" in parts.netloc.split(".", 1)[-1] or "{s}" in url.split(parts.netloc, 1)[1]:
            raise ValueError(f"{{s}} may only be the host's first label: {url!r}")
        return url

    @model_validator(mode="after")
    def _no_placeholder_secrets(self) -> Self:
        if self.tokens is not None:
            try:
                entries = parse_tokens_env(self.tokens.get_secret_value())
            except ConfigError as exc:
                raise ValueError(str(exc)) from None
            for entry in entries:
                if entry.hashed:  # nothing to judge in a digest
                    continue
                check_secret(
                    f"token at {entry.source}", entry.token, insecure_dev=self.insecure_dev
                )
        return self

    @model_validator(mode="after")
    def _tls_pair(self) -> Self:
        if (self.ssl_certfile is None) != (self.ssl_keyfile is None):
            raise ValueError("TLS needs both ssl_certfile and ssl_keyfile (or neither)")
        return self

    @model_validator(mode="after")
    def _basemap_credited(self) -> Self:
        # tile servers' licences ask for it (OpenStreetMap's: "© OpenStreetMap contributors")
        if self.basemap_url is not None and not self.basemap_attribution.strip():
            raise ValueError("a basemap needs its attribution (PARADEGUARD_BASEMAP_ATTRIBUTION)")
        return self
