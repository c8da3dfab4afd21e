"""What one vehicle's autopilot says of itself: HEARTBEAT, CURRENT_MODE and STATUSTEXT.

MAVSDK's callback thread hands every such message of the vehicle's system (MavlinkDirect
subscriptions, :meth:`VehicleMessages.subscribe`) to one :class:`VehicleMessages`, which keeps
what the event loop reads: when the last HEARTBEAT came and its mode fields (liveness, armed,
the flight mode), every mode change shown (a failsafe's RTL undone within milliseconds shows
in one HEARTBEAT of ArduCopter's), and the STATUSTEXTs (why a command was refused, why a mode
changed). Messages of another system are dropped: another sysid, another component, or --
two systems on one id, which MAVSDK merges into one -- a HEARTBEAT of another kind of
autopilot (in the test suite: another fleet's simulated vehicle streaming to a port that was
this ground station's), and an ArduCopter's CURRENT_MODE (ArduCopter sends none).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage

from fleet.autopilots import Flavour
from fleet.types import ModeSeen, StatusText

__all__ = ["MODES_KEEP", "STATUSTEXT_KEEP", "Heartbeat", "VehicleMessages"]

log = logging.getLogger(__name__)

#: STATUSTEXTs kept per vehicle.
STATUSTEXT_KEEP = 64
#: Characters in one STATUSTEXT message (MAVLink 2 chunks a longer text).
STATUSTEXT_CHUNK = 50
#: Flight modes kept per vehicle (:meth:`VehicleMessages.modes_seen`): a dispatcher reads them
#: every 50 ms, and a vehicle changes mode a few times a flight.
MODES_KEEP = 64
#: A clash of two systems on one id is logged at most this often.
CLASH_LOG_S = 10.0


@dataclass(frozen=True)
class Heartbeat:
    """When the last autopilot HEARTBEAT came, and its mode fields (None: not decoded yet)."""

    at_s: float
    custom_mode: int | None
    base_mode: int | None


class VehicleMessages:
    """One vehicle's HEARTBEATs, modes and STATUSTEXTs (module docstring).

    Parameters
    ----------
    vehicle_id
        For the log.
    lock
        Guards what MAVSDK's callback thread writes and the event loop reads (the hub's).
    flavour
        The autopilot's flavour until :meth:`bind` says otherwise.
    lost_after_s
        A HEARTBEAT after a longer silence calls ``on_back`` with the silence, seconds.
    on_back
        Called on MAVSDK's thread (a reboot may be behind the silence).
    """

    def __init__(
        self,
        vehicle_id: str,
        lock: threading.Lock,
        flavour: Flavour,
        lost_after_s: float,
        on_back: Callable[[float], None],
    ) -> None:
        self.vehicle_id = vehicle_id
        self._lock = lock
        self.flavour = flavour
        self.lost_after_s = lost_after_s
        self._on_back = on_back
        self.sysid: int | None = None
        self.compid = 1
        #: MAV_AUTOPILOT of the vehicle's heartbeats (from the probe; a serial link's first)
        self.heard_autopilot: int | None = None
        self.heartbeat: Heartbeat | None = None
        self._modes: list[ModeSeen] = []
        self._mode_seq = 0
        self._texts: list[StatusText] = []
        self.text_seq = 0  #: the latest STATUSTEXT's seq
        self._chunks: dict[int, list[str]] = {}
        self._clash_logged_s = -math.inf
        self._extra = {"vehicle_id": vehicle_id}

    def bind(self, sysid: int, compid: int, mav_autopilot: int | None) -> None:
        """The system the messages are of (the probe's answer); ``mav_autopilot`` None: take
        the first HEARTBEAT's."""
        self.sysid, self.compid, self.heard_autopilot = sysid, compid, mav_autopilot

    def discovered(self, now_s: float) -> None:
        """MAVSDK has just (re)discovered the system: a HEARTBEAT has just come; its mode
        fields follow with the next one."""
        self.heartbeat = Heartbeat(now_s, None, None)

    def subscribe(self, direct: MavlinkDirect) -> None:
        direct.subscribe_message("HEARTBEAT", self.on_heartbeat)
        direct.subscribe_message("STATUSTEXT", self.on_statustext)
        direct.subscribe_message("CURRENT_MODE", self.on_current_mode)

    # -- read by the event loop -----------------------------------------------------------
    def age_s(self) -> float:
        """Seconds since the last autopilot HEARTBEAT (``inf`` before the first)."""
        beat = self.heartbeat
        return math.inf if beat is None else max(0.0, time.monotonic() - beat.at_s)

    @property
    def flight_mode(self) -> str:
        """The native mode name of the last HEARTBEAT (or CURRENT_MODE), ``unknown`` before."""
        beat = self.heartbeat
        if beat is None or beat.custom_mode is None:
            return "unknown"
        return self.flavour.mode_name(beat.custom_mode)

    def modes_seen(self, after: int = 0) -> list[ModeSeen]:
        """The modes it showed with ``seq > after``, oldest first (the last few dozen)."""
        with self._lock:
            return [m for m in self._modes if m.seq > after]

    def status_texts(self, after: int = 0) -> list[StatusText]:
        """The STATUSTEXTs with ``seq > after``, oldest first (the last few dozen kept)."""
        with self._lock:
            return [t for t in self._texts if t.seq > after]

    # -- MAVSDK's callback thread ---------------------------------------------------------
    def on_heartbeat(self, message: MavlinkMessage, _user_data: Any) -> None:
        """Time-stamp every autopilot HEARTBEAT; notice a return after a loss."""
        if message.system_id != self.sysid or message.component_id != self.compid:
            return
        try:
            fields = json.loads(message.fields_json)
        except ValueError:
            return
        now = time.monotonic()
        if not self._own_autopilot(int(fields.get("autopilot", -1)), now):
            return
        previous = self.heartbeat
        custom, base = int(fields.get("custom_mode", 0)), int(fields.get("base_mode", 0))
        self.heartbeat = Heartbeat(now, custom, base)
        self._note_mode(now, custom, base)
        if previous is not None and now - previous.at_s > self.lost_after_s:
            log.warning(
                "%s: heartbeats back after %.1f s",
                self.vehicle_id,
                now - previous.at_s,
                extra=self._extra,
            )
            self._on_back(now - previous.at_s)

    def on_current_mode(self, message: MavlinkMessage, _user_data: Any) -> None:
        """A CURRENT_MODE is as fresh a mode as a HEARTBEAT (PX4 streams it faster than its
        fixed 1 Hz heartbeat); the armed flag stays the heartbeat's."""
        if message.system_id != self.sysid or message.component_id != self.compid:
            return
        if not self.flavour.streams_current_mode:
            return
        try:
            custom_mode = int(json.loads(message.fields_json)["custom_mode"])
        except (ValueError, KeyError, TypeError):
            return
        previous = self.heartbeat
        base = previous.base_mode if previous is not None else None
        now = time.monotonic()
        self.heartbeat = Heartbeat(now, custom_mode, base)
        self._note_mode(now, custom_mode, None)

    def on_statustext(self, message: MavlinkMessage, _user_data: Any) -> None:
        """Keep the vehicle's STATUSTEXTs (a failsafe's or a pilot's reason)."""
        if message.system_id != self.sysid:
            return
        try:
            fields = json.loads(message.fields_json)
        except ValueError:
            return
        raw = str(fields.get("text", "")).rstrip("\x00")
        chunk_id = int(fields.get("id", 0) or 0)
        with self._lock:
            if chunk_id:
                # MAVLink 2 splits a long text into 50-character chunks with one id (PX4:
                # "RTL: start return at 1403 m (30 m above destinatio" + "n)"); the last one
                # is shorter than 50 characters
                parts = self._chunks.setdefault(chunk_id, [])
                parts.append(raw)
                if len(raw) >= STATUSTEXT_CHUNK and len(parts) < 8:
                    return
                raw = "".join(self._chunks.pop(chunk_id))
            text = raw.strip()
            if not text:
                return
            self.text_seq += 1
            self._texts.append(
                StatusText(self.text_seq, time.monotonic(), int(fields.get("severity", 6)), text)
            )
            del self._texts[:-STATUSTEXT_KEEP]

    def _note_mode(self, at_s: float, custom_mode: int, base_mode: int | None) -> None:
        """Keep a mode unlike the last one kept. A mode shown for a few milliseconds only --
        a failsafe's RTL that a goto on its way undid at once, in one HEARTBEAT of
        ArduCopter's (it sends one at every mode change) -- is seen by whoever reads these,
        where the latest mode read every 50 ms missed it (SITL, 3 times in 4)."""
        mode = self.flavour.mode_name(custom_mode)
        armed = None if base_mode is None else bool(base_mode & 128)
        with self._lock:
            if self._modes and self._modes[-1].mode == mode:
                return
            self._mode_seq += 1
            self._modes.append(ModeSeen(self._mode_seq, at_s, mode, armed))
            del self._modes[:-MODES_KEEP]

    def _own_autopilot(self, mav_autopilot: int, now: float) -> bool:
        """Whether a HEARTBEAT on this sysid is this vehicle's. One from another kind of
        autopilot is a second system using the same id on the network: its mode is not this
        vehicle's (MAVSDK merges both into one system, so its telemetry may be mixed in: the
        operator is told, at most every :data:`CLASH_LOG_S`)."""
        if self.heard_autopilot is None:
            self.heard_autopilot = mav_autopilot
        if mav_autopilot == self.heard_autopilot:
            return True
        if now - self._clash_logged_s >= CLASH_LOG_S:
            self._clash_logged_s = now
            log.warning(
                "%s: a HEARTBEAT of sysid %s from another autopilot (MAV_AUTOPILOT %d, this "
                "vehicle's %d): two systems use this id; its heartbeats are ignored, its "
                "telemetry may be mixed in",
                self.vehicle_id,
                self.sysid,
                mav_autopilot,
                self.heard_autopilot,
                extra=self._extra,
            )
        return False
