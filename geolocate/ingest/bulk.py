"""Registering a manifest's positions in bulk: `geolocate ingest big.csv --positions-only`.

One transaction per manifest, so a load killed at any moment leaves nothing of itself and
a re-run gives exactly the uninterrupted result:

1. the file streams into a temporary staging table through COPY, in chunks cut at line
   ends; a chunk PostgreSQL's CSV parser cannot take exactly as Python's ``csv`` reads it
   (quotes, blank lines, a short row, a number only one of them parses) is read in Python;
2. set-based checks keep the rows that can be stored as they are (bulk_sql.accepted); the
   others are read again from the file by line number and checked in Python, so a bad row
   is reported with its line and the same message as ever, and a row whose photo exists
   on disk is hashed and measured like any positions-only photo;
3. rows already registered are dropped, the rest go into ``images`` in one
   ``INSERT … SELECT`` that derives the projected point (a generated column); a large load
   rebuilds images' indexes after it (`geolocate.ingest.bulk_insert`);
4. ANALYZE.
"""

import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import psycopg
from psycopg import errors, sql
from sqlalchemy import Connection, Engine

from geolocate.catalogue import collections
from geolocate.catalogue.collections import Collection
from geolocate.errors import RejectedItem
from geolocate.ingest import bulk_insert, bulk_read, bulk_sql, catalogue
from geolocate.ingest.bulk_insert import savepoint
from geolocate.ingest.sources import BadRow, Item, ManifestLayout, Tally
from geolocate.ingest.worker import Failed, Scanned, scan_item

CHUNK_BYTES = bulk_read.CHUNK_BYTES
PYTHON_BATCH = 50_000  # rows checked in Python, registered per statement
SRID_SAMPLE_ROWS = 100_000  # a new collection's SRID: the UTM zone of its first rows' median
SESSION = {"work_mem": "256MB", "maintenance_work_mem": "1GB"}
TEMP_BUFFERS = "256MB"  # the staging table's pages stay in memory

Cur = psycopg.Cursor[tuple[Any, ...]]


@dataclass
class Outcome:
    ingested: int = 0
    present: int = 0
    duplicates: list[tuple[str, str]] = field(default_factory=list)
    failures: list[tuple[str, RejectedItem]] = field(default_factory=list)
    rebuilt_indexes: bool = False
    copied_rows: int = 0  # rows that went through COPY and the set-based checks
    python_rows: int = 0  # rows checked in Python (a chunk COPY refused, or a row SQL did not take)
    seconds: dict[str, float] = field(default_factory=dict)  # per step, for bench/ingest.py

    def timed(self, step: str, since: float) -> None:
        now = time.perf_counter()
        self.seconds[step] = self.seconds.get(step, 0.0) + now - since


def register_manifest(
    engine: Engine,
    manifest: Path,
    collection: str,
    *,
    srid: int | None = None,
    allow_outside: bool = False,
    role: str | None = None,
    max_pixels: int,
    advance: Callable[[int], object] = lambda n: None,
    tally: Tally | None = None,
) -> Outcome:
    """Register the positions of every row of ``manifest`` in ``collection``; the rows
    left out for their role are counted in ``tally``."""
    outcome = Outcome()
    with open(manifest, "rb") as handle:
        layout, body_offset = bulk_read.header(handle, manifest, allow_outside, role, tally)
        with engine.begin() as conn:
            load = _Load(conn, layout, collection, srid, max_pixels, outcome)
            t = time.perf_counter()
            load.stage(handle, body_offset, advance)
            outcome.timed("stage", t)
            load.finish()
            t = time.perf_counter()
        outcome.timed("commit", t)
    return outcome


class _Load:
    """One manifest's load, inside the caller's transaction."""

    def __init__(
        self,
        conn: Connection,
        layout: ManifestLayout,
        collection: str,
        srid: int | None,
        max_pixels: int,
        outcome: Outcome,
    ) -> None:
        self.conn = conn
        raw = conn.connection.driver_connection
        assert isinstance(raw, psycopg.Connection)
        self.cur: Cur = raw.cursor()
        self.layout = layout
        self.name = collection
        self.srid = srid
        self.max_pixels = max_pixels
        self.outcome = outcome
        self.col: Collection | None = None
        self.copied: list[bulk_read.Span] = []  # staged chunks, for reading lines again
        self.beside = bulk_read.names_beside(layout)
        self.maybe_on_disk = False
        for key, value in SESSION.items():
            self.cur.execute("SELECT set_config(%s, %s, true)", (key, value))
        # Only before the session's first temporary table (a pooled session may have had one).
        with (
            suppress(errors.InvalidParameterValue),
            savepoint(self.cur, "temp_buffers"),
        ):
            self.cur.execute("SELECT set_config('temp_buffers', %s, true)", (TEMP_BUFFERS,))
        # A killed client must not leave its backend working (and holding locks) to the end.
        with suppress(errors.UndefinedObject), savepoint(self.cur, "session_check"):
            self.cur.execute("SET LOCAL client_connection_check_interval = 1000")
        self.staging = bulk_sql.create_staging(self.cur, layout)

    def stage(self, handle: BinaryIO, offset: int, advance: Callable[[int], object]) -> None:
        copy = bulk_sql.copy_statement(self.staging)
        for chunk in bulk_read.chunks(handle, offset, 2, CHUNK_BYTES):
            look = bulk_read.look(chunk.data)
            if look.quoted:  # a quoted field may run past any cut: csv reads the rest
                self._python(bulk_read.rest_rows(self.layout, handle, chunk))
                advance(look.n_lines)
                return
            if look.copyable and self._copy(copy, chunk):
                self.copied.append(bulk_read.Span(chunk.offset, len(chunk.data), chunk.first_line))
                if not self.maybe_on_disk:
                    self.maybe_on_disk = bulk_read.starts_with_any(chunk.data, self.beside)
            else:
                self._python(bulk_read.chunk_rows(self.layout, chunk))
            advance(look.n_lines)

    def _copy(self, statement: Any, chunk: bulk_read.Chunk) -> bool:
        try:
            with savepoint(self.cur, "chunk"):
                self.cur.execute("SELECT setval('manifest_line', %s, false)", (chunk.first_line,))
                with self.cur.copy(statement) as copy:
                    copy.write(chunk.data)
                self.outcome.copied_rows += self.cur.rowcount
            return True
        except psycopg.DataError:  # a short row, a word for a number, not UTF-8...
            return False

    def finish(self) -> None:
        cur, staging = self.cur, self.staging
        t = time.perf_counter()
        staged = self.outcome.copied_rows
        if self.layout.role is not None and "role" in staging.field:
            statement, params = bulk_sql.role_skip(staging, self.layout.role)
            cur.execute(statement, params)
            staged -= cur.rowcount
            for (found,) in cur.fetchall():
                self.layout.tally.skipped[found or "(empty)"] += 1
        cond, params = bulk_sql.accepted(staging, self.layout.role)
        cur.execute(
            sql.SQL(
                "DELETE FROM manifest_rows WHERE NOT coalesce({}, false) RETURNING line"
            ).format(cond),
            params,
        )
        staged -= cur.rowcount
        lines = sorted(int(r[0]) for r in cur.fetchall())
        self._python(bulk_read.reread(self.layout, self.copied, lines))
        cur.execute("ANALYZE manifest_rows")  # so that the joins below get hash plans
        if self.maybe_on_disk:
            on_disk = list(self._on_disk())
            staged -= len(on_disk)
            self._python(on_disk)
        self.outcome.timed("check", t)
        if staged:
            col = self._collection_from_staging()
            self._clear_failures(col)  # every staged row now succeeds: new or present
            inserted = self._insert(col, staged)
            self.outcome.ingested += inserted
            self.outcome.present += staged - inserted
        self._store_failures()

    # -- rows that Python checks ------------------------------------------------------

    def _python(self, rows: Iterable[Item | BadRow]) -> None:
        """Check rows in Python and register the good ones as ingest has always done."""
        batch: list[Item] = []
        for row in rows:
            self.outcome.python_rows += 1
            if isinstance(row, BadRow):
                self.outcome.failures.append((row.path, row.error))
                continue
            batch.append(row)
            if len(batch) >= PYTHON_BATCH:
                self._register(batch)
                batch = []
        if batch:
            self._register(batch)

    def _register(self, items: Sequence[Item]) -> None:
        scanned: list[Scanned] = []
        for item in items:
            result = scan_item(item, self.max_pixels, False)
            if isinstance(result, Failed):
                self.outcome.failures.append((result.path, result.error))
            else:
                scanned.append(result)
        if not scanned:
            return
        col = self._collection([(s.position.lon, s.position.lat) for s in scanned])
        got = catalogue.register_positions(self.conn, col.id, scanned)
        self.outcome.ingested += len(got.stored)
        self.outcome.present += len(got.present)
        self.outcome.duplicates += got.duplicates

    def _on_disk(self) -> Iterator[Item]:
        """Staged rows whose photo exists: taken out, to be hashed like any other."""
        p = self.staging.col("path")
        self.cur.execute(
            sql.SQL(
                "SELECT DISTINCT CASE WHEN strpos({p}, '/') = 0 THEN '' "
                "ELSE left({p}, length({p}) - strpos(reverse({p}), '/')) END FROM manifest_rows"
            ).format(p=p)
        )
        present: list[str] = []
        for (folder,) in self.cur.fetchall():
            where = os.path.join(self.layout.base, folder)
            if os.path.isdir(where):
                present += [f"{folder}/{n}" if folder else n for n in os.listdir(where)]
        if not present:
            return
        self.cur.execute("CREATE TEMP TABLE present_files (path text) ON COMMIT DROP")
        with self.cur.copy("COPY present_files (path) FROM STDIN") as copy:
            for name in present:
                copy.write_row((name,))
        cols = [self.staging.col(c) for c in ("path", "lat", "lon", "heading", "alt_m")]
        self.cur.execute(
            sql.SQL(
                "DELETE FROM manifest_rows r USING present_files f WHERE r.{} = f.path RETURNING {}"
            ).format(cols[0], sql.SQL(", ").join(cols))
        )
        for path, lat, lon, heading, alt in self.cur.fetchall():
            yield Item(self.layout.base_prefix + path, lat, lon, heading, alt)

    # -- the staged rows --------------------------------------------------------------

    def _collection(self, lonlats: Sequence[tuple[float, float]]) -> Collection:
        if self.col is None:
            self.col, _ = collections.get_or_create(self.conn, self.name, self.srid, lonlats)
        return self.col

    def _collection_from_staging(self) -> Collection:
        if self.col is not None:
            return self.col
        # The SRID of a new collection comes from the median of its first rows, as ever.
        lat, lon = self.staging.col("lat"), self.staging.col("lon")
        median = sql.SQL(
            "SELECT percentile_cont(0.5) WITHIN GROUP (ORDER BY {lon}), "
            "percentile_cont(0.5) WITHIN GROUP (ORDER BY {lat}) FROM manifest_rows "
            "WHERE line < %s"
        ).format(lat=lat, lon=lon)
        for before in (self.copied[0].first_line + SRID_SAMPLE_ROWS, None):
            self.cur.execute(median, (before if before is not None else 1 << 62,))
            lon_median, lat_median = self.cur.fetchone()  # type: ignore[misc]
            if lon_median is not None:
                break
        return self._collection([(float(lon_median), float(lat_median))])

    def _insert(self, col: Collection, staged: int) -> int:
        params = {"c": col.id, "srid": col.srid, "prefix": self.layout.base_prefix}
        inserted, rebuilt = bulk_insert.insert_new(
            self.cur, self.staging, params, staged, self.outcome.timed
        )
        self.outcome.rebuilt_indexes |= rebuilt
        return inserted

    def _clear_failures(self, col: Collection) -> None:
        self.cur.execute(
            "SELECT 1 FROM ingest_failures WHERE collection_id = %s LIMIT 1", (col.id,)
        )
        if self.cur.fetchone() is None:
            return
        # Not the failed feature extraction of an image registered without features.
        self.cur.execute(
            sql.SQL(
                "DELETE FROM ingest_failures f USING manifest_rows r "
                "WHERE f.collection_id = %(c)s AND f.path = %(prefix)s || r.{} "
                "AND NOT EXISTS (SELECT 1 FROM images i WHERE i.collection_id = %(c)s "
                "AND i.source_path = f.path AND i.n_features IS NULL)"
            ).format(self.staging.col("path")),
            {"c": col.id, "prefix": self.layout.base_prefix},
        )

    def _store_failures(self) -> None:
        if not self.outcome.failures:
            return
        col = self.col or collections.find(self.conn, self.name)
        if col is not None:  # a collection whose every row failed is never created
            catalogue.record_failures(self.conn, col.id, self.outcome.failures)
