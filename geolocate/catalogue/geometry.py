"""WGS84 geometries from users (GeoJSON priors) checked by PostGIS before any cell is asked.

GEOS refuses invalid polygons (a self-intersecting ring, a MultiPolygon whose parts
overlap) deep inside ``cells_for_prior``; ``ST_MakeValid`` keeps the area the user drew —
a bow tie becomes its two triangles, overlapping parts their union — so the query searches
that and says so, rather than failing or answering from a geometry GEOS misreads.
"""

from dataclasses import dataclass

from geolocate.catalogue.sql import DB, one
from geolocate.errors import ConfigError


@dataclass(frozen=True)
class Repair:
    geojson: str  # the valid (Multi)Polygon, WGS84
    reason: str  # what ST_IsValidReason found wrong with the original


def repaired(conn: DB, geojson: str, what: str) -> Repair | None:
    """None when ``geojson`` is valid; else its ``ST_MakeValid`` repair and the reason.

    A geometry with no area left after the repair (every vertex on one line) is refused:
    ConfigError naming ``what`` and the reason."""
    row = one(
        conn,
        "SELECT ST_IsValidReason(g) AS reason, "
        "ST_AsGeoJSON(ST_CollectionExtract(ST_MakeValid(g), 3)) AS fixed, "
        "ST_Area(ST_CollectionExtract(ST_MakeValid(g), 3)) AS area "
        "FROM (SELECT ST_SetSRID(ST_GeomFromGeoJSON(%(g)s), 4326) AS g) q WHERE NOT ST_IsValid(g)",
        {"g": geojson},
    )
    if row is None:
        return None
    if not row.area:
        raise ConfigError(
            f"{what} is not a valid polygon ({row.reason}) and has no area once repaired: "
            "give a polygon whose ring does not fold onto itself"
        )
    return Repair(str(row.fixed), str(row.reason))
