"""Collections: a region of interest with one metric SRID and one set of SIFT settings."""

import json
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import psycopg

from geolocate.catalogue.sql import DB, driver, one, rows, scalar
from geolocate.errors import (
    CollectionNotFound,
    ConfigError,
    InvalidOption,
    NotReady,
)

_COLUMNS = "id, name, srid, feature_params"


@dataclass(frozen=True)
class Collection:
    id: int
    name: str
    srid: int
    feature_params: dict[str, Any] | None = None  # None until features were first extracted

    @property
    def max_side(self) -> int:
        return int(self.require_features()["max_side"])

    @property
    def max_features(self) -> int:
        return int(self.require_features()["max_features"])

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
    return Collection(int(row.id), str(row.name), int(row.srid), params)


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


def get_or_create(
    conn: DB, name: str, srid: int | None, lonlats: Sequence[tuple[float, float]]
) -> tuple[Collection, bool]:
    """The named collection, created with ``srid`` or the UTM zone of the median position;
    and whether this call created it."""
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
    return Collection(collection.id, collection.name, collection.srid, dict(stored))
