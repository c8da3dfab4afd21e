"""Tests of token names and hashes (``TOKEN ROLE [NAME]``, ``sha256:...``) and of
``paradeguard tokens``, run through the real console entry point."""

from __future__ import annotations

import hashlib
import io
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import SecretStr, ValidationError

from service.auth import ANONYMOUS_OPERATOR, Principal, TokenTable, load_token_table
from service.cli import main
from service.errors import ConfigError
from service.settings import Settings
from service.tokens import Role, TokenEntry, hash_token, parse_tokens_env, parse_tokens_file

OP = "op-7d1c2b9e8f4a6c3d5e0b1a2f"
OB = "ob-4e8a1c7d2b9f0e6a3c5d8b1f"


def _sha(token: str) -> str:
    return "sha256:" + hashlib.sha256(token.encode()).hexdigest()


def test_names_in_file_and_environment(tmp_path: Path) -> None:
    """NAME is the principal's name; without one the principal is named by its source."""
    path = tmp_path / "tokens.txt"
    path.write_text(f"{OP} operator alice@ops\n{OB} observer\n")
    third = "th-0a9b8c7d6e5f4a3b2c1d0e9f"
    settings = Settings(
        db_path=tmp_path / "x.db", tokens_file=path, tokens=SecretStr(f"{third}:observer:wall.3")
    )
    table = load_token_table(settings)
    assert table.authenticate(OP) == Principal("alice@ops", Role.OPERATOR, f"{path}:1")
    assert table.authenticate(OB) == Principal(f"{path}:2", Role.OBSERVER, f"{path}:2")
    assert table.authenticate(third) == Principal("wall.3", Role.OBSERVER, "env:1")
    assert ANONYMOUS_OPERATOR.name == "anonymous (insecure-dev)"


def test_hashed_entries_match_their_token(tmp_path: Path) -> None:
    """A 'sha256:<hex>' entry (any hex case) lets its token in; the hash itself does not."""
    path = tmp_path / "tokens.txt"
    path.write_text(f"{_sha(OP).upper().replace('SHA256', 'sha256')} operator alice\n")
    table = load_token_table(
        Settings(
            db_path=tmp_path / "x.db", tokens_file=path, tokens=SecretStr(f"{_sha(OB)}:observer")
        )
    )
    op, ob = table.authenticate(OP), table.authenticate(OB)
    assert op is not None and (op.name, op.role) == ("alice", Role.OPERATOR)
    assert ob is not None and (ob.name, ob.role) == ("env:1", Role.OBSERVER)
    assert table.authenticate(_sha(OP)) is None
    assert hash_token(OP) == _sha(OP)


def test_a_hash_skips_the_length_check_but_not_its_own(tmp_path: Path) -> None:
    """The hash of a short token cannot be checked, so it loads; a malformed hash does not."""
    path = tmp_path / "tokens.txt"
    path.write_text(f"{_sha('short')} operator\n")
    assert load_token_table(Settings(db_path=tmp_path / "x.db", tokens_file=path)).authenticate(
        "short"
    )
    path.write_text("sha256:" + "0" * 63 + "g operator\n")
    with pytest.raises(ConfigError, match=rf"{re.escape(str(path))}:1: a hashed token must be"):
        load_token_table(Settings(db_path=tmp_path / "x.db", tokens_file=path))


@pytest.mark.parametrize("hashed_first", [True, False])
def test_a_token_and_its_hash_are_a_duplicate(tmp_path: Path, hashed_first: bool) -> None:
    """The same token listed plain and hashed is one token defined twice."""
    lines = [f"{OP} operator alice", f"{_sha(OP)} observer bob"]
    path = tmp_path / "tokens.txt"
    path.write_text("\n".join(reversed(lines) if hashed_first else lines) + "\n")
    with pytest.raises(ConfigError, match=rf"{re.escape(str(path))}:2: token already defined at"):
        load_token_table(Settings(db_path=tmp_path / "x.db", tokens_file=path))


@pytest.mark.parametrize(
    ("value", "token", "role", "name"),
    [
        (f"{OP}:operator", OP, Role.OPERATOR, None),
        (f"{OP}:Operator:alice", OP, Role.OPERATOR, "alice"),
        (f"{_sha(OP)}:observer", _sha(OP), Role.OBSERVER, None),
        (f"{_sha(OP)}:observer:wall", _sha(OP), Role.OBSERVER, "wall"),
        (f"a:b:{OP}:operator", f"a:b:{OP}", Role.OPERATOR, None),
        (f"x:operator:{OP}:observer", f"x:operator:{OP}", Role.OBSERVER, None),
    ],
)
def test_env_entries_are_read_from_the_right(
    value: str, token: str, role: Role, name: str | None
) -> None:
    """TOKEN:ROLE[:NAME]: a last field that is a role ends the entry, a token keeps its ':'."""
    (entry,) = parse_tokens_env(value)
    assert (entry.token, entry.role, entry.name, entry.source) == (token, role, name, "env:1")


@pytest.mark.parametrize(
    ("value", "reason"),
    [
        (f"{OP}", r"env:1: expected 'TOKEN:ROLE\[:NAME\]'"),
        (f"{OP}:admin", "env:1: unknown role 'admin'"),
        (f"{OP}:operator:", "env:1: a token name must be"),
        (f"{OP}:operator:bad name", "env:1: a token name must be"),
        (f"{OP}:admin:alice", "env:1: unknown role 'admin'"),
        (f"{OB}:observer,sha256:12ab:operator", "env:2: a hashed token must be"),
        (f"{OP}:operator:" + "n" * 65, "env:1: a token name must be"),
    ],
)
def test_bad_env_entries(value: str, reason: str) -> None:
    """Each bad entry is a ConfigError naming env:N."""
    with pytest.raises(ConfigError, match=reason):
        parse_tokens_env(value)


def test_settings_refuse_a_bad_env_name(tmp_path: Path) -> None:
    """PARADEGUARD_TOKENS with a bad name is refused when the settings are built."""
    with pytest.raises(ValidationError, match="token name"):
        Settings(db_path=tmp_path / "x.db", tokens=SecretStr(f"{OP}:operator:a/b"))


def test_errors_and_reprs_hold_no_token() -> None:
    """A shuffled line's token is not quoted in the error; an entry's repr leaves it out."""
    with pytest.raises(ConfigError) as info:
        parse_tokens_file(f"alice {OP} operator\n", "t.txt")
    assert OP not in str(info.value) and "t.txt:1: unknown role" in str(info.value)
    with pytest.raises(ConfigError) as info:
        parse_tokens_env(f"sha256:{OP}:operator")
    assert OP not in str(info.value)
    entry = TokenEntry(OP, Role.OPERATOR, "t.txt:1", "alice")
    assert OP not in repr(entry) and "alice" in repr(entry)
    assert OP not in repr(TokenTable([entry]).authenticate(OP))


# -- paradeguard tokens ---------------------------------------------------------------------


def _paradeguard(*args: str, stdin: str = "") -> subprocess.CompletedProcess[str]:
    script = Path(sys.executable).with_name("paradeguard")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "service.cli"]
    return subprocess.run(
        [*command, *args],
        input=stdin,
        capture_output=True,
        text=True,
        timeout=60,
        env={k: v for k, v in os.environ.items() if not k.startswith("PARADEGUARD_")},
        check=False,
    )


def test_tokens_new_prints_a_hashed_line_and_the_token_once(tmp_path: Path) -> None:
    """The console command: the token on stderr, a 'sha256:... operator alice' line on stdout
    that the service accepts; two runs make two different tokens."""
    first = _paradeguard("tokens", "new", "--role", "operator", "--name", "alice")
    assert first.returncode == 0, first.stderr
    token = re.fullmatch(r"token for alice \(operator\), shown once: (\S+)\n", first.stderr)
    assert token is not None and len(token.group(1)) >= 43
    line = first.stdout.strip()
    assert line == f"{_sha(token.group(1))} operator alice" and token.group(1) not in line
    second = _paradeguard("tokens", "new", "--role", "observer", "--name", "wall")
    path = tmp_path / "tokens.txt"
    path.write_text(first.stdout + second.stdout)
    table = load_token_table(Settings(db_path=tmp_path / "x.db", tokens_file=path))
    assert table.authenticate(token.group(1)) == Principal("alice", Role.OPERATOR, f"{path}:1")
    assert table.counts() == {Role.OPERATOR: 1, Role.OBSERVER: 1}


def test_tokens_new_plain_and_bad_name(capsys: pytest.CaptureFixture[str]) -> None:
    """--plain puts the token itself in the line; a bad name is exit status 2."""
    assert main(["tokens", "new", "--role", "observer", "--name", "wall", "--plain"]) == 0
    out, err = capsys.readouterr()
    token = err.rsplit(" ", 1)[1].strip()
    assert out == f"{token} observer wall\n"
    assert main(["tokens", "new", "--role", "observer", "--name", "no spaces"]) == 2
    assert "token name must be" in capsys.readouterr().err


def test_tokens_hash_reads_stdin(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """'tokens hash' prints the sha256 form of the token on stdin; a short one, or one that
    is already a hash, is exit status 2."""
    done = _paradeguard("tokens", "hash", stdin=f"{OP}\n")
    assert done.returncode == 0 and done.stdout == f"{_sha(OP)}\n"
    for text, reason in [
        ("tiny\n", "shorter than 16"),
        (_sha(OP), "already a hash"),
        ("", "no token"),
    ]:
        monkeypatch.setattr(sys, "stdin", io.StringIO(text))
        assert main(["tokens", "hash"]) == 2
        assert reason in capsys.readouterr().err


def test_tokens_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """'tokens check FILE' counts the roles of a good file, names the line of a bad one."""
    path = tmp_path / "tokens.txt"
    path.write_text(f"{OP} operator alice\n{_sha(OB)} observer\n")
    assert main(["tokens", "check", str(path)]) == 0
    assert capsys.readouterr().out == f"{path}: 2 tokens (1 observer, 1 operator)\n"
    path.write_text(f"{OP} operator alice\n{OP} observer bob\n")
    assert main(["tokens", "check", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}:2: token already defined at {path}:1" in err and OP not in err
