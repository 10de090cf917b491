"""The catalogue side of ingest: image rows, shards, failures — all idempotent SQL.

(The collection itself — lookup, creation, feature parameters — is asked through
:mod:`geolocate.catalogue.collections`, like every stage does.)

Rows go through a temporary staging table (COPY) and an INSERT … ON CONFLICT DO NOTHING,
so loading the same photos twice, or from two processes at once, stores each image once.
"""

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import psycopg
from sqlalchemy import Connection, text

from geolocate.errors import RejectedItem
from geolocate.features.store import WrittenShard
from geolocate.ingest.sources import Item
from geolocate.ingest.worker import Scanned


def stored_paths(conn: Connection, collection_id: int, paths: list[str]) -> set[str]:
    """Those of ``paths`` stored in the collection with their features."""
    rows = conn.execute(
        text(
            "SELECT source_path FROM images WHERE collection_id = :c "
            "AND n_features IS NOT NULL AND source_path = ANY(:p)"
        ),
        {"c": collection_id, "p": paths},
    )
    return set(rows.scalars())


def failed_paths(conn: Connection, collection_id: int, paths: list[str]) -> set[str]:
    """Those of ``paths`` whose ingest failure is stored."""
    rows = conn.execute(
        text("SELECT path FROM ingest_failures WHERE collection_id = :c AND path = ANY(:p)"),
        {"c": collection_id, "p": paths},
    )
    return set(rows.scalars())


def shard_paths(conn: Connection, collection_id: int) -> list[str]:
    """Every feature shard file the collection's rows point to (relative paths)."""
    rows = conn.execute(
        text("SELECT path FROM feature_shards WHERE collection_id = :c"), {"c": collection_id}
    )
    return list(rows.scalars())


def existing_hashes(
    conn: Connection, collection_id: int, hashes: Iterable[bytes]
) -> dict[bytes, str]:
    """Content hash -> path of the images of the collection that already have features."""
    rows = conn.execute(
        text(
            "SELECT content_hash, source_path FROM images WHERE collection_id = :c "
            "AND n_features IS NOT NULL AND content_hash = ANY(:h)"
        ),
        {"c": collection_id, "h": list(hashes)},
    )
    return {bytes(r.content_hash): r.source_path for r in rows}


_STAGING = """
CREATE TEMP TABLE IF NOT EXISTS ingest_staging (
    path text, hash bytea, lat float8, lon float8, heading float8, alt float8,
    width int, height int, n_features int, shard_offset bigint
) ON COMMIT DELETE ROWS
"""


def _stage(conn: Connection, rows: Iterable[tuple[Any, ...]]) -> None:
    conn.execute(text(_STAGING))
    conn.execute(text("TRUNCATE ingest_staging"))
    raw = conn.connection.driver_connection
    assert isinstance(raw, psycopg.Connection)
    with (
        raw.cursor() as cursor,
        cursor.copy(
            "COPY ingest_staging (path, hash, lat, lon, heading, alt, width, height, n_features, "
            "shard_offset) FROM STDIN"
        ) as copy,
    ):
        for row in rows:
            copy.write_row(row)


def _staged_row(s: Scanned, n_features: int | None, offset: int | None) -> tuple[Any, ...]:
    p = s.position
    return (
        s.path,
        s.sha256,
        p.lat,
        p.lon,
        p.heading_deg,
        p.alt_m,
        s.width,
        s.height,
        n_features,
        offset,
    )


@dataclass
class BatchOutcome:
    stored: list[str]  # paths whose rows were inserted or completed
    present: list[str]  # paths already in the catalogue
    duplicates: list[tuple[str, str]]  # (path, path of the same content already stored)


def register_shard(conn: Connection, collection_id: int, shard: WrittenShard) -> int:
    """The catalogue row of a durable shard file (in the caller's transaction); its id."""
    return int(
        conn.execute(
            text(
                "INSERT INTO feature_shards (collection_id, path, n_features, n_bytes, sha256) "
                "VALUES (:c, :p, :n, :b, :h) RETURNING id"
            ),
            {
                "c": collection_id,
                "p": shard.path,
                "n": shard.n_features,
                "b": shard.n_bytes,
                "h": shard.sha256,
            },
        ).scalar_one()
    )


def commit_features(
    conn: Connection,
    collection_id: int,
    shard: WrittenShard,
    items: Sequence[tuple[Scanned, int, int]],
) -> BatchOutcome:
    """Register a durable shard and the images whose features it holds, in one transaction.

    ``items``: (scanned photo, number of features, first row in the shard). Rows registered
    earlier without features (positions only) are completed; new photos are inserted.
    """
    shard_id = register_shard(conn, collection_id, shard)
    _stage(conn, (_staged_row(s, n, off) for s, n, off in items))
    params = {"c": collection_id, "shard": shard_id}
    completed = (
        conn.execute(
            text(
                """
            UPDATE images i SET content_hash = s.hash, width = s.width, height = s.height,
                   n_features = s.n_features, shard_id = :shard, shard_offset = s.shard_offset,
                   status = 'ready'
            FROM ingest_staging s
            WHERE i.collection_id = :c AND i.n_features IS NULL
              AND (i.content_hash = s.hash OR i.source_path = s.path)
              AND NOT EXISTS (SELECT 1 FROM images j WHERE j.collection_id = :c
                              AND j.content_hash = s.hash AND j.id <> i.id)
            RETURNING s.path
            """
            ),
            params,
        )
        .scalars()
        .all()
    )
    inserted = (
        conn.execute(
            text(
                """
            INSERT INTO images (collection_id, source_path, content_hash, width, height,
                                heading_deg, altitude_m, status, geom_wgs84, n_features,
                                shard_id, shard_offset)
            SELECT :c, s.path, s.hash, s.width, s.height, s.heading, s.alt, 'ready',
                   ST_SetSRID(ST_MakePoint(s.lon, s.lat), 4326), s.n_features, :shard,
                   s.shard_offset
            FROM ingest_staging s
            WHERE s.path <> ALL(:done)
            ON CONFLICT DO NOTHING
            RETURNING source_path
            """
            ),
            {**params, "done": list(completed)},
        )
        .scalars()
        .all()
    )
    outcome = _outcome(conn, collection_id, items, [*completed, *inserted])
    clear_failures(conn, collection_id, outcome.present)  # stored with features before
    return outcome


def register_positions(
    conn: Connection, collection_id: int, items: Sequence[Scanned]
) -> BatchOutcome:
    """Register photos by position only (features later); existing rows are left alone."""
    _stage(conn, (_staged_row(s, None, None) for s in items))
    inserted = (
        conn.execute(
            text(
                """
            INSERT INTO images (collection_id, source_path, content_hash, width, height,
                                heading_deg, altitude_m, status, geom_wgs84)
            SELECT :c, s.path, s.hash, s.width, s.height, s.heading, s.alt, 'registered',
                   ST_SetSRID(ST_MakePoint(s.lon, s.lat), 4326)
            FROM ingest_staging s
            ON CONFLICT DO NOTHING
            RETURNING source_path
            """
            ),
            {"c": collection_id},
        )
        .scalars()
        .all()
    )
    return _outcome(conn, collection_id, [(s, 0, 0) for s in items], inserted)


def _outcome(
    conn: Connection,
    collection_id: int,
    items: Sequence[tuple[Scanned, int, int]],
    stored: Sequence[str],
) -> BatchOutcome:
    done = set(stored)
    rest = []
    for s, _, _ in items:
        if s.path in done:
            done.discard(s.path)  # its first row was stored; a second one is present
        else:
            rest.append(s)
    done = set(stored)
    by_hash: dict[bytes, str] = {}
    hashes = [s.sha256 for s in rest if s.sha256 is not None]
    if hashes:
        rows = conn.execute(
            text(
                "SELECT content_hash, source_path FROM images "
                "WHERE collection_id = :c AND content_hash = ANY(:h)"
            ),
            {"c": collection_id, "h": hashes},
        )
        by_hash = {bytes(r.content_hash): r.source_path for r in rows}
    present, duplicates = [], []
    for s in rest:
        other = by_hash.get(s.sha256) if s.sha256 is not None else None
        if other is not None and other != s.path:
            duplicates.append((s.path, other))
        else:
            present.append(s.path)
    if stored:
        clear_failures(conn, collection_id, list(stored))
    return BatchOutcome(stored=list(stored), present=present, duplicates=duplicates)


def record_failures(
    conn: Connection, collection_id: int, failures: Sequence[tuple[str, RejectedItem]]
) -> None:
    if not failures:
        return
    conn.execute(
        text(
            "INSERT INTO ingest_failures (collection_id, path, reason, detail) "
            "VALUES (:c, :p, :r, :d) ON CONFLICT (collection_id, path) DO UPDATE "
            "SET reason = EXCLUDED.reason, detail = EXCLUDED.detail, failed_at = now()"
        ),
        [{"c": collection_id, "p": p, "r": e.reason, "d": str(e)} for p, e in failures],
    )


def record_failures_by_name(
    conn: Connection, name: str, failures: Sequence[tuple[str, RejectedItem]]
) -> None:
    """Failures of a collection that does not exist yet: kept under its name until an
    ingest creates it (``collections.get_or_create`` attaches them)."""
    if not failures:
        return
    conn.execute(
        text(
            "INSERT INTO ingest_failures (collection_name, path, reason, detail) "
            "VALUES (:n, :p, :r, :d) "
            "ON CONFLICT (collection_name, path) WHERE collection_id IS NULL DO UPDATE "
            "SET reason = EXCLUDED.reason, detail = EXCLUDED.detail, failed_at = now()"
        ),
        [{"n": name, "p": p, "r": e.reason, "d": str(e)} for p, e in failures],
    )


def clear_failures(conn: Connection, collection_id: int, paths: Sequence[str]) -> None:
    """Forget the failures of paths that succeeded (one path form: absolute, as stored)."""
    if not paths:
        return
    conn.execute(
        text("DELETE FROM ingest_failures WHERE collection_id = :c AND path = ANY(:p)"),
        {"c": collection_id, "p": list(paths)},
    )


def failure_report(
    conn: Connection, collection_id: int | None, name: str | None = None
) -> list[dict[str, Any]]:
    """The stored failures of a collection (by id), or of one not created yet (by name)."""
    rows = conn.execute(
        text(
            "SELECT path, reason, detail, failed_at FROM ingest_failures "
            "WHERE (collection_id = :c OR (collection_id IS NULL AND collection_name = :n)) "
            "ORDER BY reason, path"
        ),
        {"c": collection_id, "n": name},
    )
    return [
        {
            "path": r.path,
            "reason": r.reason,
            "detail": r.detail,
            "failed_at": r.failed_at.isoformat(),
        }
        for r in rows
    ]


def pending_items(conn: Connection, collection_id: int) -> list[Item]:
    """Registered images without features yet, for `geolocate features extract`.

    Their catalogue position is kept (given as the item's position).
    """
    rows = conn.execute(
        text(
            "SELECT source_path, ST_Y(geom_wgs84) AS lat, ST_X(geom_wgs84) AS lon, "
            "heading_deg, altitude_m FROM images "
            "WHERE collection_id = :c AND n_features IS NULL ORDER BY id"
        ),
        {"c": collection_id},
    )
    return [
        Item(
            path=r.source_path,
            lat=r.lat,
            lon=r.lon,
            heading_deg=r.heading_deg,
            alt_m=r.altitude_m,
        )
        for r in rows
    ]
