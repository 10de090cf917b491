"""Where the splitter reads image positions, and the SQL that counts and lists cell members.

A full build copies the collection's positions once into an unlogged scratch table in the
``cell_staging`` schema — ``(id, nf, p point)`` with a GiST index on ``p`` that *includes*
``id`` and ``nf`` — so every membership query is an index-only scan that never touches
the wide ``images`` rows. An update works on a handful of cells and reads ``images``
through its own GiST index instead. Both give identical answers: ``p`` holds exactly the
doubles of ``ST_X(geom)``, ``ST_Y(geom)``, and both apply the test of
:mod:`geolocate.cells.geometry` in the same float arithmetic.

Each query takes its candidate circles as arrays (``unnest``) and answers them with one
LATERAL index scan per circle, so Python never sees a position — only counts. Work on a
batch of circles is split across a few connections that run in parallel.
"""

import secrets
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import psycopg
from sqlalchemy import Engine

from geolocate.catalogue.collections import USABLE
from geolocate.catalogue.sql import DB, driver
from geolocate.cells.geometry import covered_radius

STAGING_SCHEMA = "cell_staging"


@dataclass(frozen=True)
class Circle:
    """A candidate circle handed to SQL; ``id`` is the cells.id reserved for it."""

    x: float
    y: float
    radius: float
    id: int = 0


class PointSource:
    """SQL that lists the images inside a circle ``c`` (columns c.x, c.y, c.q = reach)."""

    def members_sql(self) -> str:
        raise NotImplementedError


class StagedPoints(PointSource):
    def __init__(self, table: str) -> None:
        self.table = table

    def members_sql(self) -> str:
        return (
            f"SELECT s.id, s.nf FROM {self.table} s "
            "WHERE s.p <@ box(point(c.x - c.q, c.y - c.q), point(c.x + c.q, c.y + c.q)) "
            "AND (s.p[0] - c.x) * (s.p[0] - c.x) + (s.p[1] - c.y) * (s.p[1] - c.y) <= c.q * c.q"
        )


class ImagePoints(PointSource):
    def __init__(self, collection_id: int, srid: int) -> None:
        self.collection_id = int(collection_id)
        self.srid = int(srid)

    def members_sql(self) -> str:
        return (
            "SELECT s.id, coalesce(s.n_features, 0) AS nf FROM images s "
            f"WHERE s.collection_id = {self.collection_id} AND s.{USABLE} "
            "AND s.geom && ST_MakeEnvelope(c.x - c.q, c.y - c.q, c.x + c.q, c.y + c.q, "
            f"{self.srid}) AND (ST_X(s.geom) - c.x) * (ST_X(s.geom) - c.x) "
            "+ (ST_Y(s.geom) - c.y) * (ST_Y(s.geom) - c.y) <= c.q * c.q"
        )


_CIRCLES = (
    "unnest(%(xs)s::float8[], %(ys)s::float8[], %(qs)s::float8[], %(ids)s::int[], "
    "%(pos)s::int[]) AS c(x, y, q, id, k)"
)


def _arrays(chunk: Sequence[tuple[int, Circle]]) -> dict[str, Any]:
    return {
        "xs": [c.x for _, c in chunk],
        "ys": [c.y for _, c in chunk],
        "qs": [covered_radius(c.radius) for _, c in chunk],
        "ids": [c.id for _, c in chunk],
        "pos": [k for k, _ in chunk],
    }


class Workers:
    """A few connections that answer membership queries on batches of circles in parallel.

    Workers run in autocommit: they only read positions and write member lists into the
    scratch results table, which the publishing transaction then copies.
    """

    def __init__(self, engine: Engine, source: PointSource, results: str, n: int) -> None:
        self.source = source
        self.results = results
        self._conns = [engine.raw_connection() for _ in range(max(1, n))]
        self._pool = ThreadPoolExecutor(max_workers=len(self._conns))
        for raw in self._raw():
            raw.autocommit = True
            # Index scans that stop after n_max + 1 rows; a bitmap scan would read all first.
            raw.execute("SET enable_bitmapscan = off")
            raw.execute("SET work_mem = '64MB'")
            # Thousands of small index scans per statement: compiling them costs more.
            raw.execute("SET jit = off")

    def _raw(self) -> list["psycopg.Connection[Any]"]:
        out = []
        for dbapi in self._conns:
            raw = dbapi.driver_connection
            assert isinstance(raw, psycopg.Connection)
            out.append(raw)
        return out

    def close(self) -> None:
        """Give the connections back to the pool as they came (settings, autocommit)."""
        self._pool.shutdown(wait=True)
        for raw in self._raw():
            if not raw.closed:
                for setting in ("enable_bitmapscan", "work_mem", "jit"):
                    raw.execute(f"RESET {setting}")
                raw.autocommit = False
        for dbapi in self._conns:
            dbapi.close()

    def _run(self, sql: str, circles: Sequence[Circle], extra: dict[str, Any]) -> list[Any]:
        """Run ``sql`` over all circles, in interleaved chunks spread over the connections."""
        indexed = list(enumerate(circles))
        n = max(1, min(len(indexed), 8 * len(self._conns)))
        chunks = [indexed[i::n] for i in range(n)]
        raws = self._raw()

        def one(w: int) -> list[Any]:
            out: list[Any] = []
            for j in range(w, len(chunks), len(raws)):
                out.extend(raws[w].execute(sql, {**_arrays(chunks[j]), **extra}).fetchall())
            return out

        rows: list[Any] = []
        for part in self._pool.map(one, range(len(raws))):
            rows.extend(part)
        return rows

    def count(
        self, circles: Sequence[Circle], *, cap: int | None, keep_upto: int | None
    ) -> list[tuple[int, int]]:
        """(images, features) inside each circle, in order; images counted up to ``cap``.

        With ``keep_upto``, the member list of every circle holding 1..keep_upto images is
        written to the results table on the way (the count has read those rows anyway).
        """
        if not circles:
            return []
        members = self.source.members_sql()
        if keep_upto is None:
            sql = (
                f"SELECT c.k, q.n, q.f FROM {_CIRCLES} CROSS JOIN LATERAL ("
                "SELECT count(*)::int AS n, coalesce(sum(z.nf), 0)::bigint AS f "
                f"FROM ({members} LIMIT %(cap)s) z) q"
            )
        else:
            sql = (
                f"WITH r AS (SELECT c.k, c.id, q.n, q.f, q.ids FROM {_CIRCLES} "
                "CROSS JOIN LATERAL (SELECT count(*)::int AS n, "
                "coalesce(sum(z.nf), 0)::bigint AS f, array_agg(z.id ORDER BY z.id) AS ids "
                f"FROM ({members} LIMIT %(cap)s) z) q), "
                f"w AS (INSERT INTO {self.results} (id, n, f, ids) "
                "SELECT id, n, f, ids FROM r WHERE n BETWEEN 1 AND %(keep)s) "
                "SELECT k, n, f FROM r"
            )
        result: list[tuple[int, int]] = [(0, 0)] * len(circles)
        for k, n, f in self._run(sql, circles, {"cap": cap, "keep": keep_upto}):
            result[k] = (int(n), int(f))
        return result

    def keep(self, circles: Sequence[Circle]) -> None:
        """Write the full member list of each circle to the results table."""
        if not circles:
            return
        sql = (
            f"INSERT INTO {self.results} (id, n, f, ids) "
            "SELECT c.id, count(*)::int, coalesce(sum(z.nf), 0)::bigint, "
            f"array_agg(z.id ORDER BY z.id) FROM {_CIRCLES} "
            f"CROSS JOIN LATERAL ({self.source.members_sql()}) z GROUP BY c.id "
            "RETURNING id"
        )
        self._run(sql, circles, {})


def scratch_name(collection_id: int, what: str) -> str:
    return f"{STAGING_SCHEMA}.c{int(collection_id)}_{what}_{secrets.token_hex(4)}"


def drop_stale_scratch(conn: DB, collection_id: int) -> None:
    """Drop scratch tables a killed build of this collection left (call under the lock)."""
    raw = driver(conn)
    names = raw.execute(
        "SELECT tablename FROM pg_tables WHERE schemaname = %s AND tablename LIKE %s",
        (STAGING_SCHEMA, f"c{int(collection_id)}\\_%"),
    ).fetchall()
    for (name,) in names:
        raw.execute(f'DROP TABLE IF EXISTS {STAGING_SCHEMA}."{name}"')


@dataclass
class Scratch:
    """The scratch tables of one build: member-list results, and maybe staged positions."""

    results: str
    points: str | None = None
    n_points: int = 0


@contextmanager
def scratch(engine: Engine, collection_id: int, *, staged: bool) -> Iterator[Scratch]:
    """Create the scratch tables (and stage the positions); drop them again on exit.

    Whoever reads them in another transaction must commit before this exits: DROP TABLE
    waits for every transaction that touched the table.
    """
    made = Scratch(scratch_name(collection_id, "results"))
    with engine.connect() as conn:
        raw = driver(conn)
        raw.autocommit = True
        try:
            raw.execute(
                f"CREATE UNLOGGED TABLE {made.results} "
                "(id integer PRIMARY KEY, n integer, f bigint, ids integer[])"
            )
            if staged:
                made.points = scratch_name(collection_id, "points")
                made.n_points = _stage(raw, made.points, collection_id)
            yield made
        finally:
            raw.execute(f"DROP TABLE IF EXISTS {made.results}")
            if made.points is not None:
                raw.execute(f"DROP TABLE IF EXISTS {made.points}")
            raw.execute("RESET maintenance_work_mem")
            raw.autocommit = False


def _stage(raw: "psycopg.Connection[Any]", table: str, collection_id: int) -> int:
    """Copy the usable positions of a collection into ``table``; returns how many."""
    raw.execute("SET maintenance_work_mem = '512MB'")
    n = raw.execute(
        f"CREATE UNLOGGED TABLE {table} AS "
        "SELECT id, coalesce(n_features, 0) AS nf, point(ST_X(geom), ST_Y(geom)) AS p "
        f"FROM images WHERE collection_id = %s AND {USABLE} AND geom IS NOT NULL",
        (int(collection_id),),
    ).rowcount
    raw.execute(f"CREATE INDEX ON {table} USING gist (p) INCLUDE (id, nf)")
    # Sets the visibility map, so that membership queries are index-only scans.
    raw.execute(f"VACUUM ANALYZE {table}")
    return int(n)
