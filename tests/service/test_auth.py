"""Tests of bearer-token auth: token sources, refusal to start, and 401/403 through the app."""

from __future__ import annotations

import hmac
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
from pydantic import SecretStr, ValidationError

from service.app import create_app
from service.auth import TokenTable, load_token_table
from service.errors import ConfigError
from service.settings import Settings
from service.tokens import Role, TokenEntry, parse_tokens_env, parse_tokens_file

OP = "op-7d1c2b9e8f4a6c3d5e0b1a2f"
OB = "ob-4e8a1c7d2b9f0e6a3c5d8b1f"


def test_tokens_file_format(tmp_path: Path) -> None:
    """'TOKEN ROLE' lines, comments and blank lines; principals are named by file and line."""
    path = tmp_path / "tokens.txt"
    path.write_text(f"# parade-guard tokens\n\n{OP} operator  # event control\n{OB}\tOBSERVER\n")
    table = load_token_table(Settings(db_path=tmp_path / "x.db", tokens_file=path))
    assert len(table) == 2 and not table.allow_anonymous
    op = table.authenticate(OP)
    ob = table.authenticate(OB)
    assert op is not None and op.role is Role.OPERATOR and op.name == f"{path}:3"
    assert op.source == op.name  # no NAME: the principal is named by where it is defined
    assert ob is not None and ob.role is Role.OBSERVER
    assert table.authenticate(OP + "x") is None and table.authenticate("") is None


def test_env_tokens_merge_with_file(tmp_path: Path) -> None:
    """PARADEGUARD_TOKENS adds 'TOKEN:ROLE' entries to the file's."""
    path = tmp_path / "tokens.txt"
    path.write_text(f"{OP} operator\n")
    settings = Settings(
        db_path=tmp_path / "x.db", tokens_file=path, tokens=SecretStr(f" {OB}:observer ,")
    )
    table = load_token_table(settings)
    principal = table.authenticate(OB)
    assert len(table) == 2 and principal is not None and principal.name == "env:1"


def test_settings_read_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """PARADEGUARD_* variables configure Settings; the token value stays secret in repr."""
    monkeypatch.setenv("PARADEGUARD_TOKENS", f"{OP}:operator")
    monkeypatch.setenv("PARADEGUARD_DB_PATH", str(tmp_path / "env.db"))
    monkeypatch.setenv("PARADEGUARD_PORT", "9123")
    settings = Settings()
    assert settings.db_path == tmp_path / "env.db" and settings.port == 9123
    assert OP not in repr(settings)
    assert load_token_table(settings).authenticate(OP) is not None


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        (f"{OP}\n", r"expected 'TOKEN ROLE \[NAME\]', got 1 fields"),
        (f"{OP} admin\n", "unknown role 'admin'"),
        (f"{OP} operator alice extra\n", "got 4 fields"),
        (f"{OP} operator\n{OP} observer\n", "already defined at"),
        (f"{OP} operator al!ce\n", "token name must be"),
        (f"{OP} operator observer\n", "may not be a role word"),
        ("sha256:0123abc operator\n", "hashed token must be"),
    ],
)
def test_bad_tokens_file_refuses_to_start(tmp_path: Path, text: str, reason: str) -> None:
    """A malformed tokens file is a ConfigError naming the line."""
    path = tmp_path / "tokens.txt"
    path.write_text(text)
    with pytest.raises(ConfigError, match=reason):
        create_app(Settings(db_path=tmp_path / "x.db", tokens_file=path))


def test_parse_errors_name_the_line() -> None:
    """Errors point at 'source:line' / 'env:n'."""
    with pytest.raises(ConfigError, match=r"t\.txt:2"):
        parse_tokens_file(f"{OP} operator\nbroken\n", "t.txt")
    with pytest.raises(ConfigError, match="env:2"):
        parse_tokens_env(f"{OP}:operator,{OB}")


def test_no_token_refuses_to_start_unless_insecure_dev(tmp_path: Path) -> None:
    """Nothing configured: ConfigError; with insecure_dev the app starts, anonymous operator."""
    with pytest.raises(ConfigError, match="no bearer token configured"):
        create_app(Settings(db_path=tmp_path / "x.db"))
    table = load_token_table(Settings(db_path=tmp_path / "x.db", insecure_dev=True))
    assert table.allow_anonymous and len(table) == 0


def test_missing_tokens_file_refuses_to_start(tmp_path: Path) -> None:
    """An unreadable tokens file is a ConfigError, not a service without auth."""
    with pytest.raises(ConfigError, match="cannot read tokens file"):
        create_app(Settings(db_path=tmp_path / "x.db", tokens_file=tmp_path / "missing"))


@pytest.mark.parametrize("token", ["changethis", "CHANGEME", "short-token", "changeme-please-1234"])
def test_placeholder_tokens_refused_outside_dev(tmp_path: Path, token: str) -> None:
    """Placeholder or short tokens: refused (env and file) outside dev, a warning in dev."""
    with pytest.raises(ValidationError, match=r"placeholder|shorter"):
        Settings(db_path=tmp_path / "x.db", tokens=SecretStr(f"{token}:operator"))
    path = tmp_path / "tokens.txt"
    path.write_text(f"{token} operator\n")
    with pytest.raises(ConfigError, match=r"placeholder|shorter"):
        load_token_table(Settings(db_path=tmp_path / "x.db", tokens_file=path))
    with pytest.warns(UserWarning, match="insecure_dev"):
        table = load_token_table(
            Settings(db_path=tmp_path / "x.db", tokens_file=path, insecure_dev=True)
        )
    assert table.authenticate(token) is not None


def test_authenticate_compares_every_entry(monkeypatch: pytest.MonkeyPatch) -> None:
    """Constant time: every configured digest is compared, whichever one matches."""
    entries = [
        TokenEntry(f"token-{i:02d}-abcdefghijklmnop", Role.OBSERVER, f"t:{i}") for i in range(6)
    ]
    table = TokenTable(entries)
    calls: list[int] = []
    real = hmac.compare_digest

    def counting(a: bytes, b: bytes) -> bool:
        calls.append(1)
        return bool(real(a, b))

    monkeypatch.setattr(hmac, "compare_digest", counting)
    for token in (entries[0].token, entries[-1].token, "nobody"):
        calls.clear()
        table.authenticate(token)
        assert len(calls) == len(entries)


# -- through the HTTP API -------------------------------------------------------------------


async def test_missing_token_is_401_with_challenge(
    client: httpx.AsyncClient, mission_body: Callable[..., dict[str, Any]]
) -> None:
    """No Authorization header: 401, WWW-Authenticate: Bearer, body naming the header."""
    response = await client.post("/v1/missions", json=mission_body())
    assert response.status_code == 401
    assert response.headers["www-authenticate"] == "Bearer"
    body = response.json()
    assert body["error"] == "unauthorized"
    assert body["detail"][0]["field"] == "header.Authorization"
    assert (await client.get("/v1/missions")).status_code == 401


@pytest.mark.parametrize("header", [f"Bearer {OP}x", f"Basic {OP}", "Bearer", f"bearer  {OB[:-1]}"])
async def test_wrong_token_is_401(client: httpx.AsyncClient, header: str) -> None:
    """An unknown token or another scheme: 401."""
    response = await client.get("/v1/missions", headers={"Authorization": header})
    assert response.status_code == 401
    assert response.json()["error"] == "unauthorized"


async def test_observer_reads_operator_writes(
    client: httpx.AsyncClient,
    operator: dict[str, str],
    observer: dict[str, str],
    mission_body: Callable[..., dict[str, Any]],
) -> None:
    """Observer: GET ok, POST 403 (and nothing stored); operator: POST 201."""
    denied = await client.post("/v1/missions", json=mission_body(), headers=observer)
    assert denied.status_code == 403
    assert denied.json()["error"] == "forbidden"
    assert (await client.get("/v1/missions", headers=observer)).json()["count"] == 0
    created = await client.post("/v1/missions", json=mission_body(), headers=operator)
    assert created.status_code == 201
    mission_id = created.json()["id"]
    read = await client.get(f"/v1/missions/{mission_id}", headers=observer)
    assert read.status_code == 200 and read.json()["name"] == "parade"


async def test_auth_comes_before_existence(client: httpx.AsyncClient) -> None:
    """Without a token an unknown mission is 401, not 404: nothing leaks to strangers."""
    assert (await client.get("/v1/missions/12345")).status_code == 401


async def test_every_mutating_route_needs_operator(
    settings: Settings, observer: dict[str, str]
) -> None:
    """Every POST/PUT/PATCH/DELETE route of the app: 401 without token, 403 for an observer."""
    app = create_app(settings)
    # the OpenAPI document lists every route, however routers are nested
    mutating = [
        (method.upper(), path)
        for path, operations in app.openapi()["paths"].items()
        for method in operations
        if method in {"post", "put", "patch", "delete"}
    ]
    assert ("POST", "/v1/missions") in mutating
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            for method, path in mutating:
                url = path.replace("{mission_id}", "1").replace("{vehicle}", "d1")
                anonymous = await c.request(method, url)
                assert anonymous.status_code == 401, (method, path)
                as_observer = await c.request(method, url, headers=observer)
                assert as_observer.status_code == 403, (method, path)


async def test_insecure_dev_without_tokens_acts_as_operator(
    tmp_path: Path, mission_body: Callable[..., dict[str, Any]]
) -> None:
    """insecure_dev and no tokens: requests without a token may write."""
    app = create_app(Settings(db_path=tmp_path / "dev.db", insecure_dev=True))
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            response = await c.post("/v1/missions", json=mission_body())
            assert response.status_code == 201


async def test_insecure_dev_with_tokens_still_checks_them(tmp_path: Path) -> None:
    """insecure_dev only relaxes startup checks: configured tokens are still required."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        settings = Settings(
            db_path=tmp_path / "dev.db", insecure_dev=True, tokens=SecretStr("dev:observer")
        )
    with pytest.warns(UserWarning, match="placeholder"):
        app = create_app(settings)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            assert (await c.get("/v1/missions")).status_code == 401
            ok = await c.get("/v1/missions", headers={"Authorization": "Bearer dev"})
            assert ok.status_code == 200
