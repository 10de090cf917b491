"""Export a cell set: GeoJSON polygons (for QGIS) or plain centre/radius records.

The GeoJSON follows RFC 7946: WGS84 longitude, latitude; exterior rings counter-clockwise
(§3.1.6: the view gis.cells turns PostGIS's clockwise buffers); no ``crs`` member.
"""

import json
from typing import Any

from sqlalchemy import Engine

from geolocate import jsonio
from geolocate.catalogue import cellsets
from geolocate.catalogue.sql import driver
from geolocate.cells.stats import resolve
from geolocate.errors import InvalidOption

FORMATS = ("geojson", "json")


def export(engine: Engine, fmt: str, collection: str | None = None) -> str:
    """The current cell set of ``collection`` as GeoJSON or JSON text."""
    if fmt not in FORMATS:
        raise InvalidOption("format", fmt, f"must be one of {', '.join(FORMATS)}")
    with engine.connect() as conn:
        col = resolve(conn, collection)
        cellsets.require_current(conn, col)  # no set yet: the error says what to run
        # gis.cells: the one way a cell becomes a polygon (db/950_gis.sql); it holds each
        # collection's current set (a set committed since require_current included).
        rows = (
            driver(conn)
            .execute(
                "SELECT id, depth, orientation, x, y, lat, lon, radius_m, n_images, n_features, "
                "over_limit, ST_AsGeoJSON(geom, 7), set_version, scheme FROM gis.cells "
                "WHERE collection_id = %s ORDER BY id",
                (col.id,),
            )
            .fetchall()
        )
    records: list[dict[str, Any]] = [
        {
            "cell_id": int(r[0]),
            "collection": col.name,
            "set_version": int(r[12]),
            "scheme": str(r[13]),
            "depth": int(r[1]),
            "orientation": int(r[2]),
            "x": float(r[3]),
            "y": float(r[4]),
            "srid": col.srid,
            "lat": float(r[5]),
            "lon": float(r[6]),
            "radius_m": float(r[7]),
            "n_images": int(r[8]),
            "n_features": int(r[9]),
            "over_limit": bool(r[10]),
        }
        for r in rows
    ]
    if fmt == "json":
        return jsonio.dumps(records, indent=1)
    features = [
        {"type": "Feature", "geometry": json.loads(r[11]), "properties": rec}
        for r, rec in zip(rows, records, strict=True)
    ]
    return jsonio.dumps({"type": "FeatureCollection", "features": features})
