"""fleet.vehicle_messages: what a vehicle says of itself, as MAVSDK's thread hands it over."""

from __future__ import annotations

import json
import threading
from typing import Any

import pytest
from mavsdk.plugins.mavlink_direct import MavlinkMessage

from fleet import autopilots as ap
from fleet.vehicle_messages import VehicleMessages

RTL = ap.px4_custom_mode(ap.PX4_MAIN_AUTO, ap.PX4_SUB_AUTO_RTL)
HOLD = ap.px4_custom_mode(ap.PX4_MAIN_AUTO, ap.PX4_SUB_AUTO_LOITER)


def message(name: str, fields: dict[str, Any], sysid: int = 1, compid: int = 1) -> MavlinkMessage:
    return MavlinkMessage(name, sysid, compid, 0, 0, json.dumps(fields))


def heartbeat(custom_mode: int, autopilot: int = ap.MAV_AUTOPILOT_PX4, **kw: int) -> MavlinkMessage:
    fields = {"custom_mode": custom_mode, "base_mode": 128 | 1, "autopilot": autopilot}
    return message("HEARTBEAT", fields, **kw)


def px4(backs: list[float] | None = None) -> VehicleMessages:
    out = VehicleMessages(
        "d1", threading.Lock(), ap.PX4, 3.0, (backs if backs is not None else []).append
    )
    out.bind(1, 1, ap.MAV_AUTOPILOT_PX4)
    return out


def test_chunked_statustext_is_one_text_and_current_mode_updates_the_mode() -> None:
    """A STATUSTEXT split in 50-character chunks (one id) is one text; CURRENT_MODE updates
    the mode between heartbeats (PX4 streams it, its HEARTBEAT stays at 1 Hz)."""
    messages = px4()
    first = "RTL: start return at 1403 m (30 m above destinatio"
    messages.on_statustext(message("STATUSTEXT", {"severity": 6, "text": first, "id": 4}), None)
    assert messages.status_texts() == []
    messages.on_statustext(message("STATUSTEXT", {"severity": 6, "text": "n)\t", "id": 4}), None)
    (joined,) = messages.status_texts()
    assert joined.text == first + "n)" and messages.text_seq == joined.seq
    messages.on_heartbeat(heartbeat(HOLD), None)
    messages.on_current_mode(message("CURRENT_MODE", {"custom_mode": RTL}), None)
    assert messages.flight_mode == "rtl"
    assert [m.mode for m in messages.modes_seen()] == ["hold", "rtl"]
    assert messages.modes_seen()[0].armed is True and messages.modes_seen()[1].armed is None


def test_other_systems_and_a_clashing_autopilot_are_not_the_vehicle(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Another sysid or component is ignored silently; an ArduPilot HEARTBEAT on the PX4's id
    (two systems on one id) is ignored and said once; an ArduCopter has no CURRENT_MODE."""
    messages = px4()
    messages.on_heartbeat(heartbeat(HOLD), None)
    messages.on_heartbeat(heartbeat(RTL, sysid=2), None)
    messages.on_heartbeat(heartbeat(RTL, compid=190), None)
    assert "two systems" not in caplog.text
    for _ in range(3):
        messages.on_heartbeat(heartbeat(0, ap.MAV_AUTOPILOT_ARDUPILOTMEGA), None)
    assert messages.flight_mode == "hold" and len(messages.modes_seen()) == 1
    assert caplog.text.count("two systems use this id") == 1
    copter = VehicleMessages("d2", threading.Lock(), ap.ARDUPILOT, 3.0, lambda _s: None)
    copter.bind(1, 1, None)  # a serial link: the first heartbeat says which autopilot
    copter.on_heartbeat(
        heartbeat(ap.COPTER_MODE_NUMBERS["guided"], ap.MAV_AUTOPILOT_ARDUPILOTMEGA), None
    )
    copter.on_current_mode(message("CURRENT_MODE", {"custom_mode": RTL}), None)
    assert (
        copter.flight_mode == "guided" and copter.heard_autopilot == ap.MAV_AUTOPILOT_ARDUPILOTMEGA
    )


def test_heartbeats_after_a_silence_call_back(monkeypatch: pytest.MonkeyPatch) -> None:
    backs: list[float] = []
    messages = px4(backs)
    clock = iter([100.0, 101.0, 105.5])
    monkeypatch.setattr("fleet.vehicle_messages.time.monotonic", lambda: next(clock))
    for _ in range(3):
        messages.on_heartbeat(heartbeat(HOLD), None)
    assert backs == [pytest.approx(4.5)]
