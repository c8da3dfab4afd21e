"""Which system answers on a URL, before MAVSDK (which would merge duplicates) sees it.

MAVSDK keys systems by system id only, so two vehicles announcing one id are silently merged
into one. :func:`probe_heartbeat` listens to a URL alone, as a ground station, and reads the
system id, component and autopilot of the first autopilot HEARTBEAT; the adapter refuses a
connection whose id is not the expected one, or that another vehicle of the hub already uses.
"""

from __future__ import annotations

import contextlib
import socket
import time
from dataclasses import dataclass
from urllib.parse import urlsplit

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from fleet import autopilots

__all__ = ["GCS_SYSTEM_ID", "ProbeResult", "probe_heartbeat"]

GCS_SYSTEM_ID = 245  # MAVSDK's ground-station default
OTHER_SYSID_GRACE_S = 1.0  # how long the probe waits for the expected sysid after another
PROBE_COMPONENT_ID = 191
MAV_TYPE_GCS = 6


@dataclass(frozen=True)
class ProbeResult:
    """The first autopilot HEARTBEAT heard on a URL."""

    sysid: int
    compid: int
    mav_autopilot: int
    mav_type: int


def _split_url(url: str) -> tuple[str, str, int]:
    """``(kind, host, port)`` of a MAVSDK URL; kind is udpin, udpout, tcpout or tcpin."""
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    kinds = {
        "udp": "udpin",
        "udpin": "udpin",
        "udpout": "udpout",
        "tcp": "tcpout",
        "tcpout": "tcpout",
        "tcpin": "tcpin",
    }
    if scheme not in kinds:
        raise ValueError(f"unsupported URL scheme {scheme!r} (udpin/udpout/tcpout/tcpin)")
    try:
        port = parts.port
    except ValueError as exc:
        raise ValueError(f"bad port in {url!r}") from exc
    if port is None:
        raise ValueError(f"no port in {url!r}")
    kind = kinds[scheme]
    host = parts.hostname or ("0.0.0.0" if kind in ("udpin", "tcpin") else "127.0.0.1")
    return kind, host, port


def probe_heartbeat(url: str, timeout_s: float, expected_sysid: int | None = None) -> ProbeResult:
    """Listen on ``url`` alone until an autopilot HEARTBEAT arrives (blocking; run in a thread).

    Sends a ground-station HEARTBEAT twice a second, as a GCS does, so that vehicles which
    answer whoever talks to them (``udpout``/``tcpout`` URLs) start sending. If
    ``expected_sysid`` is given, heartbeats of other systems are noted but the probe keeps
    listening for the expected one for up to :data:`OTHER_SYSID_GRACE_S` (or the timeout),
    then reports the other one.

    Raises
    ------
    ValueError
        The URL is not one this probe understands.
    TimeoutError
        No autopilot heartbeat within ``timeout_s``.
    OSError
        The socket could not be opened (port in use, connection refused).
    """
    kind, host, port = _split_url(url)
    end = time.monotonic() + max(0.0, timeout_s)
    mav = mavlink2.MAVLink(None, srcSystem=GCS_SYSTEM_ID, srcComponent=PROBE_COMPONENT_ID)
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    hello = mav.heartbeat_encode(MAV_TYPE_GCS, autopilots.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(
        mav
    )
    other: ProbeResult | None = None
    other_seen = 0.0
    sock: socket.socket
    server: socket.socket | None = None
    if kind in ("udpin", "udpout"):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if kind == "udpin":
            sock.bind((host, port))
    elif kind == "tcpout":
        sock = socket.create_connection((host, port), timeout=max(0.1, timeout_s))
    else:
        server = socket.create_server((host, port))
        server.settimeout(max(0.1, timeout_s))
        try:
            sock, _ = server.accept()
        except TimeoutError:
            server.close()
            raise
    try:
        next_hello = 0.0
        while True:
            now = time.monotonic()
            if other is not None and now >= other_seen + OTHER_SYSID_GRACE_S:
                return other
            if now >= end:
                if other is not None:
                    return other
                raise TimeoutError(f"no autopilot heartbeat on {url} within {timeout_s:.1f} s")
            if now >= next_hello and kind != "udpin":
                next_hello = now + 0.5
                with contextlib.suppress(OSError):
                    if kind == "udpout":
                        sock.sendto(hello, (host, port))
                    else:
                        sock.sendall(hello)
            sock.settimeout(max(0.01, min(0.25, end - now)))
            try:
                data = sock.recv(4096)
            except (TimeoutError, ConnectionRefusedError):
                continue  # ICMP "port unreachable" from a udpout target nobody listens on
            if not data and kind.startswith("tcp"):
                raise ConnectionError(f"{url} closed the connection")
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() != "HEARTBEAT":
                    continue
                if msg.autopilot == autopilots.MAV_AUTOPILOT_INVALID or msg.type == MAV_TYPE_GCS:
                    continue
                found = ProbeResult(
                    msg.get_srcSystem(), msg.get_srcComponent(), msg.autopilot, msg.type
                )
                if expected_sysid is None or found.sysid == expected_sysid:
                    return found
                if other is None:
                    other, other_seen = found, time.monotonic()
    finally:
        sock.close()
        if server is not None:
            server.close()
