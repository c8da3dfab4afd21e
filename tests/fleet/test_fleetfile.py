"""Fleet files: ready files in sitl_configs/ load; a malformed file names file, where and why."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from fleet.altitude import distance_3d_m
from fleet.errors import FleetError, FleetFileError
from fleet.fleetfile import dump_fleet, load_fleet_file, parse_connection_url, parse_fleet
from fleet.sim import cli as sim_cli
from fleet.types import Autopilot, GeoPosition, VehicleSpec

SITL_CONFIGS = Path(__file__).resolve().parents[2] / "sitl_configs"
READY_FILES = sorted(SITL_CONFIGS.glob("*.toml"))

GOOD = """\
[[vehicle]]
id = "d1"
url = "udpout://127.0.0.1:14540"
autopilot = "px4"
sysid = 1
home = { lat = 47.397742, lon = 8.545594, alt_amsl_m = 488.0 }

[[vehicle]]
id = "d2"
url = "tcpout://127.0.0.1:5770"
"""


def test_the_ready_files_are_all_there() -> None:
    """sitl_configs/ holds the four fleet files the issue asks for."""
    names = {p.name for p in READY_FILES}
    assert {"sim-6.toml", "sim-12.toml", "px4-sitl-6.toml", "ardupilot-sitl-6.toml"} <= names


@pytest.mark.parametrize("path", READY_FILES, ids=[p.name for p in READY_FILES])
def test_every_ready_file_loads(path: Path) -> None:
    """Each ready file loads; its vehicle count is the one in its name; sysids are 1..N."""
    specs = load_fleet_file(path)
    count = int(re.search(r"-(\d+)\.toml$", path.name).group(1))  # type: ignore[union-attr]
    assert len(specs) == count
    assert [s.sysid for s in specs] == list(range(1, count + 1))
    assert all(s.autopilot is not Autopilot.UNKNOWN for s in specs)


def test_simulated_fleets_mix_flavours_and_follow_the_port_convention() -> None:
    """Simulated vehicle i: udpout to 127.0.0.1:14600+i, sysid i+1, a home, flavours mixed."""
    for name, count in (("sim-6.toml", 6), ("sim-12.toml", 12)):
        specs = load_fleet_file(SITL_CONFIGS / name)
        assert [s.url for s in specs] == [f"udpout://127.0.0.1:{14600 + i}" for i in range(count)]
        assert all(s.home is not None for s in specs)
        flavours = [s.autopilot for s in specs]
        assert flavours == [Autopilot.PX4] * (count // 2) + [Autopilot.ARDUPILOT] * (count // 2)


@pytest.mark.parametrize("count", [6, 12])
def test_simulated_fleet_files_match_the_simulator_commands_defaults(count: int) -> None:
    """`paradeguard sim-fleet --vehicles N --autopilot mixed` starts exactly sim-N.toml's fleet."""
    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    args = parser.parse_args(["--vehicles", str(count), "--autopilot", "mixed"])
    configs = sim_cli._configs(args)
    specs = load_fleet_file(SITL_CONFIGS / f"sim-{count}.toml")
    assert len(specs) == len(configs)
    for i, (spec, config) in enumerate(zip(specs, configs, strict=True)):
        assert spec.url == f"udpout://127.0.0.1:{args.base_port + i}"
        assert (spec.sysid, spec.autopilot) == (config.sysid, config.autopilot)
        assert spec.home is not None
        assert distance_3d_m(spec.home, config.home) < 0.02


def test_sitl_files_use_the_autopilots_default_ports() -> None:
    """PX4 instance i sends to UDP 14540+i; ArduPilot instance i serves TCP 5760+10*i."""
    px4 = load_fleet_file(SITL_CONFIGS / "px4-sitl-6.toml")
    assert [s.url for s in px4] == [f"udpin://0.0.0.0:{14540 + i}" for i in range(6)]
    assert {s.autopilot for s in px4} == {Autopilot.PX4}
    apm = load_fleet_file(SITL_CONFIGS / "ardupilot-sitl-6.toml")
    assert [s.url for s in apm] == [f"tcpout://127.0.0.1:{5760 + 10 * i}" for i in range(6)]
    assert {s.autopilot for s in apm} == {Autopilot.ARDUPILOT}


def test_parse_fills_defaults_and_dump_round_trips() -> None:
    """Optional keys default (autopilot unknown, no sysid, no home); dump_fleet reads back."""
    specs = parse_fleet(GOOD)
    assert specs == (
        VehicleSpec(
            "d1",
            "udpout://127.0.0.1:14540",
            Autopilot.PX4,
            1,
            GeoPosition(47.397742, 8.545594, 488.0),
        ),
        VehicleSpec("d2", "tcpout://127.0.0.1:5770", Autopilot.UNKNOWN, None, None),
    )
    assert parse_fleet(dump_fleet(specs, header="two vehicles\nfor a test")) == specs


@pytest.mark.parametrize(
    "url",
    [
        "udpin://0.0.0.0:14540",
        "udpin://127.0.0.1:14540",
        "udpout://192.168.1.20:14550",
        "udp://:14540",
        "udp://127.0.0.1:14540",
        "tcp://127.0.0.1:5760",
        "tcpin://0.0.0.0:5760",
        "tcpout://localhost:5760",
        "serial:///dev/ttyUSB0:57600",
        "serial_flowcontrol:///dev/ttyACM0:921600",
        "serial://COM3:57600",
    ],
)
def test_mavsdk_connection_urls_are_accepted(url: str) -> None:
    """Every URL form MAVSDK 4 parses is accepted."""
    assert parse_connection_url(url).kind in ("udp", "tcp", "serial")


def test_listening_urls_on_one_port_conflict_whatever_the_host() -> None:
    """udpin on 0.0.0.0 and 127.0.0.1 with one port bind the same socket."""
    a = parse_connection_url("udpin://0.0.0.0:14540").conflict_key()
    b = parse_connection_url("udp://:14540").conflict_key()
    c = parse_connection_url("udpin://127.0.0.1:14540").conflict_key()
    assert a == b == c
    assert a != parse_connection_url("udpout://127.0.0.1:14540").conflict_key()


def vehicle(i: int, extra: str = "", url: str | None = None) -> str:
    url = url or f"udpout://127.0.0.1:{14540 + i}"
    return f'[[vehicle]]\nid = "d{i}"\nurl = "{url}"\n{extra}\n'


MALFORMED = [
    pytest.param(
        '[[vehicle]]\nid = "d1"\nurl = "udpout://127.0.0.1:1"\nsysid = \n',
        "line 4, column 9",
        "TOML syntax error",
        id="syntax",
    ),
    pytest.param(
        '[[vehicle]]\nid = "d1\n', "line 2", "TOML syntax error", id="unterminated-string"
    ),
    pytest.param(
        vehicle(1) + "[[vehicle]]\nid = [\n", "line 6, end of file", "TOML syntax", id="eof"
    ),
    pytest.param('name = "x"\n' + vehicle(1), "name", "unknown top-level key", id="top-key"),
    pytest.param("# nothing\n", "vehicle", "no [[vehicle]] table", id="empty"),
    pytest.param('vehicle = "d1"\n', "vehicle", "array of tables", id="not-tables"),
    pytest.param(
        vehicle(1) + vehicle(2, "colour = 'red'"),
        "vehicle[2].colour (line 8)",
        "unknown key",
        id="unknown-key",
    ),
    pytest.param(
        vehicle(1, "home = { lat = 1.0, lon = 2.0, alt = 3.0 }"),
        "vehicle[1].home.alt (line 4)",
        "unknown key",
        id="home-key",
    ),
    pytest.param(
        '[[vehicle]]\nurl = "udpout://127.0.0.1:1"\n',
        "vehicle[1] (line 1)",
        "missing required key 'id'",
        id="no-id",
    ),
    pytest.param(
        '[[vehicle]]\nid = "d1"\n', "vehicle[1] (line 1)", "missing required key 'url'", id="no-url"
    ),
    pytest.param(
        '[[vehicle]]\nid = 7\nurl = "udpout://127.0.0.1:1"\n',
        "vehicle[1].id (line 2)",
        "non-empty string",
        id="id-type",
    ),
    pytest.param(
        '[[vehicle]]\nid = "d 1"\nurl = "udpout://127.0.0.1:1"\n',
        "vehicle[1].id (line 2)",
        "not a vehicle id",
        id="id-chars",
    ),
    pytest.param(
        vehicle(1) + vehicle(1, url="udpout://127.0.0.1:15000"),
        "vehicle[2].id (line 6)",
        "duplicate id 'd1' (also vehicle[1])",
        id="dup-id",
    ),
    pytest.param(
        vehicle(1, "sysid = 3") + vehicle(2, "sysid = 3"),
        "vehicle[2].sysid (line 8)",
        "duplicate system id 3 (also 'd1')",
        id="dup-sysid",
    ),
    pytest.param(vehicle(1, "sysid = 0"), "vehicle[1].sysid (line 4)", "1..255", id="sysid-range"),
    pytest.param(vehicle(1, "sysid = true"), "vehicle[1].sysid", "1..255", id="sysid-bool"),
    pytest.param(vehicle(1, "sysid = '2'"), "vehicle[1].sysid", "1..255", id="sysid-str"),
    pytest.param(
        vehicle(1, url="udpin://0.0.0.0:14540") + vehicle(2, url="udpin://127.0.0.1:14540"),
        "vehicle[2].url (line 7)",
        "listens on the same port as 'd1'",
        id="dup-listen-port",
    ),
    pytest.param(
        vehicle(1, url="tcpout://10.0.0.2:5760") + vehicle(2, url="tcpout://10.0.0.2:5760"),
        "vehicle[2].url",
        "is the same link as 'd1'",
        id="dup-url",
    ),
    pytest.param(
        vehicle(1, url="http://127.0.0.1:14540"),
        "vehicle[1].url (line 3)",
        "unsupported scheme 'http://'",
        id="scheme",
    ),
    pytest.param(
        vehicle(1, url="127.0.0.1:14540"), "vehicle[1].url", "is not a URL", id="no-scheme"
    ),
    pytest.param(
        vehicle(1, url="udpin://0.0.0.0:70000"),
        "vehicle[1].url",
        "port must be an integer in 1..65535",
        id="port-range",
    ),
    pytest.param(
        vehicle(1, url="udpin://0.0.0.0"),
        "vehicle[1].url",
        "expected udpin://HOST:PORT",
        id="no-port",
    ),
    pytest.param(
        vehicle(1, url="udpout://0.0.0.0:14540"),
        "vehicle[1].url",
        "0.0.0.0 can only listen",
        id="out-any",
    ),
    pytest.param(
        vehicle(1, url="udpin://:14540"),
        "vehicle[1].url",
        "host is missing (0.0.0.0 listens",
        id="in-no-host",
    ),
    pytest.param(
        vehicle(1, url="udpin://[::1]:14540"),
        "vehicle[1].url",
        "is not a host name or IPv4 address",
        id="ipv6",
    ),
    pytest.param(
        vehicle(1, url="udp://bad host:14540"),
        "vehicle[1].url",
        "is not a host name",
        id="host-chars",
    ),
    pytest.param(
        vehicle(1, url="serial://ttyUSB0:57600"),
        "vehicle[1].url",
        "must start with '/'",
        id="serial-path",
    ),
    pytest.param(
        vehicle(1, url="serial:///dev/ttyUSB0"), "vehicle[1].url", "DEVICE:BAUD", id="serial-baud"
    ),
    pytest.param(
        vehicle(1, "autopilot = 'inav'"),
        "vehicle[1].autopilot (line 4)",
        "'inav' is not an autopilot; use one of px4, ardupilot, unknown",
        id="autopilot",
    ),
    pytest.param(
        vehicle(1, "home = { lat = 95.0, lon = 8.0, alt_amsl_m = 400.0 }"),
        "vehicle[1].home.lat (line 4)",
        "must be in [-90, 90], got 95.0",
        id="lat",
    ),
    pytest.param(
        vehicle(1, "home = { lat = 45.0, lon = -200.0, alt_amsl_m = 400.0 }"),
        "vehicle[1].home.lon",
        "must be in [-180, 180]",
        id="lon",
    ),
    pytest.param(
        vehicle(1, "home = { lat = 45.0, lon = 8.0 }"),
        "vehicle[1].home (line 4)",
        "missing 'alt_amsl_m'",
        id="home-alt",
    ),
    pytest.param(
        vehicle(1, "home = { lat = 'north', lon = 8.0, alt_amsl_m = 1.0 }"),
        "vehicle[1].home.lat",
        "must be a number",
        id="lat-type",
    ),
    pytest.param(
        vehicle(1, "home = [45.0, 8.0, 400.0]"),
        "vehicle[1].home",
        "must be a table",
        id="home-type",
    ),
    pytest.param(
        vehicle(1, "home = { lat = nan, lon = 8.0, alt_amsl_m = 1.0 }"),
        "vehicle[1].home.lat",
        "must be in [-90, 90]",
        id="lat-nan",
    ),
]


@pytest.mark.parametrize(("text", "where", "reason"), MALFORMED)
def test_malformed_files_name_the_file_the_place_and_the_reason(
    tmp_path: Path, text: str, where: str, reason: str
) -> None:
    """Each malformed fleet file is a FleetFileError with the path, the key/line and the reason."""
    path = tmp_path / "fleet.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(FleetFileError) as info:
        load_fleet_file(path)
    error = info.value
    assert isinstance(error, FleetError)
    assert error.path == str(path)
    assert where in error.where
    assert reason in error.reason
    assert str(error).startswith(f"{path}: {error.where}: ")


def test_a_missing_file_is_a_fleet_file_error(tmp_path: Path) -> None:
    """A path that does not exist fails with the path and 'cannot read'."""
    path = tmp_path / "nope.toml"
    with pytest.raises(FleetFileError, match="cannot read") as info:
        load_fleet_file(path)
    assert info.value.path == str(path)
