"""MAVLink 2 over UDP for one simulated vehicle: parsing, command rules, ACKs and streams.

The vehicle listens on its own loopback UDP port and answers whoever talks to it (the URL a
ground station uses is ``udpout://127.0.0.1:<port>``), like an autopilot's UDP server port.
Several peers may talk to it at once (a probe and MAVSDK, say); streams go to every peer heard
from in the last :data:`PEER_TIMEOUT_S`, and a peer whose port has closed is dropped at the first
ICMP "port unreachable" (:func:`open_socket`).

What MAVSDK needs to treat it as an autopilot, as implemented here: HEARTBEAT from component 1
with a real MAV_AUTOPILOT; COMMAND_ACK for every COMMAND_LONG/COMMAND_INT it sends (including
MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION and MAV_CMD_SET_MESSAGE_INTERVAL, both sent right
after discovery); PARAM_VALUE echoes for PARAM_SET (PX4 takeoff altitude); MISSION_COUNT 0.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from fleet import autopilots as ap
from fleet.sim.faults import Faults
from fleet.sim.vehicle import ACCEPTED, DENIED, FAILED, UNSUPPORTED, Outcome, SimVehicle

log = logging.getLogger(__name__)

PEER_TIMEOUT_S = 10.0
#: Linux's IP_RECVERR (the socket module names it only on some builds)
IP_RECVERR = getattr(socket, "IP_RECVERR", 11)
MAX_STREAM_HZ = 20.0
INT32_MAX = 2**31 - 1

# MAV_CMD ids handled here.
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_CONDITION_YAW = 115
CMD_DO_SET_MODE = 176
CMD_DO_CHANGE_SPEED = 178
CMD_DO_REPOSITION = 192
CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MISSION_TYPE_FENCE = 1

# Message ids streamed (or sent on request).
MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_GPS_RAW_INT = 24
MSG_ATTITUDE = 30
MSG_GLOBAL_POSITION_INT = 33
MSG_BATTERY_STATUS = 147
MSG_AUTOPILOT_VERSION = 148
MSG_EKF_STATUS_REPORT = 193
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245

STREAMABLE = (
    MSG_SYS_STATUS,
    MSG_GPS_RAW_INT,
    MSG_ATTITUDE,
    MSG_GLOBAL_POSITION_INT,
    MSG_BATTERY_STATUS,
    MSG_EKF_STATUS_REPORT,
    MSG_HOME_POSITION,
    MSG_EXTENDED_SYS_STATE,
)
# Rates (Hz) a PX4 sends from power-on, and what "default rate" means for SET_MESSAGE_INTERVAL.
DEFAULT_RATES_HZ: dict[int, float] = {
    MSG_SYS_STATUS: 2.0,
    MSG_GPS_RAW_INT: 2.0,
    MSG_ATTITUDE: 10.0,
    MSG_GLOBAL_POSITION_INT: 10.0,
    MSG_BATTERY_STATUS: 1.0,
    MSG_HOME_POSITION: 0.5,
    MSG_EXTENDED_SYS_STATE: 2.0,
}
# ArduPilot REQUEST_DATA_STREAM groups (MAV_DATA_STREAM) -> the messages of ours they carry.
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    2: (MSG_SYS_STATUS, MSG_GPS_RAW_INT, MSG_EXTENDED_SYS_STATE),  # EXTENDED_STATUS
    6: (MSG_GLOBAL_POSITION_INT,),  # POSITION
    10: (MSG_ATTITUDE,),  # EXTRA1
    12: (MSG_BATTERY_STATUS, MSG_EKF_STATUS_REPORT),  # EXTRA3
}
DATA_STREAMS[0] = tuple(sorted({m for ms in DATA_STREAMS.values() for m in ms}))  # ALL

# SYS_STATUS sensor bits.
_SENSORS = 0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x8000 | 0x200000  # gyro accel mag baro gps motors ahrs
_SENSOR_GPS = 0x20
_SENSOR_PREARM = 0x10000000
_BASE_CUSTOM = 1
_BASE_AUTO = 4
_BASE_GUIDED = 8
_BASE_STABILIZE = 16
_BASE_MANUAL_INPUT = 64
_BASE_ARMED = 128


@dataclass
class _Param:
    name: str
    value: float
    is_int: bool
    on_set: Callable[[float], None] | None = None


def open_socket(host: str, port: int) -> socket.socket:
    """A vehicle's UDP socket, bound, with ICMP errors queued (IP_RECVERR) so that
    :meth:`VehicleLink.error_received` learns which peer went away.

    Why: a closed peer's port is soon another socket's -- in a test run, often a ground
    station of another fleet whose vehicles use the same sysids. Streamed to for
    :data:`PEER_TIMEOUT_S`, it would hear this vehicle as one of its own (an ArduCopter d2
    showing a PX4 mode number: the suite's false takeovers on three workers).
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with contextlib.suppress(OSError):  # not Linux: peers time out as before
            sock.setsockopt(socket.SOL_IP, IP_RECVERR, 1)
        sock.bind((host, port))
    except BaseException:
        sock.close()
        raise
    return sock


@dataclass
class VehicleLink(asyncio.DatagramProtocol):
    """The MAVLink side of one :class:`SimVehicle`; :meth:`tick` is called by the runner."""

    vehicle: SimVehicle
    faults: Faults
    clock: Callable[[], float] = time.monotonic
    transport: asyncio.DatagramTransport | None = None
    #: the transport's socket when made by :func:`open_socket` (its ICMP error queue is read)
    sock: socket.socket | None = None
    peers: dict[tuple[str, int], float] = field(default_factory=dict)
    rates_hz: dict[int, float] = field(default_factory=dict)
    next_due: dict[int, float] = field(default_factory=dict)
    rebooting_until_s: float = 0.0
    received: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        sysid = self.vehicle.sysid
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self._reset_streams()
        self.params = self._make_params()
        self._next_heartbeat = 0.0
        self._announced_mode = self.vehicle.custom_mode
        self._fence_upload: tuple[int, list[tuple[float, float]]] | None = None
        self._last_step = self.clock()
        # The runner's loop and a test thread (fault injection: reboot) may both touch state.
        self.lock = threading.RLock()

    # ---- set-up -------------------------------------------------------------------------
    @property
    def port(self) -> int:
        assert self.transport is not None
        sockname = self.transport.get_extra_info("sockname")
        return int(sockname[1])

    @property
    def url(self) -> str:
        """The MAVSDK connection URL of this vehicle."""
        return f"udpout://127.0.0.1:{self.port}"

    def _reset_streams(self) -> None:
        self.rates_hz = {} if not self.vehicle.is_px4 else dict(DEFAULT_RATES_HZ)
        self.next_due = {}

    def _make_params(self) -> dict[str, _Param]:
        v = self.vehicle
        cfg = v.config

        def setter(attr: str, scale: float = 1.0) -> Callable[[float], None]:
            return lambda value: setattr(cfg, attr, value * scale)

        def vehicle_setter(
            attr: str, kind: Callable[[float], Any] = float
        ) -> Callable[[float], None]:
            return lambda value: setattr(v, attr, kind(value))

        def speed(name: str, attr: str, scale: float) -> _Param:
            # a parameter of the kinematics (None resolved by SimConfig: a float here)
            return _Param(name, float(getattr(cfg, attr)) * scale, False, setter(attr, 1 / scale))

        if v.is_px4:
            params = [
                _Param("MAV_SYS_ID", float(v.sysid), True),
                _Param("MIS_TAKEOFF_ALT", cfg.takeoff_alt_m, False, setter("takeoff_alt_m")),
                speed("RTL_RETURN_ALT", "rtl_alt_m", 1.0),
                speed("MPC_XY_CRUISE", "max_speed_m_s", 1.0),
                _Param("MPC_XY_VEL_MAX", max(12.0, float(cfg.max_speed_m_s or 0.0)), False),
                speed("MPC_Z_V_AUTO_UP", "climb_rate_m_s", 1.0),
                speed("MPC_Z_V_AUTO_DN", "descent_rate_m_s", 1.0),
                speed("MPC_ACC_HOR", "accel_m_s2", 1.0),
                speed("MPC_ACC_DOWN_MAX", "accel_z_m_s2", 1.0),
                speed("MPC_TKO_SPEED", "takeoff_rate_m_s", 1.0),
                _Param("COM_DISARM_PRFLT", cfg.auto_disarm_s, False, setter("auto_disarm_s")),
                _Param("GF_MAX_VER_DIST", 0.0, False, vehicle_setter("fence_ceiling_m")),
            ]
        else:
            params = [
                _Param("SYSID_THISMAV", float(v.sysid), True),
                _Param("PILOT_TKOFF_ALT", cfg.takeoff_alt_m * 100, False),
                _Param(
                    "RTL_ALT",
                    float(round((cfg.rtl_alt_m or 0.0) * 100)),
                    True,  # AP_Int32, centimetres
                    setter("rtl_alt_m", 0.01),
                ),
                speed("WPNAV_SPEED", "max_speed_m_s", 100.0),
                speed("WPNAV_SPEED_UP", "climb_rate_m_s", 100.0),
                speed("WPNAV_SPEED_DN", "descent_rate_m_s", 100.0),
                speed("WPNAV_ACCEL", "accel_m_s2", 100.0),
                speed("WPNAV_ACCEL_Z", "accel_z_m_s2", 100.0),
                _Param("DISARM_DELAY", cfg.auto_disarm_s, True, setter("auto_disarm_s")),
                _Param("FENCE_ALT_MAX", 100.0, False, vehicle_setter("fence_ceiling_m")),
                _Param("FENCE_TYPE", 7.0, True),
                _Param("FENCE_ENABLE", 0.0, True, vehicle_setter("fence_enabled", bool)),
            ]
        return {p.name: p for p in params}

    # ---- asyncio.DatagramProtocol -------------------------------------------------------
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable from a peer that went away: drop it now (the queue must be
        # read anyway, or the socket stays readable with nothing to read)
        log.debug("sysid %d: UDP error %s", self.vehicle.sysid, exc)
        sock = self.sock
        if sock is None:
            return
        while True:
            try:
                _, _, _, addr = sock.recvmsg(1, 512, socket.MSG_ERRQUEUE)
            except OSError:  # BlockingIOError: the queue is empty
                return
            with self.lock:
                if self.peers.pop(tuple(addr[:2]), None) is not None:
                    log.debug("sysid %d: peer %s gone", self.vehicle.sysid, addr)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        with self.lock:
            self._datagram(data, addr)

    def _datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        now = self.clock()
        if now < self.rebooting_until_s or self.faults.drops():
            return
        try:
            messages = self.parser.parse_buffer(data) or []
        except mavlink2.MAVError:
            return
        self.peers[addr] = now
        for msg in messages:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                continue
            self.received[kind] = self.received.get(kind, 0) + 1
            target = getattr(msg, "target_system", 0)
            if target not in (0, self.vehicle.sysid):
                continue
            try:
                self._handle(msg, now)
            except Exception:  # a malformed request must not kill the vehicle
                log.exception("sysid %d: error handling %s", self.vehicle.sysid, kind)
        self.announce_mode()

    def announce_mode(self) -> None:
        """ArduCopter sends a HEARTBEAT at every mode change (``Copter::set_mode``), so a
        mode that lasts a few milliseconds still shows in one; PX4 only at its rate. Call
        with :attr:`lock` held, after anything that may change the mode."""
        v = self.vehicle
        if v.is_px4 or v.custom_mode == self._announced_mode:
            return
        if self.clock() < self.rebooting_until_s or not self.peers:
            return
        while v.statustexts:  # a failsafe says why before it switches (send_text, set_mode)
            severity, text = v.statustexts.pop(0)
            self._statustext(text, severity)
        self._send(self._heartbeat())

    # ---- sending ------------------------------------------------------------------------
    def _send(self, msg: Any) -> None:
        with self.lock:
            self._send_locked(msg)

    def _send_locked(self, msg: Any) -> None:
        if self.transport is None or self.clock() < self.rebooting_until_s:
            return
        data = msg.pack(self.mav)
        now = self.clock()
        for addr, seen in list(self.peers.items()):
            if now - seen > PEER_TIMEOUT_S:
                del self.peers[addr]
                continue
            if self.faults.drops():
                continue
            self.transport.sendto(data, addr)

    def _ack(self, msg: Any, command: int, result: int) -> None:
        if command in self.faults.drop_acks:
            return
        if command in self.faults.drop_next_ack:
            self.faults.drop_next_ack.discard(command)
            return
        ack = self.mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        delay = self.faults.ack_delay_s
        if delay > 0.0:
            asyncio.get_running_loop().call_later(delay, self._send, ack)
        else:
            self._send(ack)

    def _statustext(self, text: str, severity: int = 3) -> None:
        self._send(self.mav.statustext_encode(severity, text.encode()[:50]))

    # ---- incoming -----------------------------------------------------------------------
    def _handle(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            self._command(msg, now, via_int=False)
        elif kind == "COMMAND_INT":
            self._command(msg, now, via_int=True)
        elif kind == "SET_MODE":
            main, sub = ap.px4_decode_custom_mode(msg.custom_mode)
            mode = main if self.vehicle.is_px4 else msg.custom_mode
            outcome = self.vehicle.cmd_set_mode(mode, sub, now)
            self._ack(msg, 11, outcome.result)
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            self._position_target(msg)
        elif kind == "REQUEST_DATA_STREAM":
            rate = float(msg.req_message_rate) if msg.start_stop else 0.0
            for msg_id in DATA_STREAMS.get(msg.req_stream_id, ()):
                self._set_rate(msg_id, rate)
        elif kind == "PARAM_REQUEST_LIST":
            for index, param in enumerate(self.params.values()):
                self._send_param(param, index)
        elif kind == "PARAM_REQUEST_READ":
            self._param_read(msg)
        elif kind == "PARAM_SET":
            self._param_set(msg)
        elif kind == "MISSION_REQUEST_LIST":
            self._send(
                self.mav.mission_count_encode(
                    msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
                )
            )
        elif kind == "MISSION_CLEAR_ALL":
            if msg.mission_type == MISSION_TYPE_FENCE:
                self.vehicle.fence = None
            self._send(
                self.mav.mission_ack_encode(
                    msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
                )
            )
        elif kind == "MISSION_COUNT" and msg.mission_type == MISSION_TYPE_FENCE:
            # a fence upload: ask for each vertex in turn, then ACK (the mission protocol)
            self._fence_upload = (int(msg.count), [])
            self._next_fence_item(msg)
        elif kind == "MISSION_ITEM_INT" and msg.mission_type == MISSION_TYPE_FENCE:
            if self._fence_upload is not None and msg.seq == len(self._fence_upload[1]):
                self._fence_upload[1].append((msg.x / 1e7, msg.y / 1e7))
                self._next_fence_item(msg)
        elif kind == "PING" and msg.target_system == 0:
            self._send(
                self.mav.ping_encode(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
            )
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self._send(self.mav.timesync_encode(time.monotonic_ns(), msg.ts1))

    def _next_fence_item(self, msg: Any) -> None:
        assert self._fence_upload is not None
        count, vertices = self._fence_upload
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if len(vertices) < count:
            request = self.mav.mission_request_int_encode(*peer, len(vertices), MISSION_TYPE_FENCE)
            self._send(request)
            return
        self.vehicle.fence = vertices or None
        self._fence_upload = None
        self._send(self.mav.mission_ack_encode(*peer, 0, MISSION_TYPE_FENCE))

    def _command(self, msg: Any, now: float, via_int: bool) -> None:
        delay = self.faults.command_delay_s
        switch = self.faults.switch_before.pop(int(msg.command), None)
        if switch is not None:
            self.vehicle.take_over(switch)
            self.announce_mode()
            delay += self.faults.switch_lead_s
        if delay > 0.0:
            asyncio.get_running_loop().call_later(delay, self._late_command, msg, via_int)
            return
        self._run_command(msg, now, via_int)

    def _late_command(self, msg: Any, via_int: bool) -> None:
        with self.lock:
            self._run_command(msg, self.clock(), via_int)
            self.announce_mode()

    def _run_command(self, msg: Any, now: float, via_int: bool) -> None:
        cmd = int(msg.command)
        if cmd in self.faults.refuse:
            self._ack(msg, cmd, self.faults.refuse[cmd])
            return
        outcome = self._execute(cmd, msg, now, via_int)
        if outcome.text:
            self._statustext(outcome.text)
        self._ack(msg, cmd, outcome.result)
        if cmd == CMD_PREFLIGHT_REBOOT_SHUTDOWN and outcome.result == ACCEPTED:
            asyncio.get_running_loop().call_later(0.1, self.reboot, 1.0)

    def _execute(self, cmd: int, msg: Any, now: float, via_int: bool) -> Outcome:
        v = self.vehicle
        p1, p2, p3, p4 = msg.param1, msg.param2, msg.param3, msg.param4
        if cmd == CMD_COMPONENT_ARM_DISARM:
            return v.cmd_arm(p1 > 0.5, force=abs(p2 - 21196.0) < 0.5, now_s=now)
        if cmd == CMD_DO_SET_MODE:
            return v.cmd_set_mode(int(p2), int(p3), now)
        if cmd == CMD_NAV_TAKEOFF:
            alt = _finite(msg.z if via_int else msg.param7)
            if v.is_px4:
                return v.cmd_takeoff(alt, relative=False, now_s=now)
            if via_int and msg.frame not in (3, 6):
                return Outcome(DENIED)
            return v.cmd_takeoff(alt, relative=True, now_s=now)
        if cmd == CMD_NAV_LAND:
            return v.cmd_land()
        if cmd == CMD_NAV_RETURN_TO_LAUNCH:
            return v.cmd_rtl(now)
        if cmd == CMD_DO_REPOSITION:
            if via_int:
                lat = None if msg.x == INT32_MAX else msg.x / 1e7
                lon = None if msg.y == INT32_MAX else msg.y / 1e7
                alt, frame = _finite(msg.z), int(msg.frame)
            else:
                lat, lon, alt, frame = (
                    _finite(msg.param5),
                    _finite(msg.param6),
                    _finite(msg.param7),
                    0,
                )
            return v.cmd_reposition(lat, lon, alt, _finite(p4), frame, via_command_int=via_int)
        if cmd == CMD_CONDITION_YAW:
            return v.cmd_condition_yaw(p1, p3, relative=p4 > 0.5)
        if cmd == CMD_DO_CHANGE_SPEED:
            if p2 > 0:
                v.config.max_speed_m_s = float(p2)
            return Outcome(ACCEPTED)
        if cmd == CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(p1), p2
            if msg_id == MSG_HEARTBEAT and interval_us > 0:
                # ArduPilot streams HEARTBEAT like any message; PX4 keeps it at its own rate
                # (mavlink_receiver.cpp refuses a HEARTBEAT interval)
                if v.is_px4:
                    return Outcome(FAILED)
                v.config.heartbeat_hz = min(1e6 / interval_us, MAX_STREAM_HZ)
                return Outcome(ACCEPTED)
            if msg_id not in STREAMABLE:
                return Outcome(DENIED)
            if interval_us < 0:
                rate = 0.0
            elif interval_us == 0:
                rate = DEFAULT_RATES_HZ.get(msg_id, 1.0)
            else:
                rate = 1e6 / interval_us
            self._set_rate(msg_id, rate)
            return Outcome(ACCEPTED)
        if cmd == CMD_GET_MESSAGE_INTERVAL:
            rate = self.rates_hz.get(int(p1), 0.0)
            interval = int(1e6 / rate) if rate > 0 else -1
            self._send(self.mav.message_interval_encode(int(p1), interval))
            return Outcome(ACCEPTED)
        if cmd == CMD_REQUEST_MESSAGE:
            return self._send_requested(int(p1), now)
        if cmd == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._send_requested(MSG_AUTOPILOT_VERSION, now)
        if cmd == CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if int(p1) != 1:
                return Outcome(UNSUPPORTED)
            return Outcome(DENIED, "Reboot denied: armed") if v.armed else Outcome(ACCEPTED)
        return Outcome(UNSUPPORTED)

    def _position_target(self, msg: Any) -> None:
        mask = int(msg.type_mask)
        pos_ignored = mask & 0x7 == 0x7
        lat = None if pos_ignored else msg.lat_int / 1e7
        lon = None if pos_ignored else msg.lon_int / 1e7
        alt = None if pos_ignored else float(msg.alt)
        yaw = None if mask & 0x400 else float(msg.yaw)
        # Never acknowledged; silently dropped unless GUIDED and armed (ArduCopter).
        self.vehicle.position_target(lat, lon, alt, int(msg.coordinate_frame), yaw)

    def _set_rate(self, msg_id: int, rate_hz: float) -> None:
        if rate_hz <= 0.0:
            self.rates_hz.pop(msg_id, None)
        else:
            self.rates_hz[msg_id] = min(rate_hz, MAX_STREAM_HZ)
        self.next_due.pop(msg_id, None)

    def _send_requested(self, msg_id: int, now: float) -> Outcome:
        if msg_id == MSG_AUTOPILOT_VERSION:
            self._send(self._autopilot_version())
            return Outcome(ACCEPTED)
        if msg_id in STREAMABLE:
            built = self._build(msg_id, now)
            if built is None:
                return Outcome(DENIED)
            self._send(built)
            return Outcome(ACCEPTED)
        return Outcome(UNSUPPORTED)

    # ---- parameters ---------------------------------------------------------------------
    def _encode_param(self, param: _Param) -> tuple[float, int]:
        if not param.is_int:
            return param.value, 9  # MAV_PARAM_TYPE_REAL32
        if self.vehicle.is_px4:  # PX4 encodes integers bytewise in the float
            return struct.unpack("<f", struct.pack("<i", int(param.value)))[0], 6  # INT32
        return float(int(param.value)), 6  # ArduPilot: C cast

    def _decode_param(self, param: _Param, raw: float) -> float:
        if param.is_int and self.vehicle.is_px4:
            return float(struct.unpack("<i", struct.pack("<f", raw))[0])
        return float(int(raw)) if param.is_int else float(raw)

    def _send_param(self, param: _Param, index: int) -> None:
        value, kind = self._encode_param(param)
        self._send(
            self.mav.param_value_encode(param.name.encode(), value, kind, len(self.params), index)
        )

    def _param_read(self, msg: Any) -> None:
        names = list(self.params)
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if msg.param_index >= 0 and msg.param_index < len(names):
            name = names[msg.param_index]
        if name in self.params:
            self._send_param(self.params[name], names.index(name))

    def _param_set(self, msg: Any) -> None:
        name = msg.param_id.rstrip("\x00")
        param = self.params.get(name)
        if param is None:
            return  # unknown parameter: real autopilots stay silent
        param.value = self._decode_param(param, msg.param_value)
        if param.on_set is not None:
            param.on_set(param.value)
        self._send_param(param, list(self.params).index(name))

    # ---- periodic -----------------------------------------------------------------------
    def tick(self, now: float) -> None:
        """Advance physics and send whatever stream is due."""
        with self.lock:
            self._tick(now)

    def _tick(self, now: float) -> None:
        dt = max(0.0, min(now - self._last_step, 0.5))
        self._last_step = now
        if dt > 0.0:
            self.vehicle.step(dt, now)
        if now < self.rebooting_until_s or not self.peers:
            return
        while self.vehicle.statustexts:
            severity, text = self.vehicle.statustexts.pop(0)
            self._statustext(text, severity)
        self.announce_mode()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0 / self.vehicle.config.heartbeat_hz
            self._send(self._heartbeat())
        for msg_id, rate in list(self.rates_hz.items()):
            due = self.next_due.get(msg_id, now)
            if now >= due:
                self.next_due[msg_id] = max(due + 1.0 / rate, now)
                built = self._build(msg_id, now)
                if built is not None:
                    self._send(built)

    def reboot(self, duration_s: float = 1.0) -> None:
        """Silent for ``duration_s``, then back with power-on state (and streams)."""
        with self.lock:
            now = self.clock()
            self.rebooting_until_s = now + duration_s
            self.vehicle.reboot(now + duration_s)
            self._reset_streams()

    # ---- message builders ---------------------------------------------------------------
    def _heartbeat(self) -> Any:
        v = self.vehicle
        base = _BASE_CUSTOM | _BASE_STABILIZE
        if v.is_px4:
            main, _ = ap.px4_decode_custom_mode(v.custom_mode)
            if main == ap.PX4_MAIN_AUTO:
                base |= _BASE_AUTO | _BASE_GUIDED
            autopilot = ap.MAV_AUTOPILOT_PX4
        else:
            base |= _BASE_MANUAL_INPUT
            if v.mode_name in ("guided", "loiter", "rtl", "auto", "poshold", "brake"):
                base |= _BASE_GUIDED
            autopilot = ap.MAV_AUTOPILOT_ARDUPILOTMEGA
        if v.armed:
            base |= _BASE_ARMED
        status = 4 if v.in_air else 3  # MAV_STATE_ACTIVE / STANDBY
        self._announced_mode = v.custom_mode
        return self.mav.heartbeat_encode(2, autopilot, base, v.custom_mode, status, 3)

    def _time_boot_ms(self, now: float) -> int:
        return int(self.vehicle.uptime_s(now) * 1000) & 0xFFFFFFFF

    def _build(self, msg_id: int, now: float) -> Any | None:
        v = self.vehicle
        pos = v.position()
        lat_i, lon_i = round(pos.lat * 1e7), round(pos.lon * 1e7)
        ve, vn, vu = v.vel_enu
        if msg_id == MSG_GLOBAL_POSITION_INT:
            if v.is_px4 and not v.gps_fix(now):
                return None  # PX4 sends no global position without one
            if not v.ekf_origin(now):
                lat_i = lon_i = 0  # ArduCopter before the EKF origin
            return self.mav.global_position_int_encode(
                self._time_boot_ms(now),
                lat_i,
                lon_i,
                int(pos.alt_amsl_m * 1000),
                int((v.up_m - v.home_enu[2]) * 1000),
                int(vn * 100),
                int(ve * 100),
                int(-vu * 100),
                round(v.heading_deg * 100) % 36000,
            )
        if msg_id == MSG_GPS_RAW_INT:
            fix = 3 if v.gps_fix(now) else (1 if v.config.has_gps else 0)
            cog = int(math.degrees(math.atan2(ve, vn)) % 360 * 100)
            return self.mav.gps_raw_int_encode(
                int(now * 1e6),
                fix,
                lat_i if fix == 3 else 0,
                lon_i if fix == 3 else 0,
                int(pos.alt_amsl_m * 1000),
                80,
                120,
                int(math.hypot(ve, vn) * 100),
                cog,
                14 if fix == 3 else 0,
            )
        if msg_id == MSG_ATTITUDE:
            yaw = math.radians((v.heading_deg + 180.0) % 360.0 - 180.0)
            return self.mav.attitude_encode(self._time_boot_ms(now), 0.0, 0.0, yaw, 0.0, 0.0, 0.0)
        if msg_id == MSG_SYS_STATUS:
            health = _SENSORS if v.gps_fix(now) else _SENSORS & ~_SENSOR_GPS
            armable = v.gps_fix(now) if v.is_px4 else v.ekf_uses_gps(now)
            if armable:
                health |= _SENSOR_PREARM
            present = _SENSORS | _SENSOR_PREARM
            return self.mav.sys_status_encode(
                present,
                present,
                health,
                200,
                round(v.battery.voltage() * 1000.0),
                min(32767, round(v.battery.current_a() * 100.0)),
                v.battery.remaining_reported(),
                0,
                0,
                0,
                0,
                0,
                0,
            )
        if msg_id == MSG_BATTERY_STATUS:
            # the fields each autopilot fills, and how (fleet.sim.battery)
            return self.mav.battery_status_encode(*v.battery.battery_status_args())
        if msg_id == MSG_HOME_POSITION:
            if not v.ekf_origin(now):
                return None
            home = v.home_position()
            return self.mav.home_position_encode(
                round(home.lat * 1e7),
                round(home.lon * 1e7),
                int(home.alt_amsl_m * 1000),
                0.0,
                0.0,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                int(now * 1e6),
            )
        if msg_id == MSG_EXTENDED_SYS_STATE:
            return self.mav.extended_sys_state_encode(0, v.landed_state())
        if msg_id == MSG_EKF_STATUS_REPORT:
            flags = 0x1 | 0x2 | 0x4  # attitude, velocity
            if v.ekf_origin(now):
                flags |= 0x8 | 0x20 | 0x100  # pos horiz rel, vert abs, pred rel
            if v.ekf_uses_gps(now):
                flags |= 0x10 | 0x200  # POS_HORIZ_ABS, PRED_POS_HORIZ_ABS
            return self.mav.ekf_status_report_encode(flags, 0.1, 0.1, 0.1, 0.1, 0.0)
        return None

    def _autopilot_version(self) -> Any:
        v = self.vehicle
        caps = 0x1 | 0x2 | 0x4 | 0x8 | 0x100 | 0x2000  # mission float/int, command int, ...
        if v.is_px4:
            caps |= 0x10  # PARAM_ENCODE_BYTEWISE
            version = (1 << 24) | (15 << 16) | (0 << 8) | 255
        else:
            caps |= 0x20000  # PARAM_ENCODE_C_CAST
            version = (4 << 24) | (7 << 16) | (0 << 8) | 0
        uid = 0x5A17_0000_0000 + v.sysid
        return self.mav.autopilot_version_encode(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, [0] * 18
        )


def _finite(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None
