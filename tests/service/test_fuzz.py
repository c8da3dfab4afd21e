"""Schemathesis against the app's OpenAPI document: no input makes the service answer 5xx."""

from __future__ import annotations

import warnings
from typing import Any

import schemathesis
from hypothesis import HealthCheck, given
from hypothesis import settings as hypothesis_settings
from schemathesis.checks import positive_data_acceptance

from service.app import create_app
from service.settings import Settings
from service.store import Store


def test_no_operation_answers_5xx_or_off_schema(
    settings: Settings, operator: dict[str, str]
) -> None:
    """Every operation, schema-derived input, operator or no token: conforming answers, no 5xx."""
    # guesses never lock the fuzzer out: it would see only 429s after the allowance
    settings = settings.model_copy(update={"auth_failures_allowed": 1_000_000})
    app = create_app(settings)
    # schemathesis' ASGI client does not run the lifespan: open the store as it would
    with Store(settings.db_path) as store:
        app.state.store = store
        schema = schemathesis.openapi.from_asgi("/openapi.json", app)
        results: list[Any] = list(schema.get_all_operations())
        operations = [result.ok() for result in results]  # raises on an invalid operation
        assert len(operations) >= 5
        for operation in operations:

            @hypothesis_settings(
                max_examples=20, deadline=None, suppress_health_check=list(HealthCheck)
            )
            @given(case=operation.as_strategy())
            def check(case: Any) -> None:
                # positive_data_acceptance is off: cross-field rules (robots <= vehicles,
                # within 50 km of the origin) cannot be said in JSON Schema, so a
                # schema-valid body may rightly be a 422
                for headers in (operator, {}):
                    case.call_and_validate(
                        headers=headers, excluded_checks=[positive_data_acceptance]
                    )

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # geojson-pydantic's odd-bbox note
                check()
