"""Freeing MAVSDK's one-shot command callbacks once they have fired.

The native binding's plugins keep every ``*_async`` call's ctypes callback in
``plugin._callbacks`` so the C side never calls a collected trampoline, and never drop them:
each goto, hold or command adds one for the life of the process (the soak benchmark measured
~5 MB/min at five route updates a second). A one-shot command's callback fires exactly once;
:class:`FiredCallbacks` takes it out of its plugin's list a grace period after it fired (its
C frame has long returned by then). A callback that never fired (a command that timed out)
is left where it is: the C side may still call it.

:func:`threadsafe_setter` and :func:`result_callback` bridge such a callback, run on MAVSDK's
own thread, to an asyncio future of the command's attempt.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")

#: Seconds between a callback firing and its release.
GRACE_S = 5.0


def newest_callback(plugin: Any) -> Any | None:
    """The callback the plugin's last ``*_async`` call kept (None if it keeps none)."""
    held = getattr(plugin, "_callbacks", None)
    return held[-1] if isinstance(held, list) and held else None


class FiredCallbacks:
    """Callbacks that fired, released from their plugins after :data:`GRACE_S`."""

    def __init__(self, grace_s: float = GRACE_S, clock: Callable[[], float] = time.monotonic):
        self.grace_s = grace_s
        self._clock = clock
        self._fired: deque[tuple[float, Any, Any]] = deque()
        self._lock = threading.Lock()
        self.released = 0

    def fired(self, plugin: Any, callback: Any | None) -> None:
        """``callback`` (kept by ``plugin``) has been called: release it later."""
        if callback is not None:
            with self._lock:
                self._fired.append((self._clock(), plugin, callback))

    def prune(self) -> int:
        """Release the callbacks that fired at least ``grace_s`` ago; how many."""
        now = self._clock()
        count = 0
        with self._lock:
            while self._fired and now - self._fired[0][0] >= self.grace_s:
                _, plugin, callback = self._fired.popleft()
                held = getattr(plugin, "_callbacks", None)
                if not isinstance(held, list):
                    continue
                for i in range(len(held) - 1, -1, -1):  # by identity, newest first
                    if held[i] is callback:
                        del held[i]
                        count += 1
                        break
            self.released += count
        return count


def _resolve(fut: asyncio.Future[T], value: T) -> None:
    if not fut.done():
        fut.set_result(value)


def threadsafe_setter(
    loop: asyncio.AbstractEventLoop, fut: asyncio.Future[T]
) -> Callable[[T], None]:
    """A setter MAVSDK's callback thread may call to resolve ``fut`` on ``loop`` (once; a
    value for a future already done, or a loop already closed, is dropped)."""

    def setter(value: T) -> None:
        # Called on MAVSDK's callback thread, possibly after we gave up and the loop closed.
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(_resolve, fut, value)

    return setter


def result_callback(setter: Callable[[Any], None]) -> Callable[[Any, Any], None]:
    """A MAVSDK ``(result, user_data)`` callback bound to one attempt's future."""

    def callback(result: Any, _user_data: Any) -> None:
        setter(result)

    return callback
