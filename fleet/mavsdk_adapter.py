"""Vehicles through MAVSDK 4 (the native ``mavsdk`` binding, not the gRPC one).

One :class:`fleet.mavsdk_hub.MavsdkHub` per fleet owns the single ``Mavsdk`` instance, a
thread pool sized for the fleet and the register of system ids; one :class:`MavsdkVehicle` per
vehicle (``MavsdkVehicle(hub, spec)``) owns one connection (URL) and implements
:class:`fleet.adapter.VehicleAdapter`; :mod:`fleet.mavsdk_telemetry` turns MAVSDK's cached
telemetry into the fleet's values.

What MAVSDK 4.1 does not do for us, and is done here:

* **System ids.** MAVSDK keys systems by system id only, so two vehicles announcing the same id
  are silently merged into one. Before a URL is handed to MAVSDK, :mod:`fleet.probe` listens
  to it alone and reads the system id of its autopilot; a connection whose id differs
  from the expected one fails (:class:`ConnectionFailed`), one whose id another vehicle of the
  hub already uses is refused (:class:`DuplicateSystemId`) and never reaches MAVSDK.
* **Liveness.** MAVSDK keeps sending commands to a system whose heartbeats stopped. Every
  HEARTBEAT is time-stamped (:mod:`fleet.vehicle_messages`, a MavlinkDirect subscription, with
  the modes and STATUSTEXTs the vehicle sends); :meth:`heartbeat_age_s` is the
  raw age the watchdog judges, and commands are refused with :class:`VehicleLost` once it
  exceeds ``lost_after_s``.
* **Deadlines.** Commands use MAVSDK's callback (``*_async``) variants, so a command waiting for
  its ACK holds no thread: a goto to 24 vehicles goes out at once. Calls that only exist as
  blocking ones (adding a connection, the takeoff-altitude parameter, the probe) run on the
  hub's own executor, sized ``2 * max_vehicles + 4``. Each command has one deadline covering
  its bounded retries and raises :class:`CommandError` (the MAVSDK result) or
  :class:`CommandTimeout`; a command whose ACK was lost but whose effect shows in telemetry
  (armed, in air) counts as done.
* **Telemetry.** :meth:`MavsdkVehicle.telemetry` reads MAVSDK's cached values on demand
  (:func:`fleet.mavsdk_telemetry.cached_values`); subscribing to each stream instead costs
  ~700 Python callbacks a second at 24 vehicles, which MAVSDK's callback queue dropped on 2
  cores. Armed and flight mode come from
  the latest HEARTBEAT (native mode names), or from an arm/disarm ACK newer than it.
* **ArduPilot streams.** ArduPilot sends only HEARTBEAT until asked, and MAVSDK 4.1 does not ask
  for SYS_STATUS and friends, so after connecting (and after every reconnection, e.g. a
  reboot) the adapter sets message intervals and requests the data streams.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

import mavsdk
from mavsdk.plugins.action import Action, ActionError, ActionResult
from mavsdk.plugins.geofence import FenceType, Geofence, GeofenceData, GeofenceError
from mavsdk.plugins.geofence import Point as FencePoint
from mavsdk.plugins.geofence import Polygon as FencePolygon
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkDirectResult, MavlinkMessage
from mavsdk.plugins.param import Param, ParamError
from mavsdk.plugins.telemetry import Telemetry

from fleet import autopilots
from fleet.adapter import VehicleAdapter
from fleet.autopilots import COPTER_MODE_NUMBERS, COPTER_NOT_ARMABLE, Flavour
from fleet.endurance import ConsumptionEstimator
from fleet.errors import (
    CommandError,
    CommandTimeout,
    ConnectionFailed,
    DuplicateSystemId,
    VehicleLost,
)
from fleet.mavsdk_callbacks import newest_callback, result_callback, threadsafe_setter
from fleet.mavsdk_hub import MavsdkHub
from fleet.mavsdk_telemetry import (
    cached_values,
    distance_m,
    finite_or_none,
    geo_position,
    gps_fix,
)
from fleet.native_calls import NativeCalls
from fleet.probe import GCS_SYSTEM_ID, ProbeResult, probe_heartbeat
from fleet.types import (
    Autopilot,
    GotoTarget,
    HealthState,
    ModeSeen,
    Performance,
    StatusText,
    VehicleSpec,
)
from fleet.types import Telemetry as TelemetrySnapshot
from fleet.vehicle_messages import VehicleMessages

log = logging.getLogger(__name__)

T = TypeVar("T")

#: HEARTBEAT rate asked of every autopilot (1 Hz by default on both): a mode a pilot or a
#: failsafe chose shows within a quarter of a second, not a whole second.
HEARTBEAT_HZ = 4.0
#: MAV_SEVERITY_WARNING: a refusal's STATUSTEXT is this or worse (ArduPilot sends its PreArm
#: and Arm failures as CRITICAL, PX4 its preflight failures as CRITICAL or WARNING).
SEVERITY_WARNING = 4
#: How long a refused command waits for the STATUSTEXT that says why (it may trail the ACK).
REASON_WAIT_S = 0.3
#: PX4 sends HEARTBEAT at a fixed 1 Hz (it refuses another interval) but streams
#: CURRENT_MODE on request: the adapter takes the mode from whichever came last.
MSG_CURRENT_MODE = 436

# Results worth another attempt: no answer, link trouble, autopilot busy.
_RETRYABLE = {
    ActionResult.TIMEOUT,
    ActionResult.CONNECTION_ERROR,
    ActionResult.BUSY,
    ActionResult.UNKNOWN,
    ActionResult.NO_SYSTEM,
}
_MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}
# Messages an ArduPilot must be asked for (id -> rate multiplier of ``stream_rate_hz``).
_ARDUPILOT_MESSAGES = {
    1: 0.5,  # SYS_STATUS
    24: 0.5,  # GPS_RAW_INT
    30: 1.0,  # ATTITUDE
    33: 1.0,  # GLOBAL_POSITION_INT
    147: 0.2,  # BATTERY_STATUS
    193: 0.2,  # EKF_STATUS_REPORT
    242: 0.1,  # HOME_POSITION
    245: 0.5,  # EXTENDED_SYS_STATE
}
# REQUEST_DATA_STREAM groups (MAV_DATA_STREAM): EXTENDED_STATUS, POSITION, EXTRA1, EXTRA3.
_ARDUPILOT_DATA_STREAMS = (2, 6, 10, 12)


# --------------------------------------------------------------------------------------------
# One vehicle
# --------------------------------------------------------------------------------------------
class MavsdkVehicle:
    """One vehicle through MAVSDK; implements :class:`fleet.adapter.VehicleAdapter`.

    Parameters
    ----------
    hub
        The fleet's :class:`MavsdkHub`.
    spec
        Vehicle id, URL, expected system id (``None``: take whatever answers) and autopilot
        (the HEARTBEAT decides; a differing spec is logged).
    command_timeout_s
        Deadline of one command, all its retries included.
    attempts
        Attempts per command (MAVSDK itself retransmits within each attempt).
    lost_after_s
        Heartbeat age beyond which commands raise :class:`VehicleLost`.
    stream_rate_hz
        Position/attitude rate asked of autopilots that need asking (ArduPilot).
    consumption_window_s
        Seconds of battery percentages the time-remaining estimate looks back over, for
        autopilots that do not report one (ArduPilot's analog monitor).
    """

    def __init__(
        self,
        hub: MavsdkHub,
        spec: VehicleSpec,
        *,
        command_timeout_s: float = 8.0,
        attempts: int = 3,
        lost_after_s: float = 3.0,
        stream_rate_hz: float = 5.0,
        consumption_window_s: float = 120.0,
    ) -> None:
        if command_timeout_s <= 0:
            raise ValueError(f"command_timeout_s must be > 0, got {command_timeout_s}")
        if attempts < 1:
            raise ValueError(f"attempts must be >= 1, got {attempts}")
        if lost_after_s <= 0:
            raise ValueError(f"lost_after_s must be > 0, got {lost_after_s}")
        if stream_rate_hz <= 0:
            raise ValueError(f"stream_rate_hz must be > 0, got {stream_rate_hz}")
        self._hub = hub
        self.spec = spec
        self.command_timeout_s = command_timeout_s
        self.attempts = int(attempts)
        self.stream_rate_hz = stream_rate_hz
        self._messages = VehicleMessages(
            spec.vehicle_id,
            hub.lock,
            autopilots.flavour_for(spec.autopilot),
            lost_after_s,
            self._heartbeats_back,
        )
        self._system: Any = None
        self._action: Action | None = None
        self._telemetry: Telemetry | None = None
        self._direct: MavlinkDirect | None = None
        self._connection: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._arm_acked: tuple[float, bool] | None = None  # (when, armed) of the last ACK
        self._param: Param | None = None
        self._geofence: Geofence | None = None
        self._cruise_read: float | None = None  # the cruise speed before set_cruise_speed
        self._rtl_read: float | None = None  # the return altitude parameter before any change
        self._performance: Performance = self._flavour.default_performance
        #: the target of the last goto it took, until a hold, return, landing or take-off
        self._flying_to: GotoTarget | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._calls = NativeCalls()  # blocking parameter / geofence calls still running
        self._extra = {"vehicle_id": spec.vehicle_id}
        # the window's first sixth gives no estimate: a rate needs some fall to measure
        self._consumption = ConsumptionEstimator(
            consumption_window_s, min_span_s=consumption_window_s / 6.0
        )

    # ---- identity -----------------------------------------------------------------------
    @property
    def vehicle_id(self) -> str:
        return self.spec.vehicle_id

    @property
    def autopilot(self) -> Autopilot:
        return self._flavour.autopilot

    @property
    def flavour(self) -> Flavour:
        return self._flavour

    @property
    def sysid(self) -> int | None:
        """The system id discovered on connect (``None`` before)."""
        return self._sysid

    @property
    def system_id(self) -> int | None:
        """Same as :attr:`sysid` (the name :class:`fleet.manager.Fleet` looks for)."""
        return self._sysid

    @property
    def connected(self) -> bool:
        return self._system is not None

    @property
    def performance(self) -> Performance:
        """Speeds and accelerations read from the vehicle's parameters at connect (its
        autopilot's defaults where a parameter could not be read)."""
        return self._performance

    # ---- connection ---------------------------------------------------------------------
    async def connect(self, timeout_s: float) -> None:
        """Probe the URL, check the system id, hand it to MAVSDK and subscribe telemetry.

        Raises :class:`ConnectionFailed` (bad URL, nothing answering within ``timeout_s``,
        wrong system id, MAVSDK refusing the URL) or :class:`DuplicateSystemId`.
        """
        if self._system is not None:
            return
        if self._hub.closed:
            raise ConnectionFailed(self.vehicle_id, self.spec.url, "the MAVSDK hub is closed")
        loop = asyncio.get_running_loop()
        self._loop = loop
        end = loop.time() + timeout_s
        url, vid = self.spec.url, self.vehicle_id
        serial = url.lower().startswith("serial")
        try:
            if serial:
                # A serial port cannot be opened twice, so it cannot be probed before MAVSDK
                # opens it: the fleet file's sysid is trusted, the flavour taken from MAVSDK.
                if self.spec.sysid is None:
                    raise ValueError("a serial link needs the vehicle's sysid in the fleet file")
                probe = ProbeResult(self.spec.sysid, 1, autopilots.MAV_AUTOPILOT_INVALID, 0)
            else:
                probe = await self._hub.run(probe_heartbeat, url, timeout_s, self.spec.sysid)
        except ValueError as exc:
            raise ConnectionFailed(vid, url, str(exc)) from exc
        except TimeoutError as exc:
            raise ConnectionFailed(vid, url, f"no heartbeat within {timeout_s:.1f} s") from exc
        except OSError as exc:
            raise ConnectionFailed(vid, url, f"socket error: {exc}") from exc
        owner = self._hub.owner_of(probe.sysid)
        if owner is not None and owner != vid:
            raise DuplicateSystemId(probe.sysid, (owner, vid))
        if self.spec.sysid is not None and probe.sysid != self.spec.sysid:
            raise ConnectionFailed(
                vid, url, f"wrong system id: expected {self.spec.sysid}, got {probe.sysid}"
            )
        self._hub.claim(probe.sysid, vid)
        heard = (
            None if probe.mav_autopilot == autopilots.MAV_AUTOPILOT_INVALID else probe.mav_autopilot
        )
        self._messages.bind(probe.sysid, probe.compid, heard)
        self._flavour = autopilots.flavour_for_heartbeat(probe.mav_autopilot)
        if serial:
            self._flavour = autopilots.flavour_for(self.spec.autopilot)
        if self.spec.autopilot not in (Autopilot.UNKNOWN, self._flavour.autopilot):
            log.warning(
                "%s: fleet file says %s, heartbeat says %s; using the heartbeat",
                vid,
                self.spec.autopilot.value,
                self._flavour.autopilot.value,
                extra=self._extra,
            )
        try:
            async with asyncio.timeout_at(end):
                await self._attach(url)
        except TimeoutError as exc:
            await self._detach()
            raise ConnectionFailed(
                vid, url, f"MAVSDK did not deliver system {probe.sysid} within {timeout_s:.1f} s"
            ) from exc
        except BaseException:
            await self._detach()
            raise
        await self._after_attach(end)
        log.info(
            "%s: connected to %s (sysid %d, %s)",
            vid,
            url,
            probe.sysid,
            self._flavour.autopilot.value,
            extra=self._extra,
        )

    async def _attach(self, url: str) -> None:
        """Hand the URL to MAVSDK, wait for the system and its first heartbeat, subscribe."""
        vid = self.vehicle_id
        try:
            self._connection = await self._hub.run(
                self._hub.mavsdk.add_any_connection_with_handle_and_forwarding,
                url,
                mavsdk.ForwardingOption.OFF,
            )
        except Exception as exc:  # mavsdk raises its own ConnectionError
            raise ConnectionFailed(vid, url, f"MAVSDK refused the URL: {exc}") from exc
        system = None
        while system is None:
            system = await self._hub.run(self._hub.find_system, self._sysid)
            if system is None:
                await asyncio.sleep(0.1)
        self._system = system
        if url.lower().startswith("serial"):
            kind = system.autopilot_type()
            if kind == mavsdk.Autopilot.PX4:
                self._flavour = autopilots.PX4
            elif kind == mavsdk.Autopilot.ARDUPILOT:
                self._flavour = autopilots.ARDUPILOT
        self._messages.discovered(time.monotonic())
        plugins = await self._hub.run(
            lambda: (
                Action(system),
                Telemetry(system),
                MavlinkDirect(system),
                Param(system),
                Geofence(system),
            )
        )
        self._action, self._telemetry, self._direct, self._param, self._geofence = plugins
        # Telemetry values are read on demand from MAVSDK's cache (a few microseconds each,
        # see telemetry()); subscribing to them would cost ~700 Python callbacks a second for
        # 24 vehicles, more than MAVSDK's callback queue keeps up with on 2 cores.
        self._messages.subscribe(self._direct)

    async def _after_attach(self, end: float) -> None:
        """Best effort within what is left of the connect deadline (never past it)."""
        loop = asyncio.get_running_loop()
        if self._flavour.needs_stream_requests:
            remaining = end - loop.time()
            if remaining > 0.3:
                await self._request_streams(remaining)
            else:  # out of time: ask in the background rather than overrun the deadline
                self._spawn_stream_request()
        for msg_id, name in ((0, "HEARTBEAT"), (MSG_CURRENT_MODE, "CURRENT_MODE")):
            remaining = end - loop.time()
            if remaining <= 0.3:
                break
            try:
                await self._command_long(
                    f"{name.lower()}_rate",
                    511,
                    [float(msg_id), 1e6 / HEARTBEAT_HZ],
                    min(2.0, remaining),
                )
            except (CommandError, CommandTimeout, VehicleLost) as exc:
                # PX4 keeps HEARTBEAT at 1 Hz; an ArduPilot has no CURRENT_MODE
                log.info(
                    "%s: %s not at %g Hz: %s",
                    self.vehicle_id,
                    name,
                    HEARTBEAT_HZ,
                    exc,
                    extra=self._extra,
                )
            else:
                log.info("%s: %s at %g Hz", self.vehicle_id, name, HEARTBEAT_HZ, extra=self._extra)
        remaining = end - loop.time()
        if remaining > 0.3:
            self._performance = await self._read_performance(remaining)
        # HOME_POSITION comes rarely (on change, or at a low rate): ask for it once now.
        remaining = end - loop.time()
        if remaining > 0.3:
            try:
                await self._command_long("request_home", 512, [242.0], min(3.0, remaining))
            except (CommandError, CommandTimeout, VehicleLost) as exc:
                log.info(
                    "%s: home position not requested: %s", self.vehicle_id, exc, extra=self._extra
                )

    async def _read_performance(self, timeout_s: float) -> Performance:
        """The flavour's speed parameters, each read within what is left of ``timeout_s``;
        its default for any that could not be read."""
        param = self._param
        flavour = self._flavour
        values = {
            name: getattr(flavour.default_performance, name)
            for name, _, _ in flavour.performance_params
        }
        read = 0
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        for name, param_name, scale in flavour.performance_params:
            remaining = end - loop.time()
            if param is None or remaining <= 0.05:
                break
            try:
                raw = await asyncio.wait_for(
                    self._calls.run(param.get_param_float, param_name), remaining
                )
            except (ParamError, TimeoutError) as exc:
                log.info(
                    "%s: %s not read (%s): default %s",
                    self.vehicle_id,
                    param_name,
                    exc or "timeout",
                    values[name],
                    extra=self._extra,
                )
                continue
            value = float(raw) * scale
            if value > 0 and not math.isnan(value):
                values[name] = value
                read += 1
        total = len(flavour.performance_params)
        source = "parameters" if read == total else ("mixed" if read else "defaults")
        performance = Performance(**values, source=source)
        log.info("%s: performance %s", self.vehicle_id, performance, extra=self._extra)
        return performance

    # ---- what it says of itself (vehicle_messages) ---------------------------------------
    @property
    def _flavour(self) -> Flavour:
        return self._messages.flavour

    @_flavour.setter
    def _flavour(self, flavour: Flavour) -> None:
        self._messages.flavour = flavour

    @property
    def lost_after_s(self) -> float:
        """Seconds of silence after which the vehicle counts as lost (its messages' rule)."""
        return self._messages.lost_after_s

    @property
    def _sysid(self) -> int | None:
        return self._messages.sysid

    @property
    def _compid(self) -> int:
        return self._messages.compid

    def modes_seen(self, after: int = 0) -> list[ModeSeen]:
        """The modes it showed with ``seq > after``, oldest first (the last few dozen)."""
        return self._messages.modes_seen(after)

    def status_texts(self, after: int = 0) -> list[StatusText]:
        """The STATUSTEXTs with ``seq > after``, oldest first (the last few dozen kept)."""
        return self._messages.status_texts(after)

    async def _reason_since(self, after: int, wait_s: float = REASON_WAIT_S) -> str:
        """The autopilot's warnings (severity WARNING or worse) since text ``after``, as
        ``"text; "``: ArduCopter says why it refused an arming only in a STATUSTEXT ("Arm:
        BRAKE mode not armable"), which may come just after the ACK."""
        end = time.monotonic() + wait_s
        while True:
            texts = [t.text for t in self.status_texts(after) if t.severity <= SEVERITY_WARNING]
            if texts or time.monotonic() >= end:
                return "".join(f"{t}; " for t in texts[-2:])
            await asyncio.sleep(0.02)

    def _heartbeats_back(self, _silent_s: float) -> None:
        """MAVSDK thread: heartbeats after a silence, which may be a reboot, after which an
        ArduPilot streams nothing again."""
        if self._flavour.needs_stream_requests and self._loop is not None:
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._spawn_stream_request)

    def _spawn_stream_request(self) -> None:
        task = asyncio.ensure_future(self._request_streams(self.command_timeout_s))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _request_streams(self, timeout_s: float) -> None:
        """ArduPilot: SET_MESSAGE_INTERVAL per message, plus REQUEST_DATA_STREAM for old ones."""
        direct = self._direct
        if direct is None or self._sysid is None:
            return
        rate = self.stream_rate_hz
        for stream_id in _ARDUPILOT_DATA_STREAMS:
            fields = {
                "target_system": self._sysid,
                "target_component": self._compid,
                "req_stream_id": stream_id,
                "req_message_rate": max(1, round(rate)),
                "start_stop": 1,
            }
            message = MavlinkMessage(
                "REQUEST_DATA_STREAM",
                GCS_SYSTEM_ID,
                190,
                self._sysid,
                self._compid,
                json.dumps(fields),
            )
            with contextlib.suppress(Exception):
                direct.send_message(message)

        async def one(msg_id: int, factor: float) -> None:
            interval_us = 1e6 / max(0.1, rate * factor)
            try:
                await self._command_long(
                    "set_message_interval", 511, [float(msg_id), interval_us], timeout_s
                )
            except (CommandError, CommandTimeout, VehicleLost) as exc:
                log.warning(
                    "%s: message %d not streamed: %s",
                    self.vehicle_id,
                    msg_id,
                    exc,
                    extra=self._extra,
                )

        await asyncio.gather(*(one(m, f) for m, f in _ARDUPILOT_MESSAGES.items()))

    async def close(self) -> None:
        """Stop using the vehicle (unsubscribe, remove the connection, free the system id)."""
        await self._detach()

    async def _detach(self) -> None:
        for task in list(self._tasks):
            task.cancel()
        plugins = (self._geofence, self._param, self._direct, self._telemetry, self._action)
        self._direct = self._telemetry = self._action = None
        self._param = self._geofence = None
        system, self._system = self._system, None
        # a blocking call past its caller's timeout still runs in the plugin: destroying it
        # under the call is a segmentation fault; kept alive instead, should it never return
        settle_s = 3.0 * self.command_timeout_s
        settled = await self._calls.settle(settle_s)
        if not settled:
            log.warning(
                "%s: %d blocking MAVSDK call(s) still running %.0f s after close: its plugins "
                "are kept, not destroyed",
                self.vehicle_id,
                self._calls.running,
                settle_s,
                extra=self._extra,
            )
        for plugin in plugins:
            if plugin is not None:
                self._hub.retire(plugin)
                if settled:
                    with contextlib.suppress(Exception):
                        plugin.destroy()
                else:
                    self._hub.keep(plugin)
        if system is not None:
            if settled:
                with contextlib.suppress(Exception):
                    system.destroy()
            else:
                self._hub.keep(system)
        if self._connection is not None:
            connection, self._connection = self._connection, None
            with contextlib.suppress(Exception):
                await self._hub.run(self._hub.mavsdk.remove_connection, connection)
        if self._sysid is not None:
            self._hub.release(self._sysid, self.vehicle_id)

    # ---- telemetry ----------------------------------------------------------------------
    def heartbeat_age_s(self) -> float:
        """Seconds since the last autopilot HEARTBEAT (``inf`` before the first)."""
        return self._messages.age_s()

    def health_all_ok(self) -> bool:
        """MAVSDK's ``telemetry.health_all_ok()`` (sensors calibrated, positions ok, armable).

        Stays False on ArduPilot until SYS_STATUS and friends are streamed, which MAVSDK 4.1
        does not ask for; the adapter does on connect.
        """
        tel = self._telemetry
        if tel is None:
            return False
        try:
            return bool(tel.health_all_ok())
        except Exception:
            return False

    def is_lost(self) -> bool:
        return self.heartbeat_age_s() > self.lost_after_s

    @property
    def flight_mode(self) -> str:
        """Native mode name from the last HEARTBEAT: PX4 ``hold``/``rtl``..., ArduPilot
        ``guided``/``loiter``... (MAVSDK's own names would call GUIDED "offboard")."""
        return self._messages.flight_mode

    def telemetry(self) -> TelemetrySnapshot:
        """The latest values MAVSDK delivered; never blocks.

        ``health`` is the adapter's own heartbeat-only view (``connected`` while heartbeats
        are fresh, ``lost`` otherwise); :mod:`fleet.health` refines it with GPS and battery.
        """
        v = cached_values(self._telemetry)
        position = geo_position(v.get("position"))
        alt_rel = None
        if position is not None:
            alt_rel = finite_or_none(v["position"].relative_altitude_m)
        velocity = v.get("velocity")
        vel = None
        if velocity is not None and position is not None:
            vel = (velocity.north_m_s, velocity.east_m_s, velocity.down_m_s)
            if not all(math.isfinite(x) for x in vel):
                vel = None
        heading = v.get("heading")
        battery = v.get("battery")
        gps = v.get("gps")
        age = self.heartbeat_age_s()
        armed = bool(v.get("armed", False))
        beat = self._messages.heartbeat
        if beat is not None and beat.base_mode is not None:
            armed = bool(beat.base_mode & 128)  # MAV_MODE_FLAG_SAFETY_ARMED, freshest source
        acked = self._arm_acked
        if acked is not None and (beat is None or beat.base_mode is None or acked[0] > beat.at_s):
            armed = acked[1]  # an arm/disarm ACK newer than the last heartbeat
        percent = None if battery is None else finite_or_none(battery.remaining_percent)
        remaining_s, estimated = self._time_remaining(battery, percent, armed)
        return TelemetrySnapshot(
            vehicle_id=self.vehicle_id,
            position=position,
            alt_rel_m=alt_rel,
            heading_deg=None if heading is None else finite_or_none(heading.heading_deg),
            velocity_ned_m_s=vel,
            armed=armed,
            in_air=bool(v.get("in_air", False)),
            flight_mode=self.flight_mode,
            battery_percent=percent,
            battery_time_remaining_s=remaining_s,
            battery_time_remaining_estimated=estimated,
            gps_fix=gps_fix(gps),
            home=geo_position(v.get("home")),
            heartbeat_age_s=age,
            health=HealthState.LOST if age > self.lost_after_s else HealthState.CONNECTED,
        )

    def _time_remaining(
        self, battery: Any, percent: float | None, armed: bool
    ) -> tuple[float | None, bool]:
        """The autopilot's time remaining (MAVLink 0 = not sent; MAVSDK may give NaN), else
        the estimate from this vehicle's percentages while armed (a landed vehicle consumes
        nothing: its samples would only flatten the next flight's slope)."""
        reported = None if battery is None else finite_or_none(battery.time_remaining_s)
        if reported is not None and reported > 0:
            return reported, False
        if percent is None or not armed:
            self._consumption.reset()
            return None, False
        self._consumption.add(time.monotonic(), percent)
        estimate = self._consumption.time_remaining_s(percent)
        return estimate, estimate is not None

    # ---- commands -----------------------------------------------------------------------
    def _check_alive(self, command: str) -> None:
        if self._action is None:
            raise ConnectionFailed(self.vehicle_id, self.spec.url, f"{command}: not connected")
        age = self.heartbeat_age_s()
        if age > self.lost_after_s:
            raise VehicleLost(self.vehicle_id, command, age)

    async def _action_call(
        self,
        command: str,
        start: Callable[[Action, Callable[[Any, Any], None]], None],
        *,
        end: float | None = None,
        confirm: Callable[[], bool] | None = None,
    ) -> None:
        """One MAVSDK action with bounded attempts inside one deadline.

        ``start(action, callback)`` launches the ``*_async`` call. ``confirm()`` says whether the
        effect is already visible in telemetry (an ACK lost on the way back).
        """
        self._check_alive(command)
        loop = asyncio.get_running_loop()
        if end is None:
            end = loop.time() + self.command_timeout_s
        deadline_s = self.command_timeout_s
        attempts = 0
        while attempts < self.attempts:
            remaining = end - loop.time()
            if remaining <= 0:
                break
            attempts += 1
            texts_before = self._messages.text_seq
            fut: asyncio.Future[ActionResult] = loop.create_future()
            setter = threadsafe_setter(loop, fut)
            action = self._action
            if action is None:
                raise ConnectionFailed(self.vehicle_id, self.spec.url, f"{command}: closed")
            self._hub.fired.prune()
            start(action, result_callback(setter))
            kept = newest_callback(action)
            try:
                result = await asyncio.wait_for(fut, remaining)
            except TimeoutError:
                break  # it may still fire: the plugin keeps it
            self._hub.fired.fired(action, kept)
            if result == ActionResult.SUCCESS or (confirm is not None and confirm()):
                return
            if result not in _RETRYABLE:
                why = await self._reason_since(texts_before)
                raise CommandError(
                    self.vehicle_id,
                    command,
                    result.name,
                    f"{why}attempt {attempts}, flavour {self.autopilot.value}",
                )
            log.info(
                "%s: %s attempt %d: %s",
                self.vehicle_id,
                command,
                attempts,
                result.name,
                extra=self._extra,
            )
            self._check_alive(command)
        if confirm is not None and confirm():
            return
        self._check_alive(command)
        raise CommandTimeout(self.vehicle_id, command, deadline_s, attempts)

    async def _command_long(
        self,
        command: str,
        mav_cmd: int,
        params: list[float],
        timeout_s: float | None = None,
        *,
        end: float | None = None,
    ) -> None:
        """A COMMAND_LONG through MavlinkDirect (for what the Action plugin lacks)."""
        self._check_alive(command)
        loop = asyncio.get_running_loop()
        timeout = timeout_s if timeout_s is not None else self.command_timeout_s
        if end is None:
            end = loop.time() + timeout
        values = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        fields: dict[str, float | int] = {
            "target_system": self._sysid or 0,
            "target_component": self._compid,
            "command": mav_cmd,
            "confirmation": 0,
        }
        fields.update({f"param{i + 1}": value for i, value in enumerate(values)})
        message = MavlinkMessage(
            "COMMAND_LONG", GCS_SYSTEM_ID, 190, self._sysid, self._compid, json.dumps(fields)
        )
        attempts = 0
        while attempts < self.attempts:
            remaining = end - loop.time()
            if remaining <= 0:
                break
            attempts += 1
            fut: asyncio.Future[tuple[Any, Any]] = loop.create_future()
            setter = threadsafe_setter(loop, fut)
            direct = self._direct
            if direct is None:
                raise ConnectionFailed(self.vehicle_id, self.spec.url, f"{command}: closed")
            self._hub.fired.prune()
            direct.send_command_async(
                message, lambda res, ack, _ud, setter=setter: setter((res, ack))
            )
            kept = newest_callback(direct)
            try:
                res, ack = await asyncio.wait_for(fut, remaining)
            except TimeoutError:
                break  # it may still fire: the plugin keeps it
            self._hub.fired.fired(direct, kept)
            if res == MavlinkDirectResult.SUCCESS:
                mav_result = int(json.loads(ack.fields_json).get("result", -1))
                if mav_result == 0:
                    return
                raise CommandError(
                    self.vehicle_id, command, _MAV_RESULT_NAMES.get(mav_result, str(mav_result))
                )
            self._check_alive(command)
        self._check_alive(command)
        raise CommandTimeout(self.vehicle_id, command, timeout, attempts)

    def _armed(self) -> bool:
        return self.telemetry().armed

    async def arm(self) -> None:
        """Arm. ArduPilot refuses until its EKF uses GPS, and disarms itself ~10 s later if no
        takeoff follows; call :meth:`takeoff` promptly.

        An ArduCopter landed in LAND or RTL (the service's own landing, a return) is put in
        GUIDED first: MAVSDK's ``arm()`` switches a vehicle in Mission, Return or Land to its
        Hold -- BRAKE on ArduCopter, which refuses arming ("Arm: BRAKE mode not armable", seen
        on ArduCopter SITL: no relieved vehicle ever flew again)."""
        if (
            self._flavour.autopilot is Autopilot.ARDUPILOT
            and self.flight_mode in COPTER_NOT_ARMABLE
        ):
            await self._guided_on_ground()
        await self._action_call("arm", lambda a, cb: a.arm_async(cb), confirm=self._armed)
        self._arm_acked = (time.monotonic(), True)

    async def _guided_on_ground(self) -> None:
        """DO_SET_MODE GUIDED (ArduPilot), confirmed by the HEARTBEAT."""
        loop = asyncio.get_running_loop()
        end = loop.time() + self.command_timeout_s
        guided = float(COPTER_MODE_NUMBERS["guided"])
        await self._command_long("arm.guided", 176, [1.0, guided], end=end)
        while self.flight_mode != "guided":
            if loop.time() >= end:
                raise CommandTimeout(self.vehicle_id, "arm.guided", self.command_timeout_s, 1)
            await asyncio.sleep(0.05)

    async def disarm(self) -> None:
        await self._action_call(
            "disarm", lambda a, cb: a.disarm_async(cb), confirm=lambda: not self._armed()
        )
        self._arm_acked = (time.monotonic(), False)

    async def takeoff(self, alt_rel_m: float) -> None:
        """Take off to ``alt_rel_m`` above home (returns once accepted, not once there).

        PX4: MAVSDK's takeoff altitude is the vehicle parameter ``MIS_TAKEOFF_ALT`` (a PARAM_SET,
        blocking in MAVSDK, so it runs on the hub's executor); NAV_TAKEOFF goes out with NaN
        altitude and PX4 uses the parameter. ArduPilot: the altitude is MAVSDK client-side state
        (default 2 m) sent as NAV_TAKEOFF param7 (relative); MAVSDK switches to GUIDED first,
        because ArduCopter takes off only in GUIDED and armed.
        """
        if not (math.isfinite(alt_rel_m) and alt_rel_m > 0):
            raise ValueError(f"alt_rel_m must be > 0, got {alt_rel_m}")
        self._check_alive("takeoff")
        self._flying_to = None
        loop = asyncio.get_running_loop()
        end = loop.time() + self.command_timeout_s
        action = self._action
        assert action is not None

        def set_altitude() -> None:
            action.set_takeoff_altitude(float(alt_rel_m))

        try:
            await asyncio.wait_for(self._hub.run(set_altitude), max(0.1, end - loop.time()))
        except ActionError as exc:
            raise CommandError(
                self.vehicle_id, "takeoff", exc.result.name, "setting the takeoff altitude"
            ) from exc
        except TimeoutError as exc:
            raise CommandTimeout(self.vehicle_id, "takeoff", self.command_timeout_s, 1) from exc

        def airborne() -> bool:
            t = self.telemetry()
            return t.in_air or (t.alt_rel_m is not None and t.alt_rel_m > 0.5)

        try:
            await self._action_call(
                "takeoff", lambda a, cb: a.takeoff_async(cb), end=end, confirm=airborne
            )
        except CommandError as exc:
            # MAVSDK resends a NAV_TAKEOFF whose ACK is late; ArduCopter answers the copy
            # FAILED ("already flying") while the first one lifts it: believe telemetry.
            if exc.result != "FAILED" or not await self._becomes(airborne, end):
                raise

    async def _becomes(self, condition: Callable[[], bool], end: float) -> bool:
        """Whether ``condition()`` holds before the loop time ``end`` (telemetry polled)."""
        loop = asyncio.get_running_loop()
        while not condition():
            if loop.time() >= end:
                return False
            await asyncio.sleep(0.05)
        return True

    async def goto(self, target: GotoTarget) -> None:
        """Fly to ``target`` (AMSL) and face ``target.yaw_deg``.

        MAVSDK's ``goto_location`` sends DO_SET_MODE (PX4: Hold; ArduPilot: GUIDED) and then
        COMMAND_INT DO_REPOSITION, frame GLOBAL (AMSL), yaw in radians in param4. PX4 honours
        the yaw (and takes z as AMSL whatever the frame). ArduCopter ignores DO_REPOSITION's yaw,
        so on flavours without ``reposition_honours_yaw`` a MAV_CMD_CONDITION_YAW (absolute,
        shortest way) follows; it must come *after* the reposition, which resets ArduCopter's
        yaw to "follow the track". PX4 accepts a DO_REPOSITION while disarmed and ignores it, so
        a goto to a vehicle that telemetry shows disarmed is refused here (``NOT_ARMED``).
        An ArduPilot answering DO_REPOSITION with UNSUPPORTED (older firmware) gets a
        SET_POSITION_TARGET_GLOBAL_INT with the yaw instead, confirmed from telemetry.
        """
        self._check_alive("goto")
        if not self._armed():
            raise CommandError(
                self.vehicle_id,
                "goto",
                "NOT_ARMED",
                "a disarmed vehicle would ignore or refuse DO_REPOSITION",
            )
        loop = asyncio.get_running_loop()
        end = loop.time() + self.command_timeout_s
        pos = target.position
        yaw = target.yaw_deg % 360.0
        try:
            await self._action_call(
                "goto",
                lambda a, cb: a.goto_location_async(pos.lat, pos.lon, pos.alt_amsl_m, yaw, cb),
                end=end,
            )
        except CommandError as exc:
            if (
                exc.result != ActionResult.UNSUPPORTED.name
                or not self._flavour.guided_position_target
            ):
                raise
            # An ArduPilot without COMMAND_INT DO_REPOSITION (older firmware): MAVSDK has
            # switched to GUIDED already, so a position target does the same, yaw included.
            log.info(
                "%s: DO_REPOSITION unsupported, using SET_POSITION_TARGET_GLOBAL_INT",
                self.vehicle_id,
                extra=self._extra,
            )
            await self._goto_by_position_target(target, end)
            self._flying_to = target
            return
        self._flying_to = target
        if not self._flavour.reposition_honours_yaw:
            if not self._flavour.supports_condition_yaw:
                log.warning(
                    "%s: no way to set the yaw on this autopilot",
                    self.vehicle_id,
                    extra=self._extra,
                )
                return
            # CONDITION_YAW: param1 angle (deg), param2 rate (0 = default), param3 direction
            # (0 = shortest), param4 0 = absolute.
            await self._command_long("goto.yaw", 115, [yaw, 0.0, 0.0, 0.0], end=end)

    async def turn(self, yaw_deg: float) -> None:
        """Face ``yaw_deg`` (compass degrees) and fly on to the last goto's target.

        A camera re-aimed on the way must not re-plan the flight. ArduCopter: a
        MAV_CMD_CONDITION_YAW alone (GUIDED keeps its position target; a new DO_REPOSITION
        would restart AC_WPNav from its stopping point and turn the nose to the track). PX4 has
        no CONDITION_YAW: the last goto's DO_REPOSITION again with the new yaw (its navigator
        takes where the vehicle is as the start of the segment and flies on to the same
        target, as it does for any repeated goto). Only while the vehicle flies that goto in a
        mode of this client's (``client_modes``), so that a turn never takes a vehicle back
        from a pilot or a failsafe: otherwise refused (``NOT_FLYING_GOTO``).
        """
        self._check_alive("turn")
        target = self._flying_to
        mode = self.telemetry().flight_mode
        if target is None or mode not in self._flavour.client_modes:
            raise CommandError(
                self.vehicle_id,
                "turn",
                "NOT_FLYING_GOTO",
                "no goto of ours to keep" if target is None else f"in {mode}: not our mode",
            )
        yaw = yaw_deg % 360.0
        if self._flavour.reposition_honours_yaw:
            pos = target.position
            await self._action_call(
                "turn",
                lambda a, cb: a.goto_location_async(pos.lat, pos.lon, pos.alt_amsl_m, yaw, cb),
            )
        elif self._flavour.supports_condition_yaw:
            await self._command_long("turn", 115, [yaw, 0.0, 0.0, 0.0])
        else:
            raise CommandError(
                self.vehicle_id, "turn", "UNSUPPORTED", "no way to set the yaw on this autopilot"
            )
        self._flying_to = GotoTarget(target.position, yaw)

    async def _goto_by_position_target(self, target: GotoTarget, end: float) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT in GUIDED: never ACKed, so confirmed by watching
        telemetry (GUIDED and closer to the target by 1 m, or within 2 m of it); re-sent every
        0.5 s until then, at most ``2 * attempts`` times, within the goto's deadline."""
        loop = asyncio.get_running_loop()
        pos = target.position
        start = self.telemetry().position
        start_dist = math.inf if start is None else distance_m(start, pos)
        fields = {
            "time_boot_ms": 0,
            "target_system": self._sysid,
            "target_component": self._compid,
            "coordinate_frame": 5,  # MAV_FRAME_GLOBAL_INT: altitude AMSL
            "type_mask": 0x9F8,  # use position and yaw; ignore velocity, accel, yaw rate
            "lat_int": round(pos.lat * 1e7),
            "lon_int": round(pos.lon * 1e7),
            "alt": pos.alt_amsl_m,
            "vx": 0,
            "vy": 0,
            "vz": 0,
            "afx": 0,
            "afy": 0,
            "afz": 0,
            "yaw": math.radians(((target.yaw_deg + 180.0) % 360.0) - 180.0),
            "yaw_rate": 0,
        }
        message = MavlinkMessage(
            "SET_POSITION_TARGET_GLOBAL_INT",
            GCS_SYSTEM_ID,
            190,
            self._sysid,
            self._compid,
            json.dumps(fields),
        )

        def taken() -> bool:
            tel = self.telemetry()
            if tel.flight_mode != "guided" or tel.position is None:
                return False
            dist = distance_m(tel.position, pos)
            return dist < 2.0 or dist < start_dist - 1.0

        sends = 0
        while sends < 2 * self.attempts and loop.time() < end:
            self._check_alive("goto")
            direct = self._direct
            if direct is None:
                raise ConnectionFailed(self.vehicle_id, self.spec.url, "goto: closed")
            with contextlib.suppress(Exception):
                direct.send_message(message)
            sends += 1
            until = min(end, loop.time() + 0.5)
            while loop.time() < until:
                await asyncio.sleep(0.05)
                if taken():
                    return
        self._check_alive("goto")
        raise CommandTimeout(self.vehicle_id, "goto", self.command_timeout_s, sends)

    async def hold(self) -> None:
        """Stop and hover where it is: DO_SET_MODE to PX4 Hold (AUTO.LOITER); on ArduCopter
        MAVSDK 4.1 picks BRAKE (custom mode 17, seen on the wire), which stops and holds."""
        self._flying_to = None
        await self._action_call("hold", lambda a, cb: a.hold_async(cb))

    async def return_to_launch(self) -> None:
        self._flying_to = None
        await self._action_call("return_to_launch", lambda a, cb: a.return_to_launch_async(cb))

    async def set_fence(
        self, polygon: Sequence[tuple[float, float]] | None, ceiling_rel_m: float = 0.0
    ) -> None:
        """Upload ``polygon`` (``(lat, lon)`` vertices) as the vehicle's own inclusion fence
        with a ceiling ``ceiling_rel_m`` above home, and switch it on; ``None`` clears it
        (and switches it off). The autopilot's fence action (PX4 ``GF_ACTION``, ArduCopter
        ``FENCE_ACTION``: RTL by default) is a failsafe the service then respects."""
        self._check_alive("set_fence")
        fence, param = self._geofence, self._param
        flavour = self._flavour
        if fence is None or param is None or flavour.fence_ceiling_param is None:
            raise CommandError(self.vehicle_id, "set_fence", "UNSUPPORTED")
        ceiling = flavour.fence_ceiling_param

        def apply() -> None:
            if polygon is None:
                for name, _, off in flavour.fence_enable_params[::-1]:
                    param.set_param_int(name, off)
                fence.clear_geofence()
                if flavour.autopilot is Autopilot.PX4:
                    param.set_param_float(ceiling, 0.0)  # 0: no ceiling
                return
            points = [FencePoint(lat, lon) for lat, lon in polygon]
            fence.upload_geofence(GeofenceData([FencePolygon(points, FenceType.INCLUSION)], []))
            param.set_param_float(ceiling, float(ceiling_rel_m))
            for name, on, _ in flavour.fence_enable_params:
                param.set_param_int(name, on)

        await self._blocking_call("set_fence", apply, 3 * self.command_timeout_s)

    async def set_cruise_speed(self, speed_m_s: float | None) -> float:
        """Fly gotos at ``speed_m_s`` (within the autopilot's limit) by its cruise parameter
        (PX4 ``MPC_XY_CRUISE``, ArduCopter ``WPNAV_SPEED``); ``None`` puts back the speed
        read at connect. :attr:`performance` follows; the speed applied is returned."""
        self._check_alive("set_cruise_speed")
        param = self._param
        flavour = self._flavour
        entry = next((p for p in flavour.performance_params if p[0] == "cruise_m_s"), None)
        if param is None or entry is None:
            raise CommandError(self.vehicle_id, "set_cruise_speed", "UNSUPPORTED")
        if self._cruise_read is None:
            self._cruise_read = self._performance.cruise_m_s
        _, name, scale = entry
        limit_name, limit = flavour.max_speed

        def write() -> float:
            if speed_m_s is None:  # its own value back, as it was (no cap applies to it)
                applied = float(self._cruise_read or 0.0)
            else:
                top = limit
                if limit_name is not None:
                    with contextlib.suppress(ParamError):
                        top = float(param.get_param_float(limit_name))
                applied = min(speed_m_s, top)
            param.set_param_float(name, applied / scale)
            return applied

        applied = await self._blocking_call("set_cruise_speed", write, self.command_timeout_s)
        self._performance = dataclasses.replace(self._performance, cruise_m_s=applied)
        return applied

    async def set_return_altitude(self, alt_rel_m: float | None) -> None:
        """Set the altitude above home the vehicle returns at (its RTL, the operator's or a
        failsafe's): PX4 ``RTL_RETURN_ALT`` (m), ArduCopter ``RTL_ALT`` (cm, an integer).
        ``None`` puts back the value the vehicle had before the first change."""
        if alt_rel_m is not None and not (math.isfinite(alt_rel_m) and alt_rel_m > 0):
            raise ValueError(f"alt_rel_m must be > 0, got {alt_rel_m}")
        self._check_alive("set_return_altitude")
        spec = self._flavour.rtl_alt_param
        param = self._param
        if spec is None or param is None:
            raise CommandError(self.vehicle_id, "set_return_altitude", "UNSUPPORTED")
        name, scale, integer = spec

        def write() -> None:
            if self._rtl_read is None:  # the vehicle's own, for the way back
                self._rtl_read = float(
                    param.get_param_int(name) if integer else param.get_param_float(name)
                )
            value = self._rtl_read if alt_rel_m is None else alt_rel_m * scale
            if integer:
                param.set_param_int(name, round(value))
            else:
                param.set_param_float(name, float(value))

        await self._blocking_call("set_return_altitude", write, self.command_timeout_s)

    async def _blocking_call(self, command: str, fn: Callable[[], T], timeout_s: float) -> T:
        """A blocking MAVSDK parameter / geofence call on a daemon thread, within
        ``timeout_s``: its plugin error becomes :class:`CommandError` (the result's name)."""
        try:
            return await asyncio.wait_for(self._calls.run(fn), timeout_s)
        except (GeofenceError, ParamError) as exc:
            raise CommandError(self.vehicle_id, command, str(exc.result)) from exc
        except TimeoutError as exc:
            raise CommandTimeout(self.vehicle_id, command, timeout_s, 1) from exc

    async def land(self) -> None:
        """Land in place (ArduCopter then stays in LAND, disarmed on touchdown)."""
        self._flying_to = None
        await self._action_call("land", lambda a, cb: a.land_async(cb))


if TYPE_CHECKING:

    def _conforms(vehicle: MavsdkVehicle) -> VehicleAdapter:
        return vehicle  # mypy checks MavsdkVehicle against the protocol here
