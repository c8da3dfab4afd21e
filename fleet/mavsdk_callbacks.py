"""Freeing MAVSDK's one-shot command callbacks once they have fired.

The native binding's plugins keep every ``*_async`` call's ctypes callback in
``plugin._callbacks`` so the C side never calls a collected trampoline, and never drop them:
each goto, hold or command adds one for the life of the process (the soak benchmark measured
~5 MB/min at five route updates a second). A one-shot command's callback fires exactly once;
:class:`FiredCallbacks` takes it out of its plugin's list a grace period after it fired (its
C frame has long returned by then). A callback that never fired (a command that timed out)
is left where it is: the C side may still call it.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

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
