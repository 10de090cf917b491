"""OGC API - Features (and vector tiles) over the ``gis`` views, served by tipg.

:func:`ogc_app` builds a self-contained FastAPI app: its own connection pool, tipg's
catalogue of the ``gis`` layers, tipg's routers. It runs alone (``geolocate ogc``) or
mounted in another app; Starlette does not run a mounted app's lifespan, so the parent
enters it from its own::

    ogc = ogc_app(url, mounted_at="/ogc")
    parent = FastAPI(lifespan=lambda app: ogc.router.lifespan_context(ogc))
    parent.mount("/ogc", ogc)

(tipg writes its links from the parent's base URL, so it must be told the path.)

tipg's own settings would read ``DATABASE_URL`` as a pydantic ``PostgresDsn``, which refuses
the embedded catalogue's Unix-socket URL (``postgresql://user@/db?host=/path``: "empty
host"), so the pool is made here from the catalogue URL's parts (:func:`connect_kwargs`)
and placed where tipg's endpoints look for it (``app.state.pool``).

Where the catalogue user may, the pool's connections run as the role ``geolocate_reader``
(db/950_gis.sql): the server can then read the layers and nothing else.
"""

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import asyncpg
from fastapi import FastAPI
from sqlalchemy.engine import URL
from tipg.collections import register_collection_catalog
from tipg.database import connection_factory
from tipg.errors import DEFAULT_STATUS_CODES, add_exception_handlers
from tipg.factory import Endpoints
from tipg.middleware import CatalogUpdateMiddleware
from tipg.settings import DatabaseSettings

from geolocate import __version__
from geolocate.database import CONNECT_TIMEOUT_S
from geolocate.sqlobjects import READER_ROLE

SCHEMA = "gis"
LAYERS = (
    "gis.images",
    "gis.cells",
    "gis.cell_membership",
    "gis.query_results",
    "gis.plan_points",
    "gis.coverage",
)
TITLE = "geolocate: the catalogue as OGC API - Features"
# The layers are fixed; a refresh only updates their extents, and each one scans every view.
CATALOG_TTL_S = 300
POOL_MAX = 4

# Whether this session can become the reader: the role exists and the user is a member.
_CAN_READ_AS = """
SELECT EXISTS (SELECT FROM pg_roles WHERE rolname = $1) AND pg_has_role(current_user, $1, 'MEMBER')
"""


def connect_kwargs(url: URL) -> dict[str, Any]:
    """asyncpg's arguments for the server psycopg (libpq) reaches with ``url``.

    A ``host=`` query (the embedded socket folder) wins over the URL's host, as in libpq;
    asyncpg's own URL parser would keep ``localhost`` and go over TCP instead.
    """
    query = {k: v if isinstance(v, str) else v[-1] for k, v in url.query.items()}
    kwargs: dict[str, Any] = {
        "host": query.get("host") or url.host,
        "port": int(query["port"]) if "port" in query else url.port,
        "user": query.get("user") or url.username,
        "password": query.get("password") or url.password,
        "database": query.get("dbname") or url.database,
    }
    if "sslmode" in query:
        kwargs["ssl"] = query["sslmode"]
    return {k: v for k, v in kwargs.items() if v is not None}


def database_settings() -> DatabaseSettings:
    """The ``gis`` views and nothing else (no functions, no other schema)."""
    return DatabaseSettings(
        schemas=[SCHEMA], tables=list(LAYERS), functions=[], only_spatial_tables=True
    )


async def _server_settings(connect: dict[str, Any]) -> dict[str, str]:
    settings = {"application_name": "geolocate-ogc"}
    conn = await asyncpg.connect(**connect, timeout=CONNECT_TIMEOUT_S)
    try:
        if await conn.fetchval(_CAN_READ_AS, READER_ROLE):
            settings["role"] = READER_ROLE
    finally:
        await conn.close()
    return settings


def ogc_app(database_url: URL, *, mounted_at: str = "") -> FastAPI:
    """An OGC API - Features app over the ``gis`` layers of the catalogue at ``database_url``.

    ``mounted_at``: the path another app mounts it at (``/ogc``); empty when it runs alone.
    """
    connect = connect_kwargs(database_url)
    db_settings = database_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        app.state.pool = await asyncpg.create_pool(
            **connect,
            min_size=1,
            max_size=POOL_MAX,
            timeout=CONNECT_TIMEOUT_S,
            server_settings=await _server_settings(connect),
            init=connection_factory([SCHEMA], db_settings.tipg_schema),
        )
        try:
            await register_collection_catalog(app, db_settings=db_settings)
            yield
        finally:
            await app.state.pool.close()

    app = FastAPI(
        title=TITLE,
        version=__version__,
        openapi_url="/api",
        docs_url="/api.html",
        lifespan=lifespan,
    )
    # The tiles viewer page loads MapLibre from a CDN: left out (the API serves the tiles).
    endpoints = Endpoints(title=TITLE, with_tiles_viewer=False, router_prefix=mounted_at)
    app.include_router(endpoints.router)
    app.add_middleware(
        CatalogUpdateMiddleware,  # type: ignore[arg-type]
        func=register_collection_catalog,  # type: ignore[arg-type]
        ttl=CATALOG_TTL_S,
        db_settings=db_settings,
    )
    add_exception_handlers(app, DEFAULT_STATUS_CODES)
    return app
