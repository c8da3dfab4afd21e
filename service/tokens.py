"""Bearer token sources and what a token may be; parsing only, no settings, no requests.

Sources
-------
- A tokens file (``--tokens FILE`` / ``PARADEGUARD_TOKENS_FILE``): one ``TOKEN ROLE [NAME]``
  per line, separated by whitespace; ``#`` starts a comment; blank lines are ignored::

      # token                                                                 role      name
      sha256:87cbebfeebc05f7c54ac9336c4b4bbec831227a641951a4bde7edd56020f8590  operator  alice
      b71d0c9e4f2a8b3c6d5e1f0a9b8c7d62                                        observer  dashboard

- The environment (``PARADEGUARD_TOKENS``): ``TOKEN:ROLE[:NAME]`` entries separated by
  commas, read from the right (a token may itself hold ``:``, a hashed one always does).

A ``TOKEN`` is the secret itself or ``sha256:<64 hex digits>``, the SHA-256 of its UTF-8
bytes (``paradeguard tokens hash`` prints it), so the file need not hold the secret. A
``NAME`` (1-64 of ``A-Z a-z 0-9 . _ @ -``, not a role word) says whose token it is: it is
what logs and the command log record. Without one an entry is named by where it was defined
(``tokens.txt:3``, ``env:1``); several tokens may share a name (a rotation). Outside
insecure-dev mode a placeholder or short token is refused (:func:`check_secret`; a hash
cannot be checked, ``paradeguard tokens`` checks a token before hashing it).

:mod:`service.settings` checks ``PARADEGUARD_TOKENS`` with these; :mod:`service.auth` builds
the token table from both sources. ``paradeguard tokens`` (this module's :func:`run`) makes
new tokens, hashes one, and checks a tokens file before it is reloaded.
"""

from __future__ import annotations

import argparse
import getpass
import hashlib
import re
import secrets
import sys
import warnings
from dataclasses import dataclass, field
from enum import StrEnum

from service.errors import ConfigError


class Role(StrEnum):
    OBSERVER = "observer"
    OPERATOR = "operator"

    def allows(self, needed: Role) -> bool:
        """Whether this role may do what ``needed`` may (operator includes observer)."""
        return self is Role.OPERATOR or needed is Role.OBSERVER


#: A hashed token is this prefix and the 64 hex digits of the token's SHA-256.
HASH_PREFIX = "sha256:"
_HEX_DIGEST = re.compile(r"[0-9a-fA-F]{64}")
_NAME = re.compile(r"[A-Za-z0-9._@-]{1,64}")
NAME_RULE = "1-64 characters of A-Z a-z 0-9 . _ @ -"


def token_digest(token: str) -> bytes:
    """The SHA-256 digest of ``token``'s UTF-8 bytes (what a token table compares)."""
    return hashlib.sha256(token.encode("utf-8")).digest()


def hash_token(token: str) -> str:
    """``token`` as a tokens file may store it: ``sha256:<hex digest>``."""
    return HASH_PREFIX + token_digest(token).hex()


def is_hashed(token: str) -> bool:
    """Whether a TOKEN field is a hash (``sha256:...``, prefix in any case)."""
    return token[: len(HASH_PREFIX)].lower() == HASH_PREFIX


def check_name(name: str) -> None:
    """Refuse a token name that logs could not show as one word.

    Raises
    ------
    ValueError
        ``name`` is not 1-64 of ``A-Z a-z 0-9 . _ @ -``, or is a role word (in
        ``TOKEN:ROLE:NAME`` a name ``operator`` would read as a role).
    """
    if _NAME.fullmatch(name) is None:
        raise ValueError(f"a token name must be {NAME_RULE}")
    if name.lower() in set(Role):
        raise ValueError(f"a token name may not be a role word ({name!r})")


@dataclass(frozen=True)
class TokenEntry:
    """One configured token.

    ``token`` is the secret or its hash (``sha256:<hex>``); it is left out of the repr so an
    entry can be logged or shown in a traceback. ``source`` is where it was defined
    (``tokens.txt:3``, ``env:1``); ``name`` whose it is, if the entry says.

    Raises
    ------
    ValueError
        A malformed hash or name.
    """

    token: str = field(repr=False)
    role: Role
    source: str
    name: str | None = None

    def __post_init__(self) -> None:
        if self.hashed and _HEX_DIGEST.fullmatch(self.token[len(HASH_PREFIX) :]) is None:
            # the field is not echoed: a mistyped hash may be a secret with a prefix
            raise ValueError(f"a hashed token must be {HASH_PREFIX} and 64 hex digits")
        if self.name is not None:
            check_name(self.name)

    @property
    def hashed(self) -> bool:
        return is_hashed(self.token)

    @property
    def digest(self) -> bytes:
        """The SHA-256 digest a presented token must have to match this entry."""
        if self.hashed:
            return bytes.fromhex(self.token[len(HASH_PREFIX) :])
        return token_digest(self.token)

    @property
    def label(self) -> str:
        """What logs call this entry's holder: its name, or where it was defined."""
        return self.source if self.name is None else self.name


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
        pass
    # A long word in the role's place is most likely a token on a shuffled line, and an error
    # message ends up in a log: it is not quoted.
    shown = repr(text.strip()) if len(text.strip()) < MIN_TOKEN_LENGTH else "(not shown)"
    raise ConfigError(f"{where}: unknown role {shown} (expected observer or operator)")


def _entry(token: str, role: Role, where: str, name: str | None) -> TokenEntry:
    try:
        return TokenEntry(token, role, where, name)
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def parse_tokens_file(text: str, source: str) -> list[TokenEntry]:
    """Parse a tokens file's text (see the module docstring); ``source`` names it in errors.

    Raises
    ------
    ConfigError
        A line that is not ``TOKEN ROLE [NAME]``, an unknown role, a malformed hash or name;
        the message names ``source:line`` and never holds a token.
    """
    entries: list[TokenEntry] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        where = f"{source}:{lineno}"
        parts = line.split()
        if len(parts) not in (2, 3):
            raise ConfigError(f"{where}: expected 'TOKEN ROLE [NAME]', got {len(parts)} fields")
        name = parts[2] if len(parts) == 3 else None
        entries.append(_entry(parts[0], _role(parts[1], where), where, name))
    return entries


def _is_role(text: str) -> bool:
    return text.strip().lower() in set(Role)


def parse_tokens_env(value: str) -> list[TokenEntry]:
    """Parse ``PARADEGUARD_TOKENS`` (``TOKEN:ROLE[:NAME],...``), each entry from the right.

    An entry whose last field is a role has no name (names may not be role words, so this
    is never ambiguous); otherwise the last field is the name and the one before the role.

    Raises
    ------
    ConfigError
        As :func:`parse_tokens_file`, naming ``env:N``.
    """
    entries: list[TokenEntry] = []
    for i, raw in enumerate(value.split(","), start=1):
        item = raw.strip()
        if not item:
            continue
        where = f"env:{i}"
        rest, sep, last = item.rpartition(":")
        if not sep or not rest.strip():
            raise ConfigError(f"{where}: expected 'TOKEN:ROLE[:NAME]'")
        if _is_role(last):
            token, role_text, name = rest, last, None
        else:
            token, sep, role_text = rest.rpartition(":")
            if not sep or not token.strip():
                _role(last, where)  # "tok:admin": say the role is unknown
                raise ConfigError(f"{where}: expected 'TOKEN:ROLE[:NAME]'")
            name = last.strip()
        entries.append(_entry(token.strip(), _role(role_text, where), where, name))
    return entries


# -- paradeguard tokens ---------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``tokens`` sub-command's actions: ``new``, ``hash``, ``check``."""
    actions = parser.add_subparsers(dest="action", required=True)
    new = actions.add_parser(
        "new",
        help="make a random token; print it once and the line for the tokens file",
        description="Make a random token. The token goes to stderr, once (hand it to its"
        " holder); the tokens file line goes to stdout, so `>> tokens.txt` appends it. The"
        " line holds the token's hash unless --plain is given.",
    )
    new.add_argument("--role", required=True, choices=[r.value for r in Role])
    new.add_argument("--name", required=True, help=f"whose token it is ({NAME_RULE})")
    new.add_argument(
        "--plain", action="store_true", help="write the token itself in the line, not its hash"
    )
    actions.add_parser(
        "hash",
        help="read a token on stdin, print its sha256:... form",
        description="Read one token from stdin (one line; asked for without echo at a"
        " terminal) and print sha256:<hex>, the form a tokens file may hold instead of the"
        " token. A placeholder or short token is refused.",
    )
    check = actions.add_parser(
        "check",
        help="check a tokens file as the service would (before a reload)",
        description="Read a tokens file with the service's rules and print how many tokens"
        " of each role it holds (exit status 2 and the line at fault otherwise).",
    )
    check.add_argument("file", help="the tokens file")
    check.add_argument(
        "--insecure-dev", action="store_true", help="accept placeholder and short tokens"
    )


def run(args: argparse.Namespace) -> int:
    """Run one ``paradeguard tokens`` action; 2 for bad input or a bad file."""
    action: str = args.action
    try:
        if action == "new":
            return _new(args.role, args.name, plain=args.plain)
        if action == "hash":
            # typed at a terminal the token is not echoed (nor left in the scrollback)
            line = getpass.getpass("token: ") if sys.stdin.isatty() else sys.stdin.readline()
            return _hash(line)
        return _check(args.file, insecure_dev=args.insecure_dev)
    except (ConfigError, ValueError) as exc:
        print(f"paradeguard tokens {action}: {exc}", file=sys.stderr)
        return 2


def _new(role: str, name: str, *, plain: bool) -> int:
    check_name(name)
    token = secrets.token_urlsafe(32)
    line = f"{token if plain else hash_token(token)} {Role(role).value} {name}"
    print(f"token for {name} ({role}), shown once: {token}", file=sys.stderr)
    print(line)
    return 0


def _hash(line: str) -> int:
    token = line.rstrip("\r\n").strip()
    if not token:
        raise ValueError("no token on stdin")
    if is_hashed(token):
        raise ValueError("this is already a hash")
    # once hashed the token can no longer be checked: this is the last chance
    check_secret("the token", token, insecure_dev=False)
    print(hash_token(token))
    return 0


def _check(path: str, *, insecure_dev: bool) -> int:
    from pathlib import Path

    from service.auth import TokenSources, TokenTable

    table = TokenTable.from_sources(TokenSources(file=Path(path), insecure_dev=insecure_dev))
    counts = ", ".join(f"{n} {role}" for role, n in table.counts().items())
    print(f"{path}: {len(table)} tokens ({counts or 'none'})")
    return 0
