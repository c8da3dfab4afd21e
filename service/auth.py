"""Bearer tokens with two roles: ``observer`` reads, ``operator`` does everything.

Tokens come from a tokens file and the environment (formats: :mod:`service.tokens`). Both
may be given; their tokens are merged (a token listed twice, plain or hashed, is an error).
With no token at all the service refuses to start unless ``insecure_dev`` is set, in which
case requests without a token act as operator. Tokens are compared in constant time (SHA-256
digests, every entry compared, no early exit) and never logged: a principal is named by its
entry's name, or by where its token was defined (``tokens.txt:3``, ``env:1``).

A table keeps its :class:`TokenSources` and :meth:`TokenTable.reload` re-reads them while
the service runs (:mod:`service.token_reload` calls it on SIGHUP and when the file changes):
the new entries replace the old in one assignment, on the same object every request and
stream holds, or not at all.
"""

from __future__ import annotations

import hmac
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import SecretStr

from service.errors import ConfigError
from service.tokens import (
    Role,
    TokenEntry,
    check_secret,
    parse_tokens_env,
    parse_tokens_file,
    token_digest,
)

if TYPE_CHECKING:
    from service.settings import Settings


@dataclass(frozen=True)
class Principal:
    """Who made a request: a name for logs (never the token), a role, where it is defined.

    ``name`` is the token entry's name, or ``source`` (``tokens.txt:3``, ``env:1``) for an
    entry without one.
    """

    name: str
    role: Role
    source: str


ANONYMOUS_OPERATOR = Principal(
    name="anonymous (insecure-dev)", role=Role.OPERATOR, source="insecure-dev"
)

#: A file's identity and version as ``stat`` tells it: (inode, size, mtime in ns).
FileStamp = tuple[int, int, int]


def file_stamp(path: Path) -> FileStamp | None:
    """``path``'s :data:`FileStamp`, or None if it cannot be stat'ed (missing, no access)."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)


@dataclass(frozen=True)
class TokenSources:
    """Where a table's tokens come from, and the rules they are read by.

    Parameters
    ----------
    file
        The tokens file, if any.
    env
        ``PARADEGUARD_TOKENS``'s value as the service started with it (a process's
        environment does not change: a reload re-reads the same entries).
    insecure_dev
        Placeholder and short tokens are warned about, not refused, and no token at all
        means anonymous operator.
    """

    file: Path | None = None
    env: SecretStr | None = None
    insecure_dev: bool = False

    @classmethod
    def from_settings(cls, settings: Settings) -> TokenSources:
        return cls(
            file=None if settings.tokens_file is None else Path(settings.tokens_file),
            env=settings.tokens,
            insecure_dev=settings.insecure_dev,
        )

    def read(self) -> list[TokenEntry]:
        """Every entry of the file and the environment, each checked.

        Raises
        ------
        ConfigError
            An unreadable or malformed tokens file, a placeholder/short token outside dev,
            no token at all outside dev. Messages name ``file:line`` and hold no token.
        """
        entries: list[TokenEntry] = []
        if self.file is not None:
            try:
                text = self.file.read_text(encoding="utf-8")
            except OSError as exc:
                raise ConfigError(f"{self.file}: cannot read tokens file: {exc.strerror}") from None
            except UnicodeDecodeError as exc:
                raise ConfigError(f"{self.file}: not UTF-8 text (byte {exc.start})") from None
            entries.extend(parse_tokens_file(text, str(self.file)))
        if self.env is not None:
            entries.extend(parse_tokens_env(self.env.get_secret_value()))
        for entry in entries:
            if entry.hashed:
                continue  # a hash tells nothing of its token's length
            try:
                check_secret(
                    f"token at {entry.source}", entry.token, insecure_dev=self.insecure_dev
                )
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
        if not entries and not self.insecure_dev:
            held = "" if self.file is None else f" ({self.file} holds none)"
            raise ConfigError(
                f"no bearer token configured{held}: give a tokens file (--tokens /"
                " PARADEGUARD_TOKENS_FILE) or PARADEGUARD_TOKENS, or run with --insecure-dev"
            )
        return entries


@dataclass(frozen=True)
class _Snapshot:
    """What a table holds at one moment; replaced whole, so no reader sees half a reload."""

    entries: tuple[tuple[bytes, Principal], ...]
    allow_anonymous: bool
    stamp: FileStamp | None


def _snapshot(
    entries: Iterable[TokenEntry], allow_anonymous: bool, stamp: FileStamp | None
) -> _Snapshot:
    table: list[tuple[bytes, Principal]] = []
    seen: dict[bytes, str] = {}
    for entry in entries:
        digest = entry.digest
        if digest in seen:
            raise ConfigError(f"{entry.source}: token already defined at {seen[digest]}")
        seen[digest] = entry.source
        table.append((digest, Principal(name=entry.label, role=entry.role, source=entry.source)))
    return _Snapshot(tuple(table), allow_anonymous, stamp)


class TokenTable:
    """The configured tokens; :meth:`authenticate` maps a presented token to a principal.

    Parameters
    ----------
    entries
        Token (or its hash), role, where it was defined, name.
    allow_anonymous
        Requests without a token are :data:`ANONYMOUS_OPERATOR` (insecure-dev, no tokens).
    sources
        Where ``entries`` were read from, for :meth:`reload` (:meth:`from_sources` sets it).

    Raises
    ------
    ConfigError
        A token defined twice (plain or hashed).
    """

    def __init__(
        self,
        entries: Iterable[TokenEntry],
        *,
        allow_anonymous: bool = False,
        sources: TokenSources | None = None,
        stamp: FileStamp | None = None,
    ) -> None:
        self._snap = _snapshot(entries, allow_anonymous, stamp)
        self.sources = sources

    @classmethod
    def from_sources(cls, sources: TokenSources) -> TokenTable:
        """A table of what ``sources`` hold now (raises as :meth:`TokenSources.read`)."""
        entries, stamp = _read(sources)
        return cls(
            entries,
            allow_anonymous=not entries and sources.insecure_dev,
            sources=sources,
            stamp=stamp,
        )

    @property
    def allow_anonymous(self) -> bool:
        return self._snap.allow_anonymous

    @property
    def stamp(self) -> FileStamp | None:
        """The tokens file's stamp taken just before the entries in use were read."""
        return self._snap.stamp

    def __len__(self) -> int:
        return len(self._snap.entries)

    def counts(self) -> dict[Role, int]:
        """How many tokens of each role (roles without one left out)."""
        counts = {role: 0 for role in Role}
        for _, principal in self._snap.entries:
            counts[principal.role] += 1
        return {role: n for role, n in counts.items() if n}

    def authenticate(self, token: str) -> Principal | None:
        """The principal owning ``token``, or None; time does not depend on which matched."""
        presented = token_digest(token)
        found: Principal | None = None
        for digest, principal in self._snap.entries:  # one snapshot, even mid-reload
            if hmac.compare_digest(presented, digest):
                found = principal
        return found

    def reload(self) -> dict[Role, int]:
        """Re-read the sources by the start-up rules and use their tokens from now on.

        Returns the new :meth:`counts`. On any error the tokens in use stay as they were.

        Raises
        ------
        ConfigError
            No sources (a table built from entries), or as :meth:`TokenSources.read` and a
            duplicated token.
        """
        if self.sources is None:
            raise ConfigError("this token table was not read from a file or the environment")
        entries, stamp = _read(self.sources)
        snap = _snapshot(entries, not entries and self.sources.insecure_dev, stamp)
        self._snap = snap  # the one step that changes what authenticate sees
        return self.counts()


def _read(sources: TokenSources) -> tuple[list[TokenEntry], FileStamp | None]:
    # stamped before reading: a write during the read changes the stamp, so it is seen again
    stamp = None if sources.file is None else file_stamp(sources.file)
    return sources.read(), stamp


def load_token_table(settings: Settings) -> TokenTable:
    """The token table ``settings`` describe; refuses to start without tokens outside dev.

    Raises
    ------
    ConfigError
        No token configured (and not insecure-dev), an unreadable or malformed tokens file,
        a placeholder/short token outside dev, a duplicated token.
    """
    return TokenTable.from_sources(TokenSources.from_settings(settings))
