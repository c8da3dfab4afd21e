"""The bearer tokens re-read while the service runs: on SIGHUP and when the tokens file changes.

A tokens file is edited while a parade is in the air (a new operator, a token that leaked);
restarting the service would drop every vehicle link, stream and dispatch in flight. The app
extension :func:`token_reload_extension` instead

- watches the file: its :data:`~service.auth.FileStamp` (inode, size, mtime) is compared
  every :data:`POLL_INTERVAL_S` seconds; a change is reloaded once the stamp has held for
  :data:`SETTLE_S` (an editor's write in progress is read on the next tick, not half-read);
- reloads on SIGHUP (``kill -HUP <pid>``), where the platform and thread allow a handler
  (uvicorn handles only SIGINT and SIGTERM), for a change ``stat`` cannot see.

A reload goes through :meth:`service.auth.TokenTable.reload`: the start-up rules, and the
same table object the requests and streams hold gets the new entries at once, or keeps its
old ones if the new file is wrong. Either way one log line says so: the tokens per role, or
the error naming ``file:line``; never a token.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import threading
from collections.abc import AsyncIterator, Callable, Iterator

from fastapi import FastAPI

from service.auth import FileStamp, TokenTable, file_stamp
from service.background import background
from service.errors import ConfigError
from service.tokens import Role

logger = logging.getLogger(__name__)

#: Seconds between two looks at the tokens file.
POLL_INTERVAL_S = 1.0
#: Seconds a changed stamp must hold before the file is read.
SETTLE_S = 0.1


def describe_counts(counts: dict[Role, int]) -> str:
    """``"2 operator, 1 observer"``: a table's tokens for a log line."""
    return ", ".join(f"{n} {role}" for role, n in counts.items()) or "no tokens"


class TokenReloader:
    """Reloads one table on request and when its file changes; :meth:`run` is the watcher.

    Parameters
    ----------
    table
        A table read from its sources (:meth:`TokenTable.from_sources`).
    poll_interval_s, settle_s
        See :data:`POLL_INTERVAL_S`, :data:`SETTLE_S`.
    """

    def __init__(
        self,
        table: TokenTable,
        *,
        poll_interval_s: float = POLL_INTERVAL_S,
        settle_s: float = SETTLE_S,
    ) -> None:
        if table.sources is None:
            raise ValueError("the token table has no sources to reload")
        self.table = table
        self.poll_interval_s = poll_interval_s
        self.settle_s = settle_s
        self._file = table.sources.file
        self._seen: FileStamp | None = table.stamp
        self._wake = asyncio.Event()
        self.reloads = 0
        self.failures = 0

    def request(self) -> None:
        """Reload as soon as the watcher runs (the SIGHUP handler; loop thread only)."""
        self._wake.set()

    def reload_now(self, reason: str) -> bool:
        """Reload the table; log the outcome. False if the old tokens were kept."""
        # Taken before the read: a write that lands during it changes the stamp again.
        stamp = None if self._file is None else file_stamp(self._file)
        self._seen = stamp
        try:
            counts = self.table.reload()
        except ConfigError as exc:
            self.failures += 1
            logger.error(
                "tokens not reloaded (%s), the %d in use stay: %s",
                reason,
                len(self.table),
                exc,
                extra={"tokens_file": str(self._file)},
            )
            return False
        self.reloads += 1
        anonymous = " (anonymous operator, insecure-dev)" if self.table.allow_anonymous else ""
        logger.info(
            "tokens reloaded (%s): %s%s",
            reason,
            describe_counts(counts),
            anonymous,
            extra={"tokens_file": str(self._file)},
        )
        return True

    async def run(self) -> None:
        """Watch until cancelled: a request or a changed file stamp reloads."""
        while True:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.poll_interval_s):
                    await self._wake.wait()
            try:
                if self._wake.is_set():
                    self._wake.clear()
                    self.reload_now("SIGHUP")
                elif await self._file_changed():
                    self.reload_now("file changed")
            except Exception:  # the watcher outlives any surprise; its errors hold no token
                logger.exception("token reload failed")

    async def _file_changed(self) -> bool:
        # stat and a small read, in the loop: cheaper than a thread hop, once a second
        if self._file is None:
            return False
        stamp = file_stamp(self._file)
        if stamp == self._seen:
            return False
        await asyncio.sleep(self.settle_s)
        return file_stamp(self._file) == stamp


@contextlib.contextmanager
def _on_sighup(callback: Callable[[], None]) -> Iterator[bool]:
    """``callback`` on SIGHUP while inside; yields whether the handler could be installed."""
    sig = getattr(signal, "SIGHUP", None)
    if sig is None or threading.current_thread() is not threading.main_thread():
        yield False  # Windows, or an app served from a thread (tests, embedding)
        return
    loop = asyncio.get_running_loop()
    previous = signal.getsignal(sig)
    try:
        loop.add_signal_handler(sig, callback)
    except (NotImplementedError, RuntimeError, ValueError):
        yield False  # a loop without signal support (Proactor)
        return
    try:
        yield True
    finally:
        loop.remove_signal_handler(sig)
        if previous is not None:  # remove_signal_handler leaves SIG_DFL, which terminates
            signal.signal(sig, previous)


@contextlib.asynccontextmanager
async def token_reload_extension(app: FastAPI) -> AsyncIterator[None]:
    """App extension: reload ``app.state.tokens`` on SIGHUP and when the tokens file changes.

    Puts the :class:`TokenReloader` on ``app.state.token_reloader``.
    """
    table = getattr(app.state, "tokens", None)
    if not isinstance(table, TokenTable) or table.sources is None:
        logger.debug("no token table read from sources: nothing to reload")
        yield
        return
    reloader = TokenReloader(table)
    app.state.token_reloader = reloader
    with _on_sighup(reloader.request) as hup:
        logger.debug("token reload: watching %s, SIGHUP %s", table.sources.file, hup)
        try:
            async with background(reloader.run(), "token-reload"):
                yield
        finally:
            app.state.token_reloader = None
