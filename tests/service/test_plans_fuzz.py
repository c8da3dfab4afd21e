"""Schemathesis against the route and plan operations of an existing mission: no 5xx, and
every answer conforms to the OpenAPI schema (plans are served as stored text)."""

from __future__ import annotations

import asyncio
import warnings
from collections.abc import Callable
from typing import Any

import schemathesis
from hypothesis import HealthCheck, given
from hypothesis import settings as hypothesis_settings
from schemathesis.checks import positive_data_acceptance

from service.api.plans import mission_routers
from service.app import create_app
from service.missions import STATE_ATTR, MissionService
from service.schemas import MissionCreate, RouteUpdateIn
from service.settings import Settings
from service.store import Store


def test_route_and_plan_operations_never_5xx(
    settings: Settings,
    operator: dict[str, str],
    mission_body: Callable[..., dict[str, Any]],
    route_body: Callable[..., dict[str, Any]],
) -> None:
    """Schema-derived inputs to /route and /plans of a real mission (one plan stored) answer
    schema-conforming 2xx/4xx, never 5xx."""
    # guesses never lock the fuzzer out: it would see only 429s after the allowance
    settings = settings.model_copy(update={"auth_failures_allowed": 1_000_000})
    app = create_app(settings, routers=mission_routers())
    with Store(settings.db_path) as store:  # schemathesis' ASGI client skips the lifespan
        app.state.store = store
        service = MissionService(store, settings, metrics=app.state.metrics)
        setattr(app.state, STATE_ATTR, service)

        async def prepare() -> int:
            mission = await service.create(MissionCreate.model_validate(mission_body()))
            await service.update_route(mission.id, RouteUpdateIn.model_validate(route_body(1)))
            return mission.id

        mid = asyncio.run(prepare())
        schema = schemathesis.openapi.from_asgi("/openapi.json", app)
        operations = [result.ok() for result in schema.get_all_operations()]
        ours = [op for op in operations if op.path.endswith(("/route", "/plans", "/latest"))]
        assert len(ours) == 4
        for operation in ours:

            @hypothesis_settings(
                max_examples=25, deadline=None, suppress_health_check=list(HealthCheck)
            )
            @given(case=operation.as_strategy())
            def check(case: Any) -> None:
                case.path_parameters = {**(case.path_parameters or {}), "mission_id": mid}
                case.call_and_validate(headers=operator, excluded_checks=[positive_data_acceptance])

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # geojson-pydantic's odd-bbox note
                check()
        assert store.latest_plan(mid) is not None
