"""Tests of ``paradeguard serve``: flags over environment, refusal to start, real uvicorn,
the connection limit of a real ``paradeguard serve`` process.

:class:`ServeProcess` (a real ``paradeguard serve`` on a free loopback port) is shared with
``test_tls.py`` and ``test_token_reload.py``.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import TracebackType

import httpx
import pytest
import uvicorn

from service import serve
from service.app import create_app
from service.settings import Settings


class ServeProcess:
    """``paradeguard serve ARGS --port 0`` as a subprocess, as a context manager.

    Entering waits for uvicorn's "running on" line and sets :attr:`url`; leaving sends
    SIGTERM and waits for the exit status (:attr:`returncode`). stderr, uvicorn's and the
    service's log lines (and with ``access_log`` the access log), is read in a thread
    (:attr:`lines`); ``env`` adds variables to the (PARADEGUARD_-free) environment.
    """

    def __init__(
        self,
        *args: str,
        cwd: Path,
        startup_timeout_s: float = 60.0,
        access_log: bool = False,
        env: dict[str, str] | None = None,
    ) -> None:
        script = Path(sys.executable).with_name("paradeguard")
        command = [str(script)] if script.exists() else [sys.executable, "-m", "service.cli"]
        self.argv = [*command, "serve", "--port", "0", "--host", "127.0.0.1", *args]
        self.cwd = cwd
        self.startup_timeout_s = startup_timeout_s
        self.access_log = access_log
        self.extra_env = env or {}
        self.url = ""
        self.lines: list[str] = []
        self.returncode: int | None = None
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._eof = False

    def __enter__(self) -> ServeProcess:
        env = {k: v for k, v in os.environ.items() if not k.startswith("PARADEGUARD_")}
        self.proc = subprocess.Popen(
            self.argv,
            cwd=self.cwd,
            # the access log goes to stdout: merged with stderr into the lines, when asked for
            stdout=subprocess.PIPE if self.access_log else subprocess.DEVNULL,
            stderr=subprocess.STDOUT if self.access_log else subprocess.PIPE,
            text=True,
            env={**env, **self.extra_env, "PYTHONUNBUFFERED": "1"},
        )
        threading.Thread(target=self._read, daemon=True).start()
        try:
            found = self.wait_for(
                r"Uvicorn running on (https?://127\.0\.0\.1:\d+)", self.startup_timeout_s
            )
        except BaseException:
            self.stop()
            raise
        self.url = found.group(1)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self) -> None:
        stream = self.proc.stdout if self.access_log else self.proc.stderr
        assert stream is not None
        for line in stream:
            self._queue.put(line.rstrip("\n"))
        self._queue.put(None)

    def _next_line(self, timeout_s: float) -> str | None:
        """The next stderr line within ``timeout_s``, or None (none yet, or end of stream)."""
        if self._eof:
            return None
        try:
            item = self._queue.get(timeout=max(timeout_s, 0.0))
        except queue.Empty:
            return None
        if item is None:
            self._eof = True
            return None
        self.lines.append(item)
        return item

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match[str]:
        """The first stderr line (seen or to come) matching ``pattern``."""
        regex = re.compile(pattern)
        for seen in self.lines:
            if (found := regex.search(seen)) is not None:
                return found
        end = time.monotonic() + timeout_s
        while not self._eof and (left := end - time.monotonic()) > 0:
            line = self._next_line(left)
            if line is not None and (found := regex.search(line)) is not None:
                return found
        raise AssertionError(f"no line matching {pattern!r} in:\n" + "\n".join(self.lines))

    def stopped_cleanly(self) -> bool:
        """After leaving: the lifespan shut down (uvicorn then re-raises the SIGTERM)."""
        return self.returncode in (0, -signal.SIGTERM) and any(
            "Application shutdown complete" in line for line in self.lines
        )

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.returncode = self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.returncode = self.proc.wait(timeout=5)
        end = time.monotonic() + 5.0
        while not self._eof and time.monotonic() < end:
            self._next_line(end - time.monotonic())


def write_tokens(path: Path, text: str) -> None:
    path.write_text(text, encoding="utf-8")
    path.chmod(0o600)


def _parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    serve.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_flags_override_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """--db/--port win over PARADEGUARD_*; unset flags leave the environment's values."""
    monkeypatch.setenv("PARADEGUARD_DB_PATH", str(tmp_path / "env.db"))
    monkeypatch.setenv("PARADEGUARD_PORT", "9000")
    monkeypatch.setenv("PARADEGUARD_HOST", "0.0.0.0")
    settings = serve.build_settings(_parse("--db", str(tmp_path / "flag.db"), "--port", "9100"))
    assert settings.db_path == tmp_path / "flag.db"
    assert (settings.port, settings.host) == (9100, "0.0.0.0")
    assert settings.insecure_dev is False
    assert serve.build_settings(_parse("--insecure-dev")).insecure_dev is True
    monkeypatch.setenv("PARADEGUARD_SSL_KEYFILE", str(tmp_path / "env.key"))
    tls = serve.build_settings(
        _parse("--ssl-certfile", str(tmp_path / "c.pem"), "--max-connections", "7")
    )
    assert (tls.ssl_certfile, tls.ssl_keyfile) == (tmp_path / "c.pem", tmp_path / "env.key")
    assert tls.max_connections == 7


def test_refuses_to_start_without_tokens(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """No token and no --insecure-dev: exit status 2 and a message, nothing listens."""
    monkeypatch.delenv("PARADEGUARD_TOKENS", raising=False)
    monkeypatch.delenv("PARADEGUARD_TOKENS_FILE", raising=False)
    assert serve.run(_parse("--db", str(tmp_path / "x.db"))) == 2
    assert "no bearer token configured" in capsys.readouterr().err


def test_real_uvicorn_on_loopback(settings: Settings) -> None:
    """The app answers /healthz and refuses an anonymous write through a real server."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    config = uvicorn.Config(create_app(settings), log_level="warning", lifespan="on")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=lambda: asyncio.run(server.serve(sockets=[sock])))
    thread.start()
    try:
        for _ in range(200):
            if server.started:
                break
            threading.Event().wait(0.02)
        assert server.started
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=5.0) as client:
            health = client.get("/healthz")
            assert health.status_code == 200 and health.json()["status"] == "ok"
            assert client.post("/v1/missions", json={}).status_code == 401
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        sock.close()
    assert not thread.is_alive()


def test_max_connections_is_exact(tmp_path: Path) -> None:
    """--max-connections 2: two open connections are served, a third is answered 503, and
    once one closes the next is served again."""
    write_tokens(tmp_path / "tokens.txt", "op-7d1c2b9e8f4a6c3d5e0b1a2f operator alice\n")
    args = ("--tokens", "tokens.txt", "--db", "x.db", "--max-connections", "2")
    with ServeProcess(*args, cwd=tmp_path) as server:
        host, port = server.url.removeprefix("http://").split(":")
        with socket.create_connection((host, int(port)), timeout=5) as idle:
            with httpx.Client(base_url=server.url, timeout=5.0) as second:
                assert second.get("/healthz").status_code == 200
                with httpx.Client(base_url=server.url, timeout=5.0) as third:
                    refused = third.get("/healthz")
                    assert refused.status_code == 503
            idle.close()
            deadline = time.monotonic() + 5.0
            with httpx.Client(base_url=server.url, timeout=5.0) as again:
                while (status := again.get("/healthz").status_code) != 200:
                    assert time.monotonic() < deadline, status
                    time.sleep(0.05)
    assert server.stopped_cleanly()


def test_a_huge_websocket_message_closes_the_stream(tmp_path: Path) -> None:
    """The event stream reads one small token message: a 1 MB frame is refused by the
    server (close 1009, message too big) instead of being buffered."""
    import websockets.sync.client
    from websockets.exceptions import ConnectionClosed

    write_tokens(tmp_path / "tokens.txt", "op-7d1c2b9e8f4a6c3d5e0b1a2f operator alice\n")
    with ServeProcess("--tokens", "tokens.txt", "--db", "x.db", cwd=tmp_path) as server:
        url = server.url.replace("http://", "ws://") + "/v1/events"
        with websockets.sync.client.connect(url, max_size=None) as ws:
            ws.send("x" * (1024 * 1024))
            with pytest.raises(ConnectionClosed) as closed:
                ws.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009
        assert serve.WS_MAX_MESSAGE_BYTES < 1024 * 1024
