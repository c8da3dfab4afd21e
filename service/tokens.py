"""Bearer token sources and what a token may be; parsing only, no settings, no requests.

Sources
-------
- A tokens file (``--tokens FILE`` / ``PARADEGUARD_TOKENS_FILE``): one ``TOKEN ROLE`` per
  line, separated by whitespace; ``#`` starts a comment; blank lines are ignored::

      # token                          role
      3f9c0e2b8a7d4c1e9b6a5f0d2c8e7a14 operator   # event control
      b71d0c9e4f2a8b3c6d5e1f0a9b8c7d62 observer   # dashboard

- The environment (``PARADEGUARD_TOKENS``): ``TOKEN:ROLE`` entries separated by commas.

Each entry is named by where it was defined (``tokens.txt:3``, ``env:1``). Outside
insecure-dev mode a placeholder or short token is refused (:func:`check_secret`).
:mod:`service.settings` checks ``PARADEGUARD_TOKENS`` with these; :mod:`service.auth` builds
the token table from both sources.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from enum import StrEnum

from service.errors import ConfigError


class Role(StrEnum):
    OBSERVER = "observer"
    OPERATOR = "operator"

    def allows(self, needed: Role) -> bool:
        """Whether this role may do what ``needed`` may (operator includes observer)."""
        return self is Role.OPERATOR or needed is Role.OBSERVER


@dataclass(frozen=True)
class TokenEntry:
    token: str
    role: Role
    source: str  # "file.txt:3" or "env:1"


#: Secrets that are never accepted outside insecure-dev mode (compared case-insensitively).
PLACEHOLDER_SECRETS = frozenset(
    {"", "changethis", "changeme", "change-me", "secret", "password", "token", "test", "dev"}
)
_PLACEHOLDER_WORDS = ("changethis", "changeme", "change-me", "placeholder", "example")
#: Shortest token accepted outside insecure-dev mode.
MIN_TOKEN_LENGTH = 16


def check_secret(name: str, value: str, *, insecure_dev: bool) -> None:
    """Refuse a placeholder or short secret, or only warn about it in insecure-dev mode.

    Raises
    ------
    ValueError
        ``value`` is a placeholder or shorter than :data:`MIN_TOKEN_LENGTH`, outside dev.
    """
    lowered = value.strip().lower()
    if lowered in PLACEHOLDER_SECRETS or any(word in lowered for word in _PLACEHOLDER_WORDS):
        problem = f"{name} is a placeholder value"
    elif len(value) < MIN_TOKEN_LENGTH:
        problem = f"{name} is shorter than {MIN_TOKEN_LENGTH} characters"
    else:
        return
    if insecure_dev:
        warnings.warn(f"{problem}; accepted only because insecure_dev is set", stacklevel=2)
        return
    raise ValueError(f"{problem}; set a real secret (or run with --insecure-dev)")


def _role(text: str, where: str) -> Role:
    try:
        return Role(text.strip().lower())
    except ValueError:
        raise ConfigError(
            f"{where}: unknown role {text.strip()!r} (expected observer or operator)"
        ) from None


def parse_tokens_file(text: str, source: str) -> list[TokenEntry]:
    """Parse a tokens file's text (see the module docstring); ``source`` names it in errors."""
    entries: list[TokenEntry] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        where = f"{source}:{lineno}"
        parts = line.split()
        if len(parts) != 2:
            raise ConfigError(f"{where}: expected 'TOKEN ROLE', got {len(parts)} fields")
        entries.append(TokenEntry(parts[0], _role(parts[1], where), where))
    return entries


def parse_tokens_env(value: str) -> list[TokenEntry]:
    """Parse ``PARADEGUARD_TOKENS`` (``TOKEN:ROLE,TOKEN:ROLE``)."""
    entries: list[TokenEntry] = []
    for i, raw in enumerate(value.split(","), start=1):
        item = raw.strip()
        if not item:
            continue
        where = f"env:{i}"
        token, sep, role = item.rpartition(":")
        if not sep or not token.strip():
            raise ConfigError(f"{where}: expected 'TOKEN:ROLE'")
        entries.append(TokenEntry(token.strip(), _role(role, where), where))
    return entries
