"""Failed authentication, counted per client address: past the allowance an address gets 429.

A field network is shared with other teams; a client guessing tokens gets
``allowed`` tries per ``window_s`` (a sliding window), then every request from its address is
answered 429 with ``Retry-After`` until its oldest failure leaves the window. The address is
refused whatever it presents meanwhile: a right guess during the block must not be told
apart from a wrong one. Successful requests are never counted. Each address keeps at most
``allowed`` timestamps and addresses without a failure in the window are forgotten, so the
table stays small under a flood of addresses.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable

logger = logging.getLogger(__name__)


class AuthFailureLimiter:
    """Sliding-window count of failed authentications per client address.

    Parameters
    ----------
    allowed
        Failures an address may make within ``window_s``; the next request is refused.
    window_s
        Length of the window, seconds.
    clock
        Monotonic seconds (tests pass their own).
    """

    def __init__(
        self,
        allowed: int,
        window_s: float,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if allowed < 1:
            raise ValueError(f"allowed must be >= 1, got {allowed}")
        if window_s <= 0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        self.allowed = allowed
        self.window_s = window_s
        self._clock = clock
        self._failures: dict[str, deque[float]] = {}
        self._lock = threading.Lock()  # sync routes authenticate on worker threads
        self._last_sweep = clock()

    def retry_after(self, address: str) -> float | None:
        """Seconds until ``address`` may try again, or None when it may try now."""
        now = self._clock()
        with self._lock:
            self._sweep(now)
            times = self._failures.get(address)
            if times is None:
                return None
            self._expire(times, now)
            if len(times) < self.allowed:
                return None
            return max(times[0] + self.window_s - now, 0.001)

    def failed(self, address: str) -> None:
        """Count one failed authentication from ``address`` (logged, never with the token)."""
        now = self._clock()
        with self._lock:
            times = self._failures.setdefault(address, deque(maxlen=self.allowed))
            self._expire(times, now)
            times.append(now)
            count = len(times)
        if count >= self.allowed:
            logger.warning(
                "failed authentication from %s: %d in %.0f s, refusing it with 429",
                address,
                count,
                self.window_s,
            )
        else:
            logger.info("failed authentication from %s (%d in the window)", address, count)

    def __len__(self) -> int:
        """Addresses with a failure in the window."""
        with self._lock:
            self._sweep(self._clock(), force=True)
            return len(self._failures)

    def _expire(self, times: deque[float], now: float) -> None:
        while times and times[0] <= now - self.window_s:
            times.popleft()

    def _sweep(self, now: float, *, force: bool = False) -> None:
        if not force and now - self._last_sweep < self.window_s:
            return
        self._last_sweep = now
        cutoff = now - self.window_s
        stale = [a for a, times in self._failures.items() if not times or times[-1] <= cutoff]
        for address in stale:
            del self._failures[address]
