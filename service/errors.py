"""One error root for the service; bad input is also a ``ValueError`` that names its field.

The app's exception handlers turn :class:`FieldError` (and any other ``ValueError``) into an
HTTP 422 body naming the field, :class:`NotFoundError` into 404 and :class:`ConflictError`
into 409, so route code can simply raise.
"""

from __future__ import annotations


class ServiceError(Exception):
    """Root of every error raised by :mod:`service`."""


class FieldError(ServiceError, ValueError):
    """Bad input: ``field`` names what is wrong (dotted path), ``reason`` says why.

    Raised inside a pydantic validator, ``field`` is relative: the exception handler appends
    it to the validator's own location, so a model validator can point at a nested member.
    Raised anywhere else (route code, the planner's input checks), ``field`` is the full
    path as the API names it, starting with its location: ``body.geometry.coordinates.3``,
    ``path.mission_id``, ``query.after_seq``.
    """

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}" if field else reason)
        self.field = field
        self.reason = reason


class NotFoundError(ServiceError):
    """A resource (mission, plan, vehicle) does not exist; ``field`` names the lookup key."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


class ConflictError(ServiceError):
    """The request contradicts stored state (for example a stale route ``seq``)."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


class ConfigError(ServiceError):
    """The service is misconfigured (no tokens, placeholder secrets, unreadable files)."""


class AuthenticationError(ServiceError):
    """No usable bearer token (HTTP 401)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.field = "header.Authorization"
        self.reason = reason


class PermissionDeniedError(ServiceError):
    """A valid token whose role may not do this (HTTP 403)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.field = "header.Authorization"
        self.reason = reason


class UnavailableError(ServiceError):
    """The service cannot do this now, through no fault of the request (HTTP 503): the
    database cannot be written (read-only, disk full, I/O error). Nothing of the request was
    applied; the client may retry after ``retry_after_s``."""

    def __init__(self, field: str, reason: str, *, retry_after_s: int = 5) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason
        self.retry_after_s = retry_after_s
