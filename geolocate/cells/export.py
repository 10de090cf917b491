"""Export a cell set: GeoJSON polygons (for QGIS) or plain centre/radius records.

The GeoJSON follows RFC 7946: WGS84 longitude, latitude; exterior rings counter-clockwise
(§3.1.6: PostGIS buffers come out clockwise, so they are turned); no ``crs`` member.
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
        current = cellsets.require_current(conn, col)
        rows = (
            driver(conn)
            .execute(
                "SELECT cl.id, cl.depth, cl.orientation, ST_X(cl.centre), ST_Y(cl.centre), "
                "ST_Y(ST_Transform(cl.centre, 4326)), ST_X(ST_Transform(cl.centre, 4326)), "
                "cl.radius_m, cl.n_images, cl.n_features, cl.over_limit, "
                "ST_AsGeoJSON(ST_ForcePolygonCCW(ST_Transform("
                "ST_Buffer(cl.centre, cl.radius_m, 'quad_segs=16'), 4326)), 7) "
                "FROM cell_set_cells sc JOIN cells cl ON cl.id = sc.cell_id WHERE sc.set_id = %s "
                "ORDER BY cl.id",
                (current.id,),
            )
            .fetchall()
        )
    records: list[dict[str, Any]] = [
        {
            "cell_id": int(r[0]),
            "collection": col.name,
            "set_version": current.version,
            "scheme": current.scheme,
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
