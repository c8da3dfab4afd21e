"""A coroutine run in the background for the length of a ``with`` block (the service's
loops: predicted re-plans, realized coverage, the relief view, token reloads), cancelled and
awaited at its end; and the periodic loop of the monitors."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine
from typing import Any


@contextlib.asynccontextmanager
async def background(coro: Coroutine[Any, Any, Any], name: str) -> AsyncIterator[asyncio.Task[Any]]:
    """Run ``coro`` as a task named ``name`` while the block runs; at its end the task is
    cancelled and awaited (its cancellation is not an error of the block)."""
    task = asyncio.get_running_loop().create_task(coro, name=name)
    try:
        yield task
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def every(
    period_s: float, step: Callable[[], Awaitable[object]], what: str, log: logging.Logger
) -> None:
    """Run ``step`` every ``period_s`` until cancelled; a step that fails is logged on ``log``
    (``"<what> failed"``) and the next one runs (a monitor must not die with one bad round)."""
    while True:
        await asyncio.sleep(period_s)
        try:
            await step()
        except Exception:
            log.exception("%s failed", what)
