"""Connecting to the catalogue: the configured URL, or the embedded cluster."""

import contextlib
import re
import time

import psycopg
from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import ArgumentError, DBAPIError, OperationalError

from geolocate import datadir
from geolocate.config import Settings
from geolocate.embedded import EmbeddedCluster
from geolocate.errors import ConfigError, DatabaseUnreachable, DataDirError

CONNECT_TIMEOUT_S = 5
# A server that is still starting refuses connections (or says so) for a few seconds: a
# container's PostGIS after its health check, an embedded one just launched. Only these
# answers are retried; a wrong password or an unknown host fails at once.
CONNECT_RETRY_S = 5.0
_STARTING = ("connection refused", "starting up", "not yet accepting connections")


def cluster_for(settings: Settings) -> EmbeddedCluster:
    """The embedded cluster that ``settings`` point at (whether or not it is used)."""
    return EmbeddedCluster(
        settings.data_dir, pg_bindir=settings.pg_bindir, tcp_port=settings.embedded_tcp_port
    )


def parse_url(url: str) -> URL:
    """Parse a libpq or SQLAlchemy URL, using the psycopg 3 driver for plain ``postgresql://``."""
    try:
        parsed = make_url(url)
    except ArgumentError:
        raise ConfigError(
            "database URL is not a URL: expected postgresql://USER:PASSWORD@HOST:PORT/DBNAME"
        ) from None
    if parsed.get_backend_name() != "postgresql":
        raise ConfigError(
            f"database URL must be a PostgreSQL URL (postgresql://...), not {parsed.drivername}://"
        )
    return parsed.set(drivername="postgresql+psycopg")


def describe(url: URL) -> str:
    """Where a URL points, for messages: host:port or the socket folder; never the password."""
    host = url.host or url.query.get("host") or "local socket"
    port = url.port or url.query.get("port") or 5432
    return f"{host}:{port}" if not str(host).startswith("/") else f"socket {host} port {port}"


def resolve_url(settings: Settings, *, start: bool = True) -> URL:
    """The catalogue URL: the configured one, or the embedded cluster's (started if asked)."""
    if settings.database_url is not None:
        return parse_url(settings.database_url)
    cluster = cluster_for(settings)
    if start:
        cluster.start()
    return parse_url(cluster.url())


def make_engine(url: URL) -> Engine:
    engine = create_engine(
        url,
        pool_pre_ping=True,
        connect_args={"connect_timeout": CONNECT_TIMEOUT_S, "application_name": "geolocate"},
    )

    @event.listens_for(engine, "connect")
    def _utc(dbapi_connection, _record):  # type: ignore[no-untyped-def]
        with dbapi_connection.cursor() as cursor:
            cursor.execute("SET TIME ZONE 'UTC'")
        dbapi_connection.commit()

    return engine


def connect(settings: Settings, *, start: bool = True) -> Engine:
    """An engine on the catalogue, verified to answer. Does not check the schema revision."""
    engine = make_engine(resolve_url(settings, start=start))
    check_reachable(engine)
    return engine


def check_reachable(engine: Engine, retry_s: float | None = None) -> None:
    """Raise DatabaseUnreachable with a one-line reason unless the database answers; a
    server that refuses because it is starting is asked again for ``retry_s`` seconds
    (default :data:`CONNECT_RETRY_S`)."""
    retry_s = CONNECT_RETRY_S if retry_s is None else retry_s
    deadline = time.monotonic() + retry_s
    while True:
        try:
            with engine.connect() as conn:
                conn.execute(text("SELECT 1"))
            return
        except OperationalError as exc:
            reason = _reason(exc)
            starting = any(s in reason.lower() for s in _STARTING)
            if starting and time.monotonic() < deadline:
                time.sleep(0.25)
                continue
            waited = f", still after {retry_s:g} s" if starting else ""
            raise DatabaseUnreachable(
                f"cannot reach PostgreSQL at {describe(engine.url)} ({reason}{waited}): check "
                "GEOLOCATE_DATABASE_URL or --database-url, and that the server is running; "
                "unset it to use the embedded database"
            ) from None


def _reason(exc: OperationalError) -> str:
    message = str(exc.orig) if exc.orig is not None else str(exc)
    lines = [line.strip() for line in message.splitlines() if line.strip()]
    first = lines[0] if lines else "no answer"
    # libpq: 'connection failed: connection to server at "h" (1.2.3.4), port 1 failed: WHY'
    first = re.sub(r"^connection failed:\s*", "", first)
    first = re.sub(r'^connection to server at "[^"]*"( \([^)]*\))?, port \d+ failed:\s*', "", first)
    first = re.sub(r'^connection to server on socket "[^"]*" failed:\s*', "", first)
    return first.rstrip(".") or "no answer"


# SQLSTATEs of a server that went away: connection exceptions (class 08), and the
# server shutting down or crashing (57P01 admin_shutdown, 57P02 crash_shutdown,
# 57P03 cannot_connect_now).
_GONE = ("08", "57P01", "57P02", "57P03")


def lost_connection(exc: BaseException) -> str | None:
    """The one-line reason when ``exc`` says the database connection died; else None.

    ``exc``: a SQLAlchemy error or the psycopg error under it (also one that came back
    from a pool worker).
    """
    orig = exc.orig if isinstance(exc, DBAPIError) else exc
    if isinstance(exc, DBAPIError) and exc.connection_invalidated:
        pass
    elif isinstance(orig, psycopg.OperationalError):
        state = orig.sqlstate
        if state is not None and not state.startswith(_GONE):
            return None
    elif not (isinstance(orig, psycopg.InterfaceError) and "closed" in str(orig)):
        return None
    lines = [line.strip() for line in str(orig).splitlines() if line.strip()]
    return (lines[0] if lines else "no answer").rstrip(".")


def open_catalogue(settings: Settings) -> Engine:
    """An engine on a catalogue at this version's schema.

    The embedded database is migrated to head on the spot (it is ours); an external one
    must be upgraded deliberately with `geolocate db upgrade`.
    """
    from geolocate import schema

    engine = connect(settings)
    if settings.embedded:  # the cluster prepared the data folder as it started
        schema.upgrade_if_behind(engine)
    else:
        # A read-only data folder still serves queries; a stage that writes names the problem.
        with contextlib.suppress(DataDirError):
            datadir.prepare(settings.data_dir)
    schema.require_current(engine)
    return engine
