"""Collections: a region of interest with one metric SRID and one set of SIFT settings."""

import json
import statistics
import unicodedata
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import psycopg
from sqlalchemy import Engine

from geolocate.catalogue.locks import Lock, held
from geolocate.catalogue.sql import DB, driver, one, rows, scalar
from geolocate.errors import (
    CollectionNotFound,
    ConfigError,
    InvalidOption,
    NotReady,
)

_COLUMNS = "id, name, srid, feature_params, upright, query_params, upright_source, upright_evidence"


@dataclass(frozen=True)
class Collection:
    id: int
    name: str
    srid: int
    feature_params: dict[str, Any] | None = None  # None until features were first extracted
    # Photos upright: the rotation filter is absolute; false: relative to each image pair's
    # dominant rotation (nadir drone photos, phones held any way). A query-time setting.
    upright: bool = True
    # The SIFT settings queries extract with, where they differ from the database's: a
    # query may take more features from a larger image (its time only, no memory).
    query_params: dict[str, Any] | None = None
    upright_source: str = "default"  # who set upright: default, user, or data
    upright_evidence: dict[str, Any] | None = None  # what index build's check measured

    @property
    def max_side(self) -> int:
        return int(self.require_features()["max_side"])

    @property
    def max_features(self) -> int:
        return int(self.require_features()["max_features"])

    @property
    def query_max_side(self) -> int:
        """The long side queries are downscaled to (the database's unless set)."""
        return int((self.query_params or {}).get("max_side") or self.max_side)

    @property
    def query_max_features(self) -> int:
        """SIFT features a query keeps (the database's unless set)."""
        return int((self.query_params or {}).get("max_features") or self.max_features)

    def require_features(self) -> dict[str, Any]:
        """The SIFT settings its features were made with; NotReady when it has none yet."""
        if not self.feature_params:
            raise NotReady(
                f"collection {self.name!r} has no features yet",
                step="ingest",
                collection=self.name,
            )
        return self.feature_params


def _of(row: Any) -> Collection:
    params = dict(row.feature_params) if row.feature_params else None
    return Collection(
        int(row.id),
        str(row.name),
        int(row.srid),
        params,
        bool(row.upright),
        dict(row.query_params) if row.query_params else None,
        str(row.upright_source),
        dict(row.upright_evidence) if row.upright_evidence else None,
    )


def find(conn: DB, name: str) -> Collection | None:
    row = one(conn, f"SELECT {_COLUMNS} FROM collections WHERE name = %(n)s", {"n": name})
    return None if row is None else _of(row)


def names(conn: DB) -> list[str]:
    return [str(r.name) for r in rows(conn, "SELECT name FROM collections ORDER BY name")]


def require(conn: DB, name: str) -> Collection:
    """The named collection, or CollectionNotFound listing the known ones (every command)."""
    found = find(conn, name)
    if found is None:
        raise CollectionNotFound(name, names(conn))
    return found


@contextmanager
def in_use(engine: Engine, name: str) -> Iterator[Collection]:
    """The named collection, held in use for the block (queries, evaluations): `collections
    delete` refuses meanwhile. One that a delete is removing is waited for, then named
    missing (CollectionNotFound), never half-read."""
    with engine.connect() as conn:
        first = require(conn, name)
    with held(engine, Lock.USE, first.id, shared=True):
        with engine.connect() as conn:
            found = find(conn, name)
            if found is None or found.id != first.id:  # deleted while this one waited
                raise CollectionNotFound(name, names(conn))
        yield found


USABLE = "status <> 'failed'"
"""Images that take part in cells: every image with a position except failed ones."""


def usable_images(conn: DB, collection: Collection) -> int:
    """How many images a cell build of the collection covers."""
    return int(
        scalar(
            conn,
            f"SELECT count(*) FROM images WHERE collection_id = %(c)s AND {USABLE} "
            "AND geom IS NOT NULL",
            {"c": collection.id},
        )
    )


def image_counts(conn: DB, collection: Collection) -> dict[str, int]:
    """Images by status, and stored ingest failures (``collection_stats``)."""
    row = one(
        conn,
        "SELECT n_images, n_registered, n_ready, n_failed, n_ingest_failures, n_features "
        "FROM collection_stats WHERE collection_id = %(c)s",
        {"c": collection.id},
    )
    return {k: int(v) for k, v in row._asdict().items()} if row else {}


def check_name(name: str) -> None:
    """ConfigError for a name a person could not read back or type: empty, blank, or with
    control or bidirectional-override characters (U+202E shows text reversed). Nothing is
    stripped silently: the name is refused and shown escaped."""
    bad = [c for c in name if unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp")]
    if not name.strip() or bad or name != name.strip():
        why = (
            "is empty"
            if not name
            else "is blank"
            if not name.strip()
            else "holds control or bidirectional characters"
            if bad
            else "starts or ends with white space"
        )
        raise ConfigError(
            f"collection name {name!a} {why}: give a name of visible characters, e.g. lund-2024"
        )


def get_or_create(
    conn: DB, name: str, srid: int | None, lonlats: Sequence[tuple[float, float]]
) -> tuple[Collection, bool]:
    """The named collection, created with ``srid`` or the UTM zone of the median position;
    and whether this call created it."""
    check_name(name)
    found = find(conn, name)
    if found is not None:
        if srid is not None and srid != found.srid:
            raise InvalidOption(
                "srid",
                srid,
                f"differs from SRID {found.srid}, which collection {name!r} already uses: "
                "leave it out or choose another collection name",
            )
        return found, False
    if srid is None:
        if not lonlats:
            raise ConfigError(f"no positioned photo to choose collection {name!r}'s SRID from")
        lon = statistics.median(p[0] for p in lonlats)
        lat = statistics.median(p[1] for p in lonlats)
        srid = int(
            scalar(
                conn,
                "SELECT utm_srid(ST_SetSRID(ST_MakePoint(%(x)s, %(y)s), 4326))",
                {"x": lon, "y": lat},
            )
        )
    try:
        with driver(conn).transaction():  # a savepoint inside the caller's transaction
            created = scalar(
                conn,
                "INSERT INTO collections (name, srid) VALUES (%(n)s, %(s)s) "
                "ON CONFLICT (name) DO NOTHING RETURNING id",
                {"n": name, "s": srid},
            )
    except psycopg.errors.CheckViolation:  # the SRID trigger refuses non-metric systems
        raise InvalidOption(
            "srid", srid, "is not a metric projected SRID (use e.g. a UTM zone like 32633)"
        ) from None
    if created is None:  # another process created it first
        return require(conn, name), False
    # Failures stored under the name while it did not exist now belong to it.
    scalar(
        conn,
        "UPDATE ingest_failures SET collection_id = %(c)s, collection_name = NULL "
        "WHERE collection_id IS NULL AND collection_name = %(n)s RETURNING 1",
        {"c": created, "n": name},
    )
    return Collection(int(created), name, int(srid)), True


def claim_feature_params(conn: DB, collection: Collection, params: dict[str, int]) -> Collection:
    """Record the collection's SIFT settings on first extraction; refuse different ones later.

    Mixed settings would make descriptors incomparable in one index, and queries must be
    extracted the same way as the database.
    """
    scalar(
        conn,
        "UPDATE collections SET feature_params = %(p)s::jsonb "
        "WHERE id = %(c)s AND feature_params IS NULL RETURNING id",
        {"c": collection.id, "p": json.dumps(params)},
    )
    stored = scalar(
        conn, "SELECT feature_params FROM collections WHERE id = %(c)s", {"c": collection.id}
    )
    if stored != params:
        field = next(k for k in params if stored.get(k) != params[k])
        have = ", ".join(f"{k} {v}" for k, v in stored.items())
        raise InvalidOption(
            field,
            params[field],
            f"differs from the {stored.get(field)} of collection {collection.name!r}, whose "
            f"features were made with {have}: use the same settings or another collection",
        )
    return replace(collection, feature_params=dict(stored))


def default_name(conn: DB) -> str:
    """The collection a command means when none is named: the catalogue's only one.

    Every command follows this one rule, so ``-c`` may be left out exactly when there is
    nothing to choose between.
    """
    known = names(conn)
    if len(known) == 1:
        return known[0]
    if not known:
        raise NotReady("the catalogue has no collection yet", step="ingest")
    shown = ", ".join(known[:10]) + (", ..." if len(known) > 10 else "")
    raise InvalidOption(
        "collection", None, f"must be given: the catalogue holds {len(known)} ({shown})"
    )


def extent(conn: DB, collection: Collection) -> tuple[float, float, float, float] | None:
    """(west, south, east, north) of the collection's image positions, None when empty."""
    row = one(
        conn,
        "SELECT ST_XMin(extent_wgs84) AS w, ST_YMin(extent_wgs84) AS s, "
        "ST_XMax(extent_wgs84) AS e, ST_YMax(extent_wgs84) AS n "
        "FROM collection_stats WHERE collection_id = %(c)s AND extent_wgs84 IS NOT NULL",
        {"c": collection.id},
    )
    return None if row is None else (float(row.w), float(row.s), float(row.e), float(row.n))


def overview(conn: DB) -> list[dict[str, Any]]:
    """One summary per collection (by name): images, features, failures, current cells,
    indexes, evaluation runs, extent — what `collections list` shows."""
    found = rows(
        conn,
        """
        SELECT s.name, s.srid, s.upright, c.upright_source, c.upright_evidence,
               c.feature_params, c.query_params, s.n_images, s.n_ready, s.n_registered, s.n_failed,
               s.n_features, s.n_ingest_failures, s.created_at,
               ST_XMin(s.extent_wgs84) AS west, ST_YMin(s.extent_wgs84) AS south,
               ST_XMax(s.extent_wgs84) AS east, ST_YMax(s.extent_wgs84) AS north,
               cs.version AS cell_set_version, cs.n_cells,
               (SELECT count(*) FROM cell_indexes ci JOIN cell_set_cells sc USING (cell_id)
                WHERE sc.set_id = cs.id) AS n_indexed_cells,
               (SELECT count(*) FROM evaluation_runs r
                WHERE r.collection_id = s.collection_id) AS n_runs
        FROM collection_stats s
        JOIN collections c ON c.id = s.collection_id
        LEFT JOIN cell_sets cs ON cs.id = current_cell_set(s.collection_id)
        ORDER BY s.name
        """,
    )
    out = []
    for r in found:
        item = r._asdict()
        item["created_at"] = r.created_at.isoformat()
        box = [item.pop(k) for k in ("west", "south", "east", "north")]
        item["extent_wgs84"] = None if box[0] is None else [float(v) for v in box]
        item["n_cells"] = int(r.n_cells or 0)
        out.append(item)
    return out


@dataclass(frozen=True)
class Footprint:
    """What a collection holds on disk, read before its rows go."""

    shard_paths: list[str]  # feature shards, relative to the data folder
    index_paths: list[str]  # index folders in service, relative to the data folder
    run_dirs: list[str]  # evaluation run folders (as stored: absolute or relative)
    cell_ids: list[int]  # every cell of the collection, for their build locks


def footprint(conn: DB, collection: Collection) -> Footprint:
    c = {"c": collection.id}
    return Footprint(
        [
            str(r.path)
            for r in rows(conn, "SELECT path FROM feature_shards WHERE collection_id = %(c)s", c)
        ],
        [
            str(r.path)
            for r in rows(
                conn,
                "SELECT ci.path FROM cell_indexes ci JOIN cells cl ON cl.id = ci.cell_id "
                "WHERE cl.collection_id = %(c)s",
                c,
            )
        ],
        [
            str(r.out_dir)
            for r in rows(
                conn,
                "SELECT out_dir FROM evaluation_runs WHERE collection_id = %(c)s "
                "AND out_dir IS NOT NULL",
                c,
            )
        ],
        [int(r.id) for r in rows(conn, "SELECT id FROM cells WHERE collection_id = %(c)s", c)],
    )


# Children before parents (images point into feature shards with ON DELETE RESTRICT), so
# each count is exact; the collection's own row goes last and cascades to any table added
# later with a foreign key to it.
_DELETE_ORDER = (
    ("evaluation runs", "DELETE FROM evaluation_runs WHERE collection_id = %(c)s"),
    (
        "cell indexes",
        "DELETE FROM cell_indexes ci USING cells cl "
        "WHERE cl.id = ci.cell_id AND cl.collection_id = %(c)s",
    ),
    ("cells", "DELETE FROM cells WHERE collection_id = %(c)s"),
    ("cell sets", "DELETE FROM cell_sets WHERE collection_id = %(c)s"),
    ("images", "DELETE FROM images WHERE collection_id = %(c)s"),
    ("feature shards", "DELETE FROM feature_shards WHERE collection_id = %(c)s"),
    ("ingest failures", "DELETE FROM ingest_failures WHERE collection_id = %(c)s"),
    ("collections", "DELETE FROM collections WHERE id = %(c)s"),
)


def delete(conn: DB, collection: Collection) -> dict[str, int]:
    """Delete every row of the collection in the caller's transaction; rows per table."""
    counts = {}
    with driver(conn).cursor() as cur:
        for what, sql in _DELETE_ORDER:
            cur.execute(sql, {"c": collection.id})
            counts[what] = cur.rowcount
    return counts


def forget_failures(conn: DB, name: str) -> int:
    """Delete the failures kept under ``name`` while no such collection exists; how many."""
    with driver(conn).cursor() as cur:
        cur.execute(
            "DELETE FROM ingest_failures WHERE collection_id IS NULL AND collection_name = %(n)s",
            {"n": name},
        )
        return cur.rowcount
