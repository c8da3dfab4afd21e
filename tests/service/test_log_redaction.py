"""No token value in a log line: the redaction filter and uvicorn's configuration with it."""

from __future__ import annotations

import logging
import logging.config

import pytest

from service.log_redaction import REDACTED, RedactSecrets, redact, uvicorn_log_config

SECRET = "eeeeffffgggghhhh5678"


@pytest.mark.parametrize(
    "line",
    [
        f'127.0.0.1:5555 - "WebSocket /v1/events?token={SECRET}" [accepted]',
        f'127.0.0.1:5555 - "GET /v1/fleet?limit=5&token={SECRET} HTTP/1.1" 401',
        f"Authorization: Bearer {SECRET}",
        f"subprotocols ['bearer.{SECRET}']",
        f"/v1/events?access_token={SECRET}&types=plan",
        # websockets' debug log of the event stream's first message, raw and as bytes
        f'< TEXT \'{{"token": "{SECRET}"}}\' [45 bytes]',
        f'< BINARY b\'{{\\"token\\":\\"{SECRET}\\"}}\'',
    ],
)
def test_token_values_are_blanked_out(line: str) -> None:
    """A query token, a Bearer credential, a bearer subprotocol and a JSON token member lose
    their value; the rest of the line stays."""
    out = redact(line)
    assert SECRET not in out and REDACTED in out
    assert out.split(REDACTED)[0] == line.split(SECRET)[0]


def test_lines_without_a_token_are_untouched() -> None:
    """Ordinary lines (a route, a seq, the word token in prose) are left as they are."""
    for line in ('"POST /v1/missions/3/route HTTP/1.1" 200', "a token was refused", "seq=4"):
        assert redact(line) == line


def test_uvicorn_logs_through_the_filter(capsys: pytest.CaptureFixture[str]) -> None:
    """With :func:`uvicorn_log_config`, uvicorn's error and access loggers write no token:
    the filter sits on both handlers and rewrites the formatted message."""
    config = uvicorn_log_config()
    assert all("redact" in h["filters"] for h in config["handlers"].values())
    logging.config.dictConfig(config)
    try:
        logging.getLogger("uvicorn.error").info(
            '%s - "WebSocket %s" [accepted]', "127.0.0.1:5555", f"/v1/events?token={SECRET}"
        )
        logging.getLogger("uvicorn.access").info(
            '%s - "%s %s HTTP/%s" %d',
            "127.0.0.1:5555",
            "GET",
            f"/v1/fleet?token={SECRET}",
            "1.1",
            401,
        )
        err = capsys.readouterr()
        text = err.err + err.out
        assert "/v1/events?token=" in text and "/v1/fleet?token=" in text
        assert SECRET not in text
    finally:
        for name in ("uvicorn", "uvicorn.error", "uvicorn.access"):
            logger = logging.getLogger(name)
            logger.handlers.clear()
            logger.propagate = True


def test_the_filter_never_drops_a_record() -> None:
    """The filter rewrites, it does not suppress."""
    record = logging.LogRecord("x", logging.INFO, __file__, 1, "token=%s", (SECRET,), None)
    assert RedactSecrets().filter(record) is True
    assert record.getMessage() == f"token={REDACTED}"
