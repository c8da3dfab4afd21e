"""Blocking MAVSDK calls on daemon threads, counted so that a vehicle's plugins outlive them.

MAVSDK's parameter and geofence calls block (a parameter read on a vehicle that never answers
stays blocked for its own retries). Each runs on a daemon thread of its own: a pool thread stuck
there would keep the interpreter from exiting (the pool's threads are joined at exit). A caller's
timeout (``asyncio.wait_for``) gives up the wait, not the thread, so the call can still be
running in the native library when its vehicle is closed; destroying the plugin under it frees
memory the call is using, and the process dies of a segmentation fault (seen in the suite: a
test's shutdown closed two vehicles while their fence uploads ran). :class:`NativeCalls` counts
the calls until their threads return, and :meth:`NativeCalls.settle` lets ``close`` wait for
them.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["NativeCalls"]

T = TypeVar("T")


class NativeCalls:
    """The blocking native calls of one vehicle still running on their threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._running = 0

    @property
    def running(self) -> int:
        """How many calls have not returned yet (past their callers' timeouts too)."""
        with self._lock:
            return self._running

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)`` on a daemon thread of its own; counted until the thread returns."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[T] = loop.create_future()

        def run() -> None:
            try:
                value = fn(*args)
            except BaseException as exc:  # handed to the awaiting task
                self._finish(loop, fut, exc)
            else:
                self._finish(loop, fut, value)

        with self._lock:
            self._running += 1
        try:
            threading.Thread(target=run, name="mavsdk-blocking", daemon=True).start()
        except BaseException:
            with self._lock:
                self._running -= 1
            raise
        return await fut

    def _finish(
        self, loop: asyncio.AbstractEventLoop, fut: asyncio.Future[Any], outcome: Any
    ) -> None:
        with self._lock:
            self._running -= 1
        # the loop may be closed by now: nobody waits for the outcome then
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(_settle_future, fut, outcome)

    async def settle(self, timeout_s: float, poll_s: float = 0.05) -> bool:
        """Wait until no call is running: True, or False after ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while self.running:
            if time.monotonic() >= end:
                return False
            await asyncio.sleep(poll_s)
        return True


def _settle_future(fut: asyncio.Future[Any], outcome: Any) -> None:
    if fut.done():
        return
    if isinstance(outcome, BaseException):
        fut.set_exception(outcome)
    else:
        fut.set_result(outcome)
