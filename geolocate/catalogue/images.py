"""Database images as the query and the evaluation see them: where each one is."""

from dataclasses import dataclass

from geolocate.catalogue.sql import DB, rows


@dataclass(frozen=True)
class Place:
    """Where a database image is: WGS84 and planar metres in the collection's SRID."""

    lat: float
    lon: float
    x: float
    y: float
    path: str
    in_prior: bool = True


def places(
    conn: DB,
    image_ids: list[int],
    srid: int,
    prior_geojson: str | None = None,
    within_m: float = 0.0,
) -> dict[int, Place]:
    """image id -> its place; ``in_prior`` says whether it lies within ``within_m`` of the
    WGS84 prior geometry (the query's post-filter; always true without a prior)."""
    if not image_ids:
        return {}
    inside, prior = "true", ""
    if prior_geojson is not None:
        # Clipped to these images' surroundings before the transform: a whole-world prior
        # must not degenerate in the collection's UTM zone (prior_in_srid, db/200_cells.sql).
        inside = "ST_DWithin(i.geom, p.g, %(r)s)"
        prior = (
            ", (SELECT prior_in_srid(ST_SetSRID(ST_GeomFromGeoJSON(%(g)s), 4326), "
            "ST_SetSRID(ST_Extent(geom_wgs84)::geometry, 4326), %(r)s, %(srid)s) AS g "
            "FROM images WHERE id = ANY(%(ids)s)) p"
        )
    found = rows(
        conn,
        "SELECT i.id, i.source_path, ST_Y(i.geom_wgs84) AS lat, ST_X(i.geom_wgs84) AS lon, "
        f"ST_X(i.geom) AS x, ST_Y(i.geom) AS y, {inside} AS in_prior "
        f"FROM images i{prior} WHERE i.id = ANY(%(ids)s)",
        {"ids": image_ids, "g": prior_geojson, "srid": srid, "r": within_m},
    )
    return {
        int(r.id): Place(r.lat, r.lon, r.x, r.y, r.source_path, bool(r.in_prior)) for r in found
    }


def ids_by_path(conn: DB, collection_id: int, paths: list[str]) -> dict[str, int]:
    """source path -> image id, for the paths the collection holds."""
    found = rows(
        conn,
        "SELECT source_path, id FROM images "
        "WHERE collection_id = %(c)s AND source_path = ANY(%(p)s)",
        {"c": collection_id, "p": paths},
    )
    return {str(r.source_path): int(r.id) for r in found}


def nearest_distances(
    conn: DB, collection_id: int, srid: int, points: list[tuple[float, float]]
) -> list[float | None]:
    """For each WGS84 (lat, lon), the planar metres to the collection's nearest photo (by
    the spatial index's KNN ``<->``); None when the collection holds no photo."""
    if not points:
        return []
    found = rows(
        conn,
        "SELECT q.ord, (SELECT ST_Distance(i.geom, q.p) FROM images i "
        " WHERE i.collection_id = %(c)s ORDER BY i.geom <-> q.p LIMIT 1) AS d "
        "FROM (SELECT ord, ST_Transform(ST_SetSRID(ST_MakePoint(lon, lat), 4326), %(srid)s) AS p "
        "      FROM unnest(%(lat)s::float8[], %(lon)s::float8[]) WITH ORDINALITY "
        "      AS t(lat, lon, ord)) q ORDER BY q.ord",
        {
            "c": collection_id,
            "srid": srid,
            "lat": [p[0] for p in points],
            "lon": [p[1] for p in points],
        },
    )
    return [None if r.d is None else float(r.d) for r in found]
