"""The HTTP service: :func:`create_app` builds one root's FastAPI app from its settings.

The lifespan opens what the root holds (:class:`~geolocate.serve.runtime.Runtime`) and
closes it on shutdown; handlers reach it through ``Depends``. One middleware gives every
response a request id (``X-Request-ID``), writes one line per request on stderr, refuses
requests while the root drains, checks the bearer token and turns an unexpected error
into a 500 that carries only the request id.
"""

import hmac
import logging
import re
import sys
import time
import uuid
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager, nullcontext

from fastapi import FastAPI, Request, Response
from fastapi.middleware.cors import CORSMiddleware

from geolocate import __version__
from geolocate.serve import problems
from geolocate.serve.errors import Draining
from geolocate.serve.page import mount_page
from geolocate.serve.routes import collections, health, localize
from geolocate.serve.runtime import Drain, open_runtime
from geolocate.serve.settings import ServeSettings

log = logging.getLogger("geolocate.serve")
OPEN_PATHS = ("/healthz",)
OGC_PATH = "/ogc"  # answered without a token and while draining
REQUEST_ID = re.compile(r"[A-Za-z0-9._-]{1,64}")
BODY_SLACK = 64 << 10  # the multipart envelope around the photo


def create_app(settings: ServeSettings, drain: Drain | None = None) -> FastAPI:
    """One root's app; ``drain``: the counter its server watches to shut down cleanly."""

    ogc = _ogc(settings) if settings.ogc else None

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        runtime = open_runtime(settings)
        app.state.runtime = runtime
        try:
            # Starlette runs no mounted app's lifespan: the OGC app's pool opens here.
            async with ogc.router.lifespan_context(ogc) if ogc else nullcontext():
                yield
        finally:
            runtime.close()

    app = FastAPI(
        title="geolocate",
        version=__version__,
        summary="Where was this photo taken? Matches it against geotagged photos.",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.drain = drain or Drain()
    problems.install(app)
    app.include_router(health.router)
    app.include_router(collections.router, prefix="/v1")
    app.include_router(localize.router, prefix="/v1")
    if ogc is not None:
        app.mount(OGC_PATH, ogc)  # behind the same middleware: the token guards it too
    mount_page(app, tiles=settings.tiles, leaflet=settings.leaflet_dir)
    if settings.cors:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors,
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "Content-Type"],
            expose_headers=["X-Request-ID", "Retry-After"],
        )
    app.middleware("http")(_every_request)
    _logging()
    return app


def _ogc(settings: ServeSettings) -> FastAPI:
    """tipg's OGC API - Features app over the gis layers, for mounting at OGC_PATH."""
    from geolocate.database import open_catalogue
    from geolocate.gis.ogc import ogc_app

    engine = open_catalogue(settings.catalogue)  # the embedded one is started here
    try:
        return ogc_app(engine.url, mounted_at=OGC_PATH)
    finally:
        engine.dispose()


async def _every_request(
    request: Request, call_next: Callable[[Request], Awaitable[Response]]
) -> Response:
    given = request.headers.get("x-request-id", "")
    request_id = given if REQUEST_ID.fullmatch(given) else uuid.uuid4().hex[:16]
    request.state.request_id = request_id
    settings: ServeSettings = request.app.state.settings
    drain: Drain = request.app.state.drain
    started = time.perf_counter()
    drain.enter()
    try:
        response = await _checked(request, call_next, settings, drain)
    except Exception as exc:  # logged once here with its traceback; the client gets the id
        log.error("%s unexpected error", request_id, exc_info=exc)
        detail = f"internal error: the server's log has request {request_id}"
        response = problems.problem(request, 500, detail)
    finally:
        drain.leave()
    response.headers["X-Request-ID"] = request_id
    ms = (time.perf_counter() - started) * 1000
    log.info("%s %s %s %d %.0f ms", request_id, request.method, request.url.path,
             response.status_code, ms)  # fmt: skip
    return response


async def _checked(
    request: Request,
    call_next: Callable[[Request], Awaitable[Response]],
    settings: ServeSettings,
    drain: Drain,
) -> Response:
    path = request.url.path
    if path in OPEN_PATHS or request.method == "OPTIONS":  # CORS preflight: no credentials
        return await call_next(request)
    if drain.draining:
        return problems.problem(request, 503, str(Draining()), {"Retry-After": "5"})
    if settings.api_token is not None and not _authorized(request, settings):
        return problems.problem(
            request,
            401,
            "this server needs `Authorization: Bearer TOKEN` (its --api-token)",
            {"WWW-Authenticate": "Bearer"},
        )
    length = request.headers.get("content-length", "")
    if length.isdigit() and int(length) > settings.max_bytes + BODY_SLACK:
        detail = f"the upload is {int(length):,} bytes, over the server's --max-bytes"
        return problems.problem(request, 413, detail)
    return await call_next(request)


def _authorized(request: Request, settings: ServeSettings) -> bool:
    assert settings.api_token is not None
    scheme, _, given = request.headers.get("authorization", "").partition(" ")
    expected = settings.api_token.get_secret_value().encode()
    # compare_digest: the time taken does not tell how much of a guess was right.
    return scheme.lower() == "bearer" and hmac.compare_digest(given.strip().encode(), expected)


def _logging() -> None:
    """One line per request and per error on stderr, with the request id."""
    if log.handlers:
        return
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s [%(process)d] %(message)s"))
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    log.propagate = False
