"""Tests of token reloading with the service running: a rewritten tokens file takes effect
within ~2 s on the same table and fleet, a broken one keeps the old tokens, SIGHUP reloads a
real ``paradeguard serve``."""

from __future__ import annotations

import asyncio
import logging
import os
import re
import signal
import time
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest
from fastapi import FastAPI

from service.assembly import build_app
from service.auth import TokenTable, load_token_table
from service.errors import ConfigError
from service.fleet_link import link_of
from service.settings import Settings
from service.token_reload import TokenReloader
from tests.service.test_serve import ServeProcess, write_tokens

ALICE = "al-1c2b9e8f4a6c3d5e0b1a2f7d"
BOB = "bo-8a1c7d2b9f0e6a3c5d8b1f4e"
CAROL = "ca-5d0e9f8a7b6c5d4e3f2a1b0c"
TOKENS = (ALICE, BOB, CAROL)


def _auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def _replace(path: Path, text: str) -> None:
    """Write ``path`` as editors and deploy tools do: a new file renamed over the old."""
    fresh = path.with_suffix(".new")
    write_tokens(fresh, text)
    os.replace(fresh, path)


@pytest.fixture
def tokens_file(tmp_path: Path) -> Path:
    path = tmp_path / "tokens.txt"
    write_tokens(path, f"{ALICE} operator alice\n")
    return path


@pytest.fixture
async def app(tmp_path: Path, tokens_file: Path) -> AsyncIterator[FastAPI]:
    """The production app (every extension, an empty fleet), started; polling with a token
    that is not in yet must not trip the failed-authentication limit."""
    settings = Settings(
        db_path=tmp_path / "x.db", tokens_file=tokens_file, auth_failures_allowed=10_000
    )
    app = build_app(settings)
    async with app.router.lifespan_context(app):
        yield app


@pytest.fixture
async def client(app: FastAPI) -> AsyncIterator[httpx.AsyncClient]:
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
        yield c


async def _status_becomes(
    client: httpx.AsyncClient, token: str, status: int, within_s: float = 2.5
) -> float:
    """Seconds until GET /v1/missions with ``token`` answers ``status`` (fails past
    ``within_s``)."""
    started = time.monotonic()
    while (got := (await client.get("/v1/missions", headers=_auth(token))).status_code) != status:
        assert time.monotonic() - started < within_s, f"still {got} after {within_s} s"
        await asyncio.sleep(0.1)
    return time.monotonic() - started


async def test_a_rewritten_file_takes_effect_on_the_running_service(
    app: FastAPI, client: httpx.AsyncClient, tokens_file: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Added in place, then removed by a rename: each change works within ~2 s, on the same
    token table and fleet link, and the log counts roles without a token value."""
    caplog.set_level(logging.INFO, logger="service.token_reload")
    table, link = app.state.tokens, link_of(app)
    assert (await client.get("/v1/missions", headers=_auth(ALICE))).status_code == 200
    assert (await client.get("/v1/missions", headers=_auth(BOB))).status_code == 401
    with tokens_file.open("a", encoding="utf-8") as handle:  # same inode, new size
        handle.write(f"{BOB} observer bob\n")
    assert await _status_becomes(client, BOB, 200) < 2.0
    assert (await client.post("/v1/missions", json={}, headers=_auth(BOB))).status_code == 403
    _replace(tokens_file, f"{BOB} operator bob\n{CAROL} observer carol\n")
    assert await _status_becomes(client, ALICE, 401) < 2.0
    assert (await client.get("/v1/missions", headers=_auth(CAROL))).status_code == 200
    assert app.state.tokens is table and link_of(app) is link
    reloads = [r.getMessage() for r in caplog.records if r.name == "service.token_reload"]
    assert reloads == [
        "tokens reloaded (file changed): 1 observer, 1 operator",
        "tokens reloaded (file changed): 1 observer, 1 operator",
    ]
    assert not any(token in caplog.text for token in TOKENS)


BROKEN: list[tuple[str | bytes | None, str]] = [
    (f"{BOB} operator bob\n{CAROL} admin carol\n", ":2: unknown role 'admin'"),
    (f"{BOB} operator bob\n{BOB} observer bob2\n", ":2: token already defined at"),
    (f"{BOB} operator\n{CAROL}\n", ":2: expected 'TOKEN ROLE [NAME]'"),
    (f"{BOB} operator bob\nsha256:abc observer\n", ":2: a hashed token must be"),
    (f"{BOB} operator bob\nchangeme-{CAROL} observer\n", "2 is a placeholder value"),
    ("# everyone removed\n", "holds none"),
    (None, "cannot read tokens file"),
    (b"\xff\xfe operator\n", "not UTF-8 text"),
]


def _write(path: Path, text: str | bytes | None) -> None:
    if text is None:
        path.unlink()
    elif isinstance(text, bytes):
        path.write_bytes(text)
    else:
        _replace(path, text)


@pytest.mark.parametrize(("text", "reason"), BROKEN)
def test_a_failed_reload_changes_nothing(
    tmp_path: Path, tokens_file: Path, text: str | bytes | None, reason: str
) -> None:
    """Bad line, duplicate, bad hash, placeholder, no tokens, a missing or binary file: the
    reload raises naming the file (and line) without a token; the old tokens still work."""
    settings = Settings(db_path=tmp_path / "x.db", tokens_file=tokens_file)
    table = load_token_table(settings)
    _write(tokens_file, text)
    with pytest.raises(ConfigError, match=re.escape(reason)) as info:
        table.reload()
    assert str(tokens_file) in str(info.value)
    assert not any(token in str(info.value) for token in TOKENS)
    assert table.authenticate(ALICE) is not None and table.authenticate(BOB) is None
    assert len(table) == 1


async def test_a_broken_rewrite_keeps_the_old_tokens(
    app: FastAPI, client: httpx.AsyncClient, tokens_file: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The watcher sees a broken file: the old tokens stay, one error names file:line and
    holds no token; the next good file is taken."""
    reloader = app.state.token_reloader
    assert isinstance(reloader, TokenReloader)
    _replace(tokens_file, f"{BOB} operator bob\n{CAROL} admin carol\n")
    started = time.monotonic()
    while reloader.failures == 0:
        assert time.monotonic() - started < 2.5, "the change was not noticed"
        await asyncio.sleep(0.05)
    assert (await client.get("/v1/missions", headers=_auth(ALICE))).status_code == 200
    assert (await client.get("/v1/missions", headers=_auth(BOB))).status_code == 401
    (error,) = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert f"{tokens_file}:2: unknown role 'admin'" in error and "the 1 in use stay" in error
    _replace(tokens_file, f"{BOB} operator bob\n")
    await _status_becomes(client, BOB, 200)
    assert (await client.get("/v1/missions", headers=_auth(ALICE))).status_code == 401
    assert (reloader.failures, reloader.reloads) == (1, 1)
    assert not any(token in caplog.text for token in TOKENS)


async def test_sighup_handler_lives_with_the_app(tmp_path: Path, tokens_file: Path) -> None:
    """In the main thread the lifespan installs a SIGHUP handler and restores the old one."""
    before = signal.getsignal(signal.SIGHUP)
    app = build_app(Settings(db_path=tmp_path / "x.db", tokens_file=tokens_file))
    async with app.router.lifespan_context(app):
        assert signal.getsignal(signal.SIGHUP) is not before
        assert isinstance(app.state.tokens, TokenTable)
    assert signal.getsignal(signal.SIGHUP) == before
    assert app.state.token_reloader is None


def _rewrite_unseen(path: Path, text: str) -> None:
    """Rewrite ``path`` in place to ``text`` of the same size and put its mtime back: its
    stat stamp does not change, so only SIGHUP can make the service read it."""
    st = path.stat()
    data = text.encode("utf-8")
    assert len(data) == st.st_size
    with path.open("r+b") as handle:
        handle.write(data)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    after = path.stat()
    assert (after.st_ino, after.st_size, after.st_mtime_ns) == (
        st.st_ino,
        st.st_size,
        st.st_mtime_ns,
    )


def test_sighup_reloads_a_real_serve_process(tmp_path: Path) -> None:
    """A change stat cannot see stays unseen by the watcher; SIGHUP to the process loads it
    within ~2 s, the log counts the roles, and no token appears in any log line."""
    path = tmp_path / "tokens.txt"
    write_tokens(path, f"{ALICE} operator alice\n")
    args = ("--tokens", "tokens.txt", "--db", "x.db")
    with ServeProcess(*args, cwd=tmp_path) as server, httpx.Client(timeout=5.0) as client:
        client.base_url = httpx.URL(server.url)
        assert client.get("/v1/missions", headers=_auth(ALICE)).status_code == 200
        _rewrite_unseen(path, f"{BOB} observer bobbb\n")
        time.sleep(1.5)  # more than a poll interval: the watcher had its chance
        assert client.get("/v1/missions", headers=_auth(BOB)).status_code == 401
        os.kill(server.pid, signal.SIGHUP)
        server.wait_for(r"tokens reloaded \(SIGHUP\): 1 observer$", 2.0)
        assert client.get("/v1/missions", headers=_auth(BOB)).status_code == 200
        assert client.get("/v1/missions", headers=_auth(ALICE)).status_code == 401
        assert client.get("/healthz").status_code == 200
    assert server.stopped_cleanly()
    assert not any(token in line for line in server.lines for token in TOKENS)
