"""No secret in a log line: bearer tokens are blanked out of every record the service logs.

Clients are told to send their token in a header or in the event stream's first message, but
a client may still put one in a URL (``/v1/events?token=...``, refused) or echo a header, and
uvicorn logs the request line of every connection. :class:`RedactSecrets` rewrites a record's
message before any handler formats it; :func:`uvicorn_log_config` is uvicorn's own logging
configuration with that filter on both of its handlers (``paradeguard serve`` runs with it).
"""

from __future__ import annotations

import copy
import logging
import re
from collections.abc import Mapping
from typing import Any

__all__ = ["REDACTED", "RedactSecrets", "redact", "uvicorn_log_config"]

REDACTED = "<redacted>"
# a query parameter named like a token, a Bearer credential, a subprotocol carrying one, a
# JSON member named token (the event stream's first message, in websockets' debug frame log)
_PATTERNS = (
    re.compile(r"(?i)((?:^|[?&\s])(?:access_)?token=)[^&\s\"'%][^&\s\"']*"),
    re.compile(r"(?i)(\bbearer[ .])[A-Za-z0-9._~+/=-]+"),
    re.compile(r"(?i)([\"'](?:access_)?token\\?[\"']\s*:\s*\\?[\"'])[^\"'\\]+"),
)


def redact(text: str) -> str:
    """``text`` with every token value replaced by :data:`REDACTED`."""
    for pattern in _PATTERNS:
        text = pattern.sub(rf"\1{REDACTED}", text)
    return text


class RedactSecrets(logging.Filter):
    """A logging filter that blanks token values out of a record's message and arguments (it
    drops nothing). The arguments are rewritten in place, not folded into the message:
    uvicorn's access formatter reads them one by one."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        args = record.args
        if isinstance(args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in args)
        elif isinstance(args, Mapping):
            record.args = {k: redact(v) if isinstance(v, str) else v for k, v in args.items()}
        if record.name != "uvicorn.access":  # whose formatter needs the arguments
            try:
                message = record.getMessage()
            except (TypeError, ValueError):
                return True
            cleaned = redact(message)
            if cleaned != message:  # a token put together from the format and an argument
                record.msg, record.args = cleaned, ()
        return True


def uvicorn_log_config() -> dict[str, Any]:
    """uvicorn's default logging configuration with :class:`RedactSecrets` on its handlers."""
    from uvicorn.config import LOGGING_CONFIG

    config: dict[str, Any] = copy.deepcopy(LOGGING_CONFIG)
    config.setdefault("filters", {})["redact"] = {"()": "service.log_redaction.RedactSecrets"}
    for handler in config["handlers"].values():
        handler["filters"] = [*handler.get("filters", []), "redact"]
    return config
