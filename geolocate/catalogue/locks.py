"""Advisory locks that keep concurrent jobs apart: one key space, one style.

Every lock is a PostgreSQL *session* advisory lock on ``(kind, key)`` — released when the
holder unlocks or its connection dies (a killed job frees its locks at once). Session
locks rather than transaction ones, because some holders (a cell build) must not keep a
transaction open for their whole run: an open snapshot stops VACUUM from marking staged
rows visible and turns index-only scans into heap fetches.
"""

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import datetime
from enum import IntEnum

from sqlalchemy import Engine

from geolocate.catalogue.sql import DB, one, rows, scalar
from geolocate.errors import GeolocateError


class Lock(IntEnum):
    """What a lock protects; its key is a collection id or a cell id."""

    SHARDS = 0x67656F  # 'geo': a collection's feature shards (writers share; sweeps are alone)
    CELLS = 0x63656C6C  # 'cell': a collection's cell set builds and updates
    INDEX = 0x696478  # 'idx': one cell's index build (key: the cell id)
    PARTITIONS = 0x70617274  # 'part': one IKdt/DKdt partition set's build (key: the set id)
    # 'sch': the catalogue's schema (key 0). Migrations and the re-apply of db/*.sql hold it
    # alone; reading the schema's state shares it (the drift check reads view definitions
    # that a re-apply drops and recreates).
    SCHEMA = 0x736368
    # 'use': a collection being queried or evaluated (key: the collection id). Every
    # Localizer and evaluation shares it; `collections delete` takes it alone.
    USE = 0x757365
    # 'wrt': the catalogue being written (key 0). Every job that writes it shares it for its
    # run (ingest, features, cells, indexes, evaluate, calibrate, delete, gc); `db
    # downgrade` takes it alone without waiting, so it never drops a column under one.
    WRITE = 0x777274


def try_lock(conn: DB, kind: Lock, key: int, *, shared: bool = False) -> bool:
    fn = "pg_try_advisory_lock_shared" if shared else "pg_try_advisory_lock"
    return bool(scalar(conn, f"SELECT {fn}(%(k)s, %(c)s)", {"k": int(kind), "c": key}))


def lock(conn: DB, kind: Lock, key: int, *, shared: bool = False) -> None:
    """Wait for the lock."""
    fn = "pg_advisory_lock_shared" if shared else "pg_advisory_lock"
    scalar(conn, f"SELECT {fn}(%(k)s, %(c)s)", {"k": int(kind), "c": key})


def unlock(conn: DB, kind: Lock, key: int, *, shared: bool = False) -> None:
    fn = "pg_advisory_unlock_shared" if shared else "pg_advisory_unlock"
    scalar(conn, f"SELECT {fn}(%(k)s, %(c)s)", {"k": int(kind), "c": key})


def holder(conn: DB, kind: Lock, key: int) -> tuple[int, datetime] | None:
    """(PostgreSQL pid, connected since) of a session holding the lock, if any."""
    row = one(
        conn,
        "SELECT a.pid, a.backend_start FROM pg_locks l JOIN pg_stat_activity a ON a.pid = l.pid "
        "WHERE l.locktype = 'advisory' AND l.classid = %(k)s::oid AND l.objid = %(c)s::oid "
        "AND l.granted LIMIT 1",
        {"k": int(kind), "c": key},
    )
    return None if row is None else (int(row.pid), row.backend_start)


def holders(conn: DB, kind: Lock, key: int) -> list[int]:
    """PostgreSQL pids of every session holding the lock."""
    found = rows(
        conn,
        "SELECT DISTINCT pid FROM pg_locks WHERE locktype = 'advisory' "
        "AND classid = %(k)s::oid AND objid = %(c)s::oid AND granted ORDER BY pid",
        {"k": int(kind), "c": key},
    )
    return [int(r.pid) for r in found]


def describe_holder(conn: DB, kind: Lock, key: int) -> str:
    """' (PostgreSQL pid N, connected ...)' for messages, or '' when nobody holds it."""
    found = holder(conn, kind, key)
    return f" (PostgreSQL pid {found[0]}, connected {found[1]:%Y-%m-%d %H:%M:%S})" if found else ""


@contextmanager
def exclusive(
    conn: DB, kind: Lock, key: int, busy: Callable[[str], GeolocateError]
) -> Iterator[None]:
    """Hold the lock for the block, or raise ``busy(holder description)`` at once."""
    if not try_lock(conn, kind, key):
        raise busy(describe_holder(conn, kind, key))
    try:
        yield
    finally:
        unlock(conn, kind, key)


@contextmanager
def held(engine: Engine, kind: Lock, key: int, *, shared: bool = False) -> Iterator[None]:
    """Wait for the lock and hold it for the block, on a connection of its own in autocommit:
    the lock outlives the transactions the block runs on other connections."""
    with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
        lock(conn, kind, key, shared=shared)
        try:
            yield
        finally:
            unlock(conn, kind, key, shared=shared)
