"""Step 3 of a bulk registration (`geolocate.ingest.bulk`): the staged rows into ``images``.

Rows the collection already has are dropped from the staging table first. The rest go in
with one ``INSERT … SELECT``; a load that is large beside the table drops images' secondary
indexes and foreign keys first and rebuilds them after (sorted builds beat per-row
inserts), unless readers hold the table past ``LOCK_TIMEOUT`` or this role may not alter
it: then the rows go into the live indexes as for any load.
"""

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import psycopg
from psycopg import errors, sql

from geolocate.ingest import bulk_sql
from geolocate.ingest.bulk_sql import Staging

BULK_MIN_ROWS = 100_000  # smaller loads always insert into the live indexes
BULK_SHARE = 0.5  # rebuild the indexes when the new rows are >= this share of the table
LOCK_TIMEOUT = "10s"  # waiting longer for readers to leave images: insert row by row

Cur = psycopg.Cursor[tuple[Any, ...]]
Timed = Callable[[str, float], None]  # (step, since): adds the seconds since to the step


@contextmanager
def savepoint(cur: Cur, name: str) -> Iterator[None]:
    cur.execute(f"SAVEPOINT {name}")
    try:
        yield
    except BaseException:
        cur.execute(f"ROLLBACK TO SAVEPOINT {name}")
        raise
    cur.execute(f"RELEASE SAVEPOINT {name}")


def insert_new(
    cur: Cur, staging: Staging, params: dict[str, object], staged: int, timed: Timed
) -> tuple[int, bool]:
    """Insert the staged rows the collection lacks: (rows inserted, indexes rebuilt)."""
    new = staged - drop_registered(cur, staging, params)
    if new == 0:
        return 0, False
    cur.execute(
        "SELECT greatest(reltuples, 0)::bigint FROM pg_class WHERE oid = 'images'::regclass"
    )
    table_rows = int(cur.fetchone()[0])  # type: ignore[index]
    if new >= BULK_MIN_ROWS and new >= BULK_SHARE * table_rows:
        inserted = _rebuilding_insert(cur, staging, params, timed)
        if inserted is not None:
            return inserted, True
    t = time.perf_counter()
    try:
        with savepoint(cur, "plain"):
            cur.execute(bulk_sql.insert_statement(staging, careful=False), params)
            inserted = cur.rowcount
    except errors.UniqueViolation:  # a path listed twice, or a concurrent writer
        cur.execute(bulk_sql.insert_statement(staging, careful=True), params)
        inserted = cur.rowcount
    if inserted >= BULK_MIN_ROWS:
        cur.execute("ANALYZE images")
    timed("insert", t)
    return inserted, False


def drop_registered(cur: Cur, staging: Staging, params: dict[str, object]) -> int:
    """Take the rows already in the collection out of the staging table; how many."""
    cur.execute(
        sql.SQL(
            "DELETE FROM manifest_rows r USING images i "
            "WHERE i.collection_id = %(c)s AND i.source_path = %(prefix)s || r.{}"
        ).format(staging.col("path")),
        params,
    )
    return cur.rowcount


def _rebuilding_insert(
    cur: Cur, staging: Staging, params: dict[str, object], timed: Timed
) -> int | None:
    """Insert with images' indexes dropped and rebuilt; None when that cannot be: readers
    hold images past LOCK_TIMEOUT, or this role may not alter the table (not its owner).
    """
    for attempt in (1, 2):
        try:
            with savepoint(cur, "rebuild"):
                cur.execute(f"SET LOCAL lock_timeout = '{LOCK_TIMEOUT}'")
                cur.execute("LOCK TABLE images IN ACCESS EXCLUSIVE MODE")
                cur.execute("SET LOCAL lock_timeout = 0")
                drop_registered(cur, staging, params)  # what a concurrent writer added meanwhile
                if attempt == 2:  # a path listed twice: keep its first line
                    p = staging.col("path")
                    cur.execute(
                        sql.SQL(
                            "DELETE FROM manifest_rows a USING manifest_rows b "
                            "WHERE a.{p} = b.{p} AND a.line > b.line"
                        ).format(p=p)
                    )
                t = time.perf_counter()
                rebuild = bulk_sql.images_rebuild(cur)
                for statement in rebuild.drops:
                    cur.execute(statement)
                cur.execute(bulk_sql.insert_statement(staging, careful=False), params)
                inserted = cur.rowcount
                timed("insert", t)
                t = time.perf_counter()
                for statement in rebuild.creates:
                    cur.execute(statement)
                cur.execute("ANALYZE images")
                timed("indexes", t)
                return inserted
        except errors.UniqueViolation:
            continue
        except (errors.LockNotAvailable, errors.DeadlockDetected, errors.InsufficientPrivilege):
            return None
    return None
