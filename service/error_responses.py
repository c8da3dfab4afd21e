"""The JSON error answer, built once for the exception handlers and the request guard."""

from __future__ import annotations

from fastapi.responses import JSONResponse

from service.schemas import ErrorBody


def error_response(
    status_code: int, body: ErrorBody, headers: dict[str, str] | None = None
) -> JSONResponse:
    """``body`` as a JSON response with ``status_code`` (and ``headers``)."""
    return JSONResponse(body.model_dump(mode="json"), status_code=status_code, headers=headers)
