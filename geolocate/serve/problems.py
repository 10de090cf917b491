"""Errors as ``application/problem+json`` (RFC 9457), in one place.

The library's exception tree (:mod:`geolocate.errors`) maps to a status once, here, and
the body's ``detail`` is the line the command line prints for the same error. Anything
else is a 500 whose body names only the request id: its traceback goes to stderr once,
never to the client.
"""

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from geolocate.errors import (
    ClusterError,
    CollectionNotFound,
    ConfigError,
    DatabaseUnreachable,
    GeolocateError,
    NotReady,
    RejectedItem,
)
from geolocate.serve.errors import (
    Busy,
    Draining,
    ImageNotFound,
    NotServed,
    QueryTimeout,
    TooLarge,
)

log = logging.getLogger("geolocate.serve")

MEDIA_TYPE = "application/problem+json"

# A photo the server refuses, by the rejection's reason (geolocate.features.image).
REJECTED = {
    "too-large": 413,
    "not-an-image": 415,
    "empty": 415,
    "unreadable": 415,
    "no-features": 422,
    "truncated": 422,
    "corrupt": 422,
}
TITLES = {
    400: "Bad request",
    401: "Unauthorized",
    404: "Not found",
    405: "Method not allowed",
    409: "Not ready",
    413: "Content too large",
    415: "Unsupported media type",
    422: "Unprocessable content",
    500: "Internal server error",
    503: "Service unavailable",
    504: "Gateway timeout",
}


class Problem(BaseModel):
    """RFC 9457 problem details; ``detail`` is the command line's one-line message."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str
    request_id: str | None = Field(default=None, description="Also the X-Request-ID header.")


def status_of(exc: GeolocateError) -> int:
    """The HTTP status of a library error."""
    if isinstance(exc, RejectedItem):
        return REJECTED.get(exc.reason, 422)
    if isinstance(exc, (CollectionNotFound, NotServed, ImageNotFound)):
        return 404
    if isinstance(exc, TooLarge):
        return 413
    if isinstance(exc, ConfigError):
        return 400
    if isinstance(exc, NotReady):
        return 409
    if isinstance(exc, QueryTimeout):
        return 504
    if isinstance(exc, (Busy, Draining, ClusterError, DatabaseUnreachable)):
        return 503
    return 500


def problem(
    request: Request, status: int, detail: str, headers: dict[str, str] | None = None
) -> JSONResponse:
    request_id = getattr(request.state, "request_id", None)
    body = Problem(title=TITLES.get(status, "Error"), status=status, detail=detail,
                   request_id=request_id)  # fmt: skip
    return JSONResponse(
        body.model_dump(), status_code=status, headers=headers, media_type=MEDIA_TYPE
    )


def message(exc: GeolocateError) -> str:
    """The CLI's line for it (a NotReady names the command to run)."""
    if isinstance(exc, NotReady) and exc.step:
        target = f" -c {exc.collection}" if exc.collection else ""
        return f"{exc.detail}: run `geolocate {exc.step}{target}` first"
    return str(exc)


async def _geolocate_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, GeolocateError)
    status = status_of(exc)
    headers = {}
    if isinstance(exc, Busy):
        headers["Retry-After"] = str(exc.retry_after_s)
    elif status == 503:
        headers["Retry-After"] = "5"
    line = message(exc)
    log.warning("%s %s: %s", getattr(request.state, "request_id", "-"), status, line)
    return problem(request, status, line, headers)


async def _invalid_request(request: Request, exc: Exception) -> JSONResponse:
    """A missing or mistyped parameter: 400 naming it, as the CLI names a bad option."""
    assert isinstance(exc, RequestValidationError)
    first: dict[str, Any] = exc.errors()[0] if exc.errors() else {}
    where = ".".join(str(p) for p in first.get("loc", ()) if p not in ("body", "query", "path"))
    line = f"{where or 'request'}: {first.get('msg', 'invalid')}".replace("Value error, ", "")
    return problem(request, 400, line)


async def _http_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    detail = exc.detail if isinstance(exc.detail, str) else TITLES.get(exc.status_code, "Error")
    if exc.status_code == 404 and detail == "Not Found":
        detail = f"no such resource: {request.url.path} (see /docs)"
    return problem(request, exc.status_code, detail, dict(exc.headers or {}))


def install(app: FastAPI) -> None:
    app.add_exception_handler(GeolocateError, _geolocate_error)
    app.add_exception_handler(RequestValidationError, _invalid_request)
    app.add_exception_handler(StarletteHTTPException, _http_error)


def responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """The OpenAPI ``responses`` of an endpoint's problems."""
    return {
        s: {"model": Problem, "description": TITLES[s], "content": {MEDIA_TYPE: {}}}
        for s in statuses
    }
