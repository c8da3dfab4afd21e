"""Helpers of the mission tests: an app with the mission part mounted, a fake fleet directory."""

from __future__ import annotations

from collections.abc import AsyncIterator, Iterable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from typing import Any

import httpx
from fastapi import FastAPI

from service.api.plans import mission_routers
from service.app import create_app
from service.missions import (
    MissionService,
    VehicleDirectory,
    mission_extension,
    mission_service_of,
)
from service.settings import Settings


@dataclass
class FakeDirectory:
    """A :class:`VehicleDirectory` whose answers a test sets."""

    fleet: set[str]
    up: set[str] = field(default_factory=set)
    positions: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    cruise: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: take-off seconds of the vehicles on the ground
    grounded: dict[str, float] = field(default_factory=dict)

    def available(self) -> set[str]:
        return set(self.up)

    def position_lonlat_amsl(self, vehicle_id: str) -> tuple[float, float, float] | None:
        return self.positions.get(vehicle_id)

    def known(self) -> set[str]:
        return set(self.fleet)

    def speeds(self, vehicle_id: str) -> tuple[float, float] | None:
        return self.cruise.get(vehicle_id)

    def takeoff_s(self, vehicle_id: str, altitude_m: float) -> float:
        return self.grounded.get(vehicle_id, 0.0)


@dataclass
class MissionApp:
    app: FastAPI
    client: httpx.AsyncClient

    @property
    def service(self) -> MissionService:
        return mission_service_of(self.app)


@asynccontextmanager
async def mission_app(
    settings: Settings, *, directory: VehicleDirectory | None = None
) -> AsyncIterator[MissionApp]:
    """A started app with the mission routers and service (``directory`` as its fleet)."""
    app = create_app(
        settings,
        routers=mission_routers(),
        extensions=[mission_extension(None if directory is None else (lambda _app: directory))],
    )
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
            yield MissionApp(app, client)


def fields(response: httpx.Response) -> dict[str, str]:
    """``{field: reason}`` of an error answer."""
    body: dict[str, Any] = response.json()
    return {d["field"]: d["reason"] for d in body["detail"]}


def vehicles(n: int) -> list[str]:
    return [f"d{i + 1}" for i in range(n)]


def ids(items: Iterable[dict[str, Any]]) -> list[Any]:
    return [i["id"] for i in items]
