"""Fleet files: which vehicles make a fleet and how to reach each, in TOML.

Format (one ``[[vehicle]]`` table per vehicle; nothing else at the top level)::

    [[vehicle]]
    id = "d1"                           # required: letters, digits, '-', '_', '.', <= 32 chars
    url = "udpin://0.0.0.0:14540"       # required: a MAVSDK connection URL (below)
    autopilot = "px4"                   # optional: px4 | ardupilot | unknown (default: unknown,
                                        #   i.e. detected from the HEARTBEAT)
    sysid = 1                           # optional: expected MAVLink system id, 1..255
    home = { lat = 47.397742, lon = 8.545594, alt_amsl_m = 488.0 }   # optional, all 3 keys
    endurance_min = 25.0                # optional: minutes of hover on a full battery, (0, 600]
    reserve_percent = 10.0              # optional: battery left on landing, [0, 100)

URL schemes are those MAVSDK 4 parses (``mavsdk::CliArg``): ``udpin://HOST:PORT`` (listen;
``0.0.0.0`` for all interfaces), ``udpout://HOST:PORT`` (send to a vehicle listening there),
``tcpin://HOST:PORT``, ``tcpout://HOST:PORT`` (connect to a TCP server such as ArduPilot SITL's
SERIAL0), ``serial:///dev/ttyUSB0:57600`` and ``serial_flowcontrol://...``; the deprecated
``udp://`` and ``tcp://`` are accepted (MAVSDK warns: empty host or ``0.0.0.0`` listens,
another host sends). Ports are 1..65535; an ``out`` URL cannot use host ``0.0.0.0``.

A malformed file raises :class:`fleet.errors.FleetFileError` naming the file, where (TOML syntax
errors: ``line L, column C``; content errors: the key, e.g. ``vehicle[2].sysid``, with its line
when it can be found) and the reason. Checked: TOML syntax, unknown keys, missing and mistyped
values, duplicate ids, duplicate system ids, two vehicles on one connection (same listening
port, or same remote address, or same serial device), bad URL schemes, hosts and ports,
lat/lon out of range, and ``endurance_min`` / ``reserve_percent`` out of range.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from fleet.errors import FleetFileError
from fleet.types import Autopilot, GeoPosition, VehicleSpec

__all__ = [
    "ConnectionAddress",
    "dump_fleet",
    "load_fleet_file",
    "parse_connection_url",
    "parse_fleet",
]

_VEHICLE_KEYS = ("id", "url", "autopilot", "sysid", "home", "endurance_min", "reserve_percent")
#: the longest endurance taken for a multicopter battery, minutes (a typo guard: 10 hours)
MAX_ENDURANCE_MIN = 600.0
_HOME_KEYS = ("lat", "lon", "alt_amsl_m")
_ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,31}")
_NETWORK_SCHEMES = ("udp", "udpin", "udpout", "tcp", "tcpin", "tcpout")
_SERIAL_SCHEMES = ("serial", "serial_flowcontrol")
_SCHEMES = _NETWORK_SCHEMES + _SERIAL_SCHEMES


@dataclass(frozen=True)
class ConnectionAddress:
    """What a connection URL occupies, for finding two vehicles on one connection.

    ``kind`` is ``udp`` / ``tcp`` / ``serial``, ``direction`` ``in`` (we listen), ``out`` (we
    send or connect) or ``device``. Two listening URLs on the same port conflict whatever their
    host; two outgoing URLs conflict on the same host and port.
    """

    kind: str
    direction: str
    host: str
    port: int

    def conflict_key(self) -> tuple[str, str, str, int]:
        if self.direction == "in":
            return (self.kind, "in", "", self.port)
        return (self.kind, self.direction, self.host, self.port)


def parse_connection_url(url: str) -> ConnectionAddress:
    """Validate a MAVSDK connection URL the way MAVSDK 4 parses it.

    Raises
    ------
    ValueError
        With a message saying what is wrong (scheme, host, port, device path or baud rate).
    """
    scheme, sep, rest = url.partition("://")
    if not sep:
        raise ValueError(f"{url!r} is not a URL: expected SCHEME://..., schemes: {_scheme_list()}")
    if scheme not in _SCHEMES:
        raise ValueError(f"unsupported scheme {scheme + '://'!r}; use one of {_scheme_list()}")
    if scheme in _SERIAL_SCHEMES:
        path, colon, baud = rest.rpartition(":")
        if not colon or not path:
            raise ValueError(f"{url!r}: a serial URL is {scheme}://DEVICE:BAUD")
        if not (path.startswith("/") or re.fullmatch(r"COM[0-9]+", path)):
            raise ValueError(f"{url!r}: serial device must start with '/' (or be COMn on Windows)")
        if not baud.isdigit() or int(baud) <= 0:
            raise ValueError(f"{url!r}: baud rate must be a positive integer, got {baud!r}")
        return ConnectionAddress("serial", "device", path, 0)
    host, colon, port_text = rest.rpartition(":")
    if not colon:
        raise ValueError(f"{url!r}: expected {scheme}://HOST:PORT")
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise ValueError(f"{url!r}: port must be an integer in 1..65535, got {port_text!r}")
    port = int(port_text)
    kind = scheme[:3]
    if scheme in ("udp", "tcp"):  # deprecated forms: MAVSDK infers the direction from the host
        direction = "in" if host in ("", "0.0.0.0") else "out"
    else:
        direction = "in" if scheme.endswith("in") else "out"
        if not host:
            hint = " (0.0.0.0 listens on all interfaces)" if direction == "in" else ""
            raise ValueError(f"{url!r}: host is missing{hint}")
    # MAVSDK splits HOST:PORT at the first ':', so IPv6 literals cannot be written.
    if host and not re.fullmatch(r"[A-Za-z0-9.\-]+", host):
        raise ValueError(f"{url!r}: {host!r} is not a host name or IPv4 address")
    if direction == "out" and host == "0.0.0.0":
        raise ValueError(f"{url!r}: 0.0.0.0 can only listen ({kind}in://), not send to")
    return ConnectionAddress(kind, direction, host, port)


def _scheme_list() -> str:
    return ", ".join(f"{s}://" for s in _SCHEMES)


class _Locator:
    """Finds the line of a key of the n-th ``[[vehicle]]`` table in the TOML text."""

    def __init__(self, text: str) -> None:
        self._lines = text.splitlines()
        self._headers = [
            i for i, line in enumerate(self._lines) if re.match(r"\s*\[\[\s*vehicle\s*\]\]", line)
        ]

    def line(self, index: int, key: str | None = None) -> int | None:
        if index >= len(self._headers):
            return None
        start = self._headers[index]
        if key is None:
            return start + 1
        end = self._headers[index + 1] if index + 1 < len(self._headers) else len(self._lines)
        pattern = re.compile(rf"\s*{re.escape(key)}\s*[=.]")
        for i in range(start + 1, end):
            if pattern.match(self._lines[i]):
                return i + 1
        return None


class _Parser:
    def __init__(self, text: str, path: str) -> None:
        self.text = text
        self.path = path
        self.locator = _Locator(text)

    def error(self, index: int | None, key: str | None, reason: str) -> FleetFileError:
        if index is None:
            return FleetFileError(self.path, key or "file", reason)
        where = f"vehicle[{index + 1}]" + (f".{key}" if key else "")
        line = self.locator.line(index, key.split(".")[0] if key else None)
        if line is not None:
            where += f" (line {line})"
        return FleetFileError(self.path, where, reason)

    def parse(self) -> tuple[VehicleSpec, ...]:
        try:
            data = tomllib.loads(self.text)
        except tomllib.TOMLDecodeError as exc:
            message = str(exc)
            match = re.search(r"\s*\(at line (\d+), column (\d+)\)$", message)
            if match:
                where = f"line {match.group(1)}, column {match.group(2)}"
                message = message[: match.start()]
            elif message.endswith("(at end of document)"):
                where = f"line {max(1, len(self.text.splitlines()))}, end of file"
                message = message.removesuffix("(at end of document)").rstrip()
            else:
                where = "TOML"
            raise FleetFileError(self.path, where, f"TOML syntax error: {message}") from exc
        unknown = sorted(set(data) - {"vehicle"})
        if unknown:
            raise self.error(
                None, unknown[0], "unknown top-level key; a fleet file holds [[vehicle]] tables"
            )
        vehicles = data.get("vehicle")
        if vehicles is None:
            raise self.error(None, "vehicle", "no [[vehicle]] table: a fleet needs vehicles")
        if not isinstance(vehicles, list) or not all(isinstance(v, dict) for v in vehicles):
            raise self.error(None, "vehicle", "must be an array of tables: write [[vehicle]]")
        specs = tuple(self.vehicle(i, entry) for i, entry in enumerate(vehicles))
        self.check_unique(specs)
        return specs

    def vehicle(self, index: int, entry: dict[str, Any]) -> VehicleSpec:
        unknown = [k for k in entry if k not in _VEHICLE_KEYS]
        if unknown:
            raise self.error(
                index, unknown[0], f"unknown key; allowed keys: {', '.join(_VEHICLE_KEYS)}"
            )
        for key in ("id", "url"):
            if key not in entry:
                raise self.error(index, None, f"missing required key {key!r}")
        vehicle_id = self.string(index, "id", entry["id"])
        if not _ID_PATTERN.fullmatch(vehicle_id):
            raise self.error(
                index,
                "id",
                f"{vehicle_id!r} is not a vehicle id: 1-32 letters, digits, '-', '_' or '.', "
                "starting with a letter or digit",
            )
        url = self.string(index, "url", entry["url"])
        try:
            parse_connection_url(url)
        except ValueError as exc:
            raise self.error(index, "url", str(exc)) from None
        autopilot = Autopilot.UNKNOWN
        if "autopilot" in entry:
            name = self.string(index, "autopilot", entry["autopilot"])
            try:
                autopilot = Autopilot(name)
            except ValueError:
                allowed = ", ".join(a.value for a in Autopilot)
                raise self.error(
                    index, "autopilot", f"{name!r} is not an autopilot; use one of {allowed}"
                ) from None
        sysid = None
        if "sysid" in entry:
            value = entry["sysid"]
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
                raise self.error(
                    index, "sysid", f"must be an integer in 1..255 (MAVLink), got {value!r}"
                )
            sysid = value
        home = self.home(index, entry["home"]) if "home" in entry else None
        endurance = reserve = None
        if "endurance_min" in entry:
            endurance = self.number(index, "endurance_min", entry["endurance_min"])
            if not 0.0 < endurance <= MAX_ENDURANCE_MIN:
                raise self.error(
                    index,
                    "endurance_min",
                    f"must be minutes of hover in (0, {MAX_ENDURANCE_MIN:g}], got {endurance:g}",
                )
        if "reserve_percent" in entry:
            reserve = self.number(index, "reserve_percent", entry["reserve_percent"])
            if not 0.0 <= reserve < 100.0:
                raise self.error(
                    index, "reserve_percent", f"must be a percentage in [0, 100), got {reserve:g}"
                )
        return VehicleSpec(
            vehicle_id=vehicle_id,
            url=url,
            autopilot=autopilot,
            sysid=sysid,
            home=home,
            endurance_min=endurance,
            reserve_percent=reserve,
        )

    def number(self, index: int, key: str, value: object) -> float:
        """A finite TOML integer or float (not a boolean)."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(index, key, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            raise self.error(index, key, f"must be finite, got {value!r}")
        return float(value)

    def string(self, index: int, key: str, value: object) -> str:
        if not isinstance(value, str) or not value:
            raise self.error(index, key, f"must be a non-empty string, got {value!r}")
        return value

    def home(self, index: int, value: object) -> GeoPosition:
        if not isinstance(value, dict):
            raise self.error(
                index, "home", "must be a table { lat = ..., lon = ..., alt_amsl_m = ... }"
            )
        unknown = [k for k in value if k not in _HOME_KEYS]
        if unknown:
            raise self.error(
                index, f"home.{unknown[0]}", f"unknown key; allowed keys: {', '.join(_HOME_KEYS)}"
            )
        numbers: dict[str, float] = {}
        for key in _HOME_KEYS:
            if key not in value:
                raise self.error(
                    index, "home", f"missing {key!r} (home needs lat, lon, alt_amsl_m)"
                )
            number = value[key]
            if isinstance(number, bool) or not isinstance(number, int | float):
                raise self.error(index, f"home.{key}", f"must be a number, got {number!r}")
            numbers[key] = float(number)
        limits = {"lat": 90.0, "lon": 180.0}
        for key, limit in limits.items():
            if not (math.isfinite(numbers[key]) and -limit <= numbers[key] <= limit):
                raise self.error(
                    index, f"home.{key}", f"must be in [-{limit:g}, {limit:g}], got {numbers[key]}"
                )
        if not math.isfinite(numbers["alt_amsl_m"]):
            raise self.error(index, "home.alt_amsl_m", "must be finite")
        return GeoPosition(**numbers)

    def check_unique(self, specs: Sequence[VehicleSpec]) -> None:
        ids: dict[str, int] = {}
        sysids: dict[int, int] = {}
        connections: dict[tuple[str, str, str, int], int] = {}
        for index, spec in enumerate(specs):
            first = ids.setdefault(spec.vehicle_id, index)
            if first != index:
                raise self.error(
                    index, "id", f"duplicate id {spec.vehicle_id!r} (also vehicle[{first + 1}])"
                )
            if spec.sysid is not None:
                first = sysids.setdefault(spec.sysid, index)
                if first != index:
                    raise self.error(
                        index,
                        "sysid",
                        f"duplicate system id {spec.sysid} (also {specs[first].vehicle_id!r}); "
                        "MAVSDK would merge the two vehicles",
                    )
            key = parse_connection_url(spec.url).conflict_key()
            first = connections.setdefault(key, index)
            if first != index:
                other = specs[first]
                same = "listens on the same port as" if key[1] == "in" else "is the same link as"
                raise self.error(
                    index,
                    "url",
                    f"{spec.url!r} {same} {other.vehicle_id!r} ({other.url!r})",
                )


def parse_fleet(text: str, path: str = "<fleet>") -> tuple[VehicleSpec, ...]:
    """Parse the text of a fleet file; ``path`` is only used in error messages."""
    return _Parser(text, path).parse()


def load_fleet_file(path: str | os.PathLike[str]) -> tuple[VehicleSpec, ...]:
    """Load a fleet file into :class:`fleet.types.VehicleSpec` values, in file order.

    Raises
    ------
    FleetFileError
        If the file cannot be read or is malformed (see the module docstring).
    """
    name = os.fspath(path)
    try:
        with open(name, "rb") as handle:
            raw = handle.read()
    except OSError as exc:
        raise FleetFileError(name, "file", f"cannot read: {exc.strerror or exc}") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FleetFileError(name, "file", f"not UTF-8 text: {exc}") from exc
    return parse_fleet(text, name)


def _toml_string(value: str) -> str:
    escaped = value.replace("\\", "\\\\").replace('"', '\\"')
    return f'"{escaped}"'


def dump_fleet(specs: Sequence[VehicleSpec], header: str = "") -> str:
    """A fleet file for ``specs`` that :func:`parse_fleet` reads back to the same specs.

    ``header`` lines are written as TOML comments at the top.
    """
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    for spec in specs:
        if lines:
            lines.append("")
        lines.append("[[vehicle]]")
        lines.append(f"id = {_toml_string(spec.vehicle_id)}")
        lines.append(f"url = {_toml_string(spec.url)}")
        lines.append(f"autopilot = {_toml_string(spec.autopilot.value)}")
        if spec.sysid is not None:
            lines.append(f"sysid = {spec.sysid}")
        if spec.home is not None:
            h = spec.home
            lines.append(
                f"home = {{ lat = {h.lat!r}, lon = {h.lon!r}, alt_amsl_m = {h.alt_amsl_m!r} }}"
            )
        if spec.endurance_min is not None:
            lines.append(f"endurance_min = {spec.endurance_min!r}")
        if spec.reserve_percent is not None:
            lines.append(f"reserve_percent = {spec.reserve_percent!r}")
    return "\n".join(lines) + "\n"
