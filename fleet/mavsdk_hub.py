"""The fleet's one ``Mavsdk`` instance (:class:`MavsdkHub`): its executor and its register of
system ids.

MAVSDK keys systems by system id only, so every vehicle of a fleet shares one ``Mavsdk`` and
claims its id here before its URL reaches MAVSDK (:mod:`fleet.mavsdk_adapter`, one
:class:`~fleet.mavsdk_adapter.MavsdkVehicle` per vehicle on a hub). The hub also keeps the
plugins' callback trampolines alive past their ``destroy()`` (MAVSDK's callback thread may
still run one) and the one-shot command callbacks that fired
(:class:`fleet.mavsdk_callbacks.FiredCallbacks`).
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

import mavsdk

from fleet.errors import DuplicateSystemId
from fleet.mavsdk_callbacks import FiredCallbacks
from fleet.mavsdk_log import route_mavsdk_log

__all__ = ["MavsdkHub"]

T = TypeVar("T")


class MavsdkHub:
    """The fleet's single ``Mavsdk`` instance, its executor and its system-id register.

    Parameters
    ----------
    max_vehicles
        Fleet size the executor is sized for (``2 * max_vehicles + 4`` threads): every vehicle
        may have a probe or a blocking parameter call in flight at once.
    """

    def __init__(self, max_vehicles: int = 24) -> None:
        if max_vehicles < 1:
            raise ValueError(f"max_vehicles must be >= 1, got {max_vehicles}")
        self.max_vehicles = max_vehicles
        self._executor = ThreadPoolExecutor(
            max_workers=2 * max_vehicles + 4, thread_name_prefix="mavsdk"
        )
        config = mavsdk.Configuration.create_with_component_type(
            mavsdk.ComponentType.GROUND_STATION
        )
        route_mavsdk_log()
        self.mavsdk = mavsdk.Mavsdk(config)
        self._claims: dict[int, str] = {}
        self._lock = threading.Lock()
        #: guards what MAVSDK's callback thread writes and the loop reads (STATUSTEXTs)
        self.lock = threading.Lock()
        # ctypes trampolines of destroyed plugins, kept for the life of the process: MAVSDK's
        # callback thread may still run a queued callback after ``destroy()`` returned, and
        # the binding drops its last reference to the trampoline there (a segfault seen in
        # the test suite once a vehicle had three message subscriptions)
        self._retired: list[Any] = []
        #: the one-shot command callbacks that fired, released a few seconds later
        self.fired = FiredCallbacks()
        self._closed = False

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        """Run a blocking MAVSDK (or probe) call on the hub's executor."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._executor, fn, *args)

    def claim(self, sysid: int, vehicle_id: str) -> None:
        """Reserve ``sysid`` for ``vehicle_id``; :class:`DuplicateSystemId` if another has it."""
        with self._lock:
            owner = self._claims.get(sysid)
            if owner is not None and owner != vehicle_id:
                raise DuplicateSystemId(sysid, (owner, vehicle_id))
            self._claims[sysid] = vehicle_id

    def release(self, sysid: int, vehicle_id: str) -> None:
        with self._lock:
            if self._claims.get(sysid) == vehicle_id:
                del self._claims[sysid]

    def owner_of(self, sysid: int) -> str | None:
        with self._lock:
            return self._claims.get(sysid)

    def keep(self, native: Any) -> None:
        """Keep ``native`` (a plugin or system a blocking call may still use) from ever being
        destroyed: its ``__del__`` would destroy it under the call."""
        self._retired.append(native)

    def retire(self, plugin: Any) -> None:
        """Keep ``plugin``'s callback trampolines alive past its ``destroy()``."""
        for name in ("_subscriptions", "_callbacks"):
            held = getattr(plugin, name, None)
            if isinstance(held, dict):
                self._retired.extend(held.values())
            elif isinstance(held, list):
                self._retired.extend(held)

    def find_system(self, sysid: int) -> Any | None:
        """The MAVSDK system with this id, if discovered and connected (blocking)."""
        found = None
        for system in self.mavsdk.get_systems():
            if found is None and system.get_system_id() == sysid and system.is_connected():
                found = system
            else:
                system.destroy()
        return found

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Destroy the Mavsdk instance (idempotent) and stop the executor."""
        if self._closed:
            return
        self._closed = True
        self.mavsdk.destroy()
        self._executor.shutdown(wait=False, cancel_futures=True)

    async def __aenter__(self) -> MavsdkHub:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()
