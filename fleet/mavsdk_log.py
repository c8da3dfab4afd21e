"""MAVSDK's own log lines through Python's logging, at the level the application chose.

The C++ core prints "Component Autopilot added", every STATUSTEXT it hears ("MAVLink: info:
..."), and its warnings straight to the terminal. :func:`route_mavsdk_log` subscribes to them
instead: they go to the ``fleet.mavsdk`` logger at MAVSDK's own level, except the STATUSTEXT
echoes, which go at DEBUG (the adapter hands STATUSTEXTs to the application as data,
:meth:`fleet.mavsdk_adapter.MavsdkVehicle.status_texts`).
"""

from __future__ import annotations

import logging
import threading

from mavsdk.logging import LogLevel, log_subscribe

__all__ = ["LOGGER_NAME", "route_mavsdk_log"]

LOGGER_NAME = "fleet.mavsdk"
_LEVELS = {
    LogLevel.DEBUG: logging.DEBUG,
    LogLevel.INFO: logging.INFO,
    LogLevel.WARN: logging.WARNING,
    LogLevel.ERROR: logging.ERROR,
}
_lock = threading.Lock()
_routed = False


def mavsdk_log_level(level: LogLevel, message: str) -> int:
    """The Python level a MAVSDK line is logged at."""
    if message.startswith("MAVLink: "):
        return logging.DEBUG  # a STATUSTEXT: the application reports it as an event
    return _LEVELS.get(level, logging.INFO)


def _handle(level: LogLevel, message: str, file: str | None, line: int) -> bool:
    logger = logging.getLogger(LOGGER_NAME)
    py_level = mavsdk_log_level(level, message)
    if logger.isEnabledFor(py_level):
        logger.log(py_level, "%s", message, extra={"mavsdk_file": file, "mavsdk_line": line})
    return True  # handled: MAVSDK prints nothing itself


def route_mavsdk_log() -> None:
    """Subscribe once per process (MAVSDK keeps one log callback for the whole library)."""
    global _routed
    with _lock:
        if not _routed:
            log_subscribe(_handle)
            _routed = True
