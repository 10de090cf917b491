"""Calibrations (``calibrations``) and the database photos a calibration queries.

A calibration's model and summary go in and come out as plain dicts: what they mean is
:mod:`geolocate.query.calibrated`'s and :mod:`geolocate.calibrate`'s business.
"""

from dataclasses import dataclass
from typing import Any

from psycopg.types.json import Jsonb

from geolocate.catalogue.sql import DB, one, rows, scalar


@dataclass(frozen=True)
class SampledImage:
    """A database photo the calibration queries: where it is and where its features are."""

    id: int
    lat: float
    lon: float
    heading_deg: float | None
    n_features: int
    shard_path: str
    shard_sha256: str
    shard_offset: int


def store(conn: DB, collection_id: int, model: dict[str, Any], summary: dict[str, Any]) -> int:
    """Insert the collection's next calibration (caller's transaction); its version."""
    version = int(
        scalar(
            conn,
            "INSERT INTO calibrations (collection_id, version, model, summary) "
            "SELECT %(c)s, coalesce(max(version), 0) + 1, %(m)s, %(s)s "
            "FROM calibrations WHERE collection_id = %(c)s RETURNING version",
            {"c": collection_id, "m": Jsonb(model), "s": Jsonb(summary)},
        )
    )
    return version


def latest(conn: DB, collection_id: int) -> dict[str, Any] | None:
    """The highest version's model, its ``version`` set; None when never calibrated."""
    row = one(
        conn,
        "SELECT version, model, summary FROM calibrations WHERE collection_id = %(c)s "
        "ORDER BY version DESC LIMIT 1",
        {"c": collection_id},
    )
    if row is None:
        return None
    return {**row.model, "version": int(row.version)}


def sample(conn: DB, collection_id: int, n: int, seed: int) -> list[SampledImage]:
    """Up to ``n`` of the collection's photos with features, a seeded pseudo-random pick
    (the same ``seed`` picks the same photos while the collection holds them)."""
    found = rows(
        conn,
        "SELECT i.id, ST_Y(i.geom_wgs84) AS lat, ST_X(i.geom_wgs84) AS lon, i.heading_deg, "
        "i.n_features, s.path, s.sha256, i.shard_offset "
        "FROM images i JOIN feature_shards s ON s.id = i.shard_id "
        "WHERE i.collection_id = %(c)s AND i.n_features > 0 "
        "ORDER BY md5(i.id::text || ':' || %(seed)s::text) LIMIT %(n)s",
        {"c": collection_id, "n": n, "seed": seed},
    )
    return [
        SampledImage(
            r.id, r.lat, r.lon, r.heading_deg, r.n_features, r.path, r.sha256, int(r.shard_offset)
        )
        for r in found
    ]


def neighbours(
    conn: DB, image_ids: list[int], radius_m: float, heading_deg: float | None = None
) -> dict[int, set[int]]:
    """image id -> the ids of its collection's photos within ``radius_m`` (itself among
    them); with ``heading_deg``, only those facing within that many degrees of it (a
    photo with no heading, or beside one, counts as facing alike)."""
    facing = "true"
    if heading_deg is not None:
        facing = (
            "(a.heading_deg IS NULL OR b.heading_deg IS NULL OR "
            "abs(mod((b.heading_deg - a.heading_deg + 540)::numeric, 360) - 180) <= %(h)s)"
        )
    found = rows(
        conn,
        "SELECT a.id, array_agg(b.id) AS near FROM images a JOIN images b "
        "ON b.collection_id = a.collection_id AND ST_DWithin(b.geom, a.geom, %(r)s) "
        f"AND {facing} WHERE a.id = ANY(%(ids)s) GROUP BY a.id",
        {"ids": image_ids, "r": radius_m, "h": heading_deg},
    )
    return {int(r.id): {int(i) for i in r.near} for r in found}
