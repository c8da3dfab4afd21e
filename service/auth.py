"""Bearer tokens with two roles: ``observer`` reads, ``operator`` does everything.

Tokens come from a tokens file and the environment (formats: :mod:`service.tokens`). Both
may be given; their tokens are merged (a token listed twice is an error). With no token
at all the service refuses to start unless ``insecure_dev`` is set, in which case requests
without a token act as operator. Tokens are compared in constant time (SHA-256 digests, every
entry compared, no early exit) and never logged: a principal is named by where its token
was defined (``tokens.txt:3``, ``env:1``).
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from service.errors import ConfigError
from service.tokens import Role, TokenEntry, check_secret, parse_tokens_env, parse_tokens_file

if TYPE_CHECKING:
    from service.settings import Settings


@dataclass(frozen=True)
class Principal:
    """Who made a request: a label (never the token) and a role."""

    name: str
    role: Role


ANONYMOUS_OPERATOR = Principal(name="anonymous (insecure-dev)", role=Role.OPERATOR)


def _digest(token: str) -> bytes:
    return hashlib.sha256(token.encode("utf-8")).digest()


class TokenTable:
    """The configured tokens; :meth:`authenticate` maps a presented token to a principal.

    Parameters
    ----------
    entries
        Token, role and where it was defined.
    allow_anonymous
        Requests without a token are :data:`ANONYMOUS_OPERATOR` (insecure-dev, no tokens).
    """

    def __init__(self, entries: Iterable[TokenEntry], *, allow_anonymous: bool = False) -> None:
        self._entries: list[tuple[bytes, Principal]] = []
        seen: dict[bytes, str] = {}
        for entry in entries:
            digest = _digest(entry.token)
            if digest in seen:
                raise ConfigError(f"{entry.source}: token already defined at {seen[digest]}")
            seen[digest] = entry.source
            self._entries.append((digest, Principal(name=entry.source, role=entry.role)))
        self.allow_anonymous = allow_anonymous

    def __len__(self) -> int:
        return len(self._entries)

    def authenticate(self, token: str) -> Principal | None:
        """The principal owning ``token``, or None; time does not depend on which matched."""
        presented = _digest(token)
        found: Principal | None = None
        for digest, principal in self._entries:
            if hmac.compare_digest(presented, digest):
                found = principal
        return found


def load_token_table(settings: Settings) -> TokenTable:
    """The token table ``settings`` describe; refuses to start without tokens outside dev.

    Raises
    ------
    ConfigError
        No token configured (and not insecure-dev), an unreadable or malformed tokens file,
        a placeholder/short token outside dev, a duplicated token.
    """
    entries: list[TokenEntry] = []
    if settings.tokens_file is not None:
        path = Path(settings.tokens_file)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read tokens file: {exc.strerror}") from None
        entries.extend(parse_tokens_file(text, str(path)))
    if settings.tokens is not None:
        entries.extend(parse_tokens_env(settings.tokens.get_secret_value()))
    for entry in entries:
        try:
            check_secret(
                f"token at {entry.source}", entry.token, insecure_dev=settings.insecure_dev
            )
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    if not entries and not settings.insecure_dev:
        raise ConfigError(
            "no bearer token configured: give a tokens file (--tokens / PARADEGUARD_TOKENS_FILE)"
            " or PARADEGUARD_TOKENS, or run with --insecure-dev"
        )
    return TokenTable(entries, allow_anonymous=not entries and settings.insecure_dev)
