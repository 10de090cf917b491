"""Notes a query adds to its answer about its prior: why it found nothing, what looks wrong.

The library never names a command-line flag, so the notes speak of the prior's form
(LAT,LON,RADIUS_M), which the CLI's ``--prior`` and the Python API share.
"""

import json

from geolocate.catalogue import cellsets
from geolocate.catalogue.sql import DB
from geolocate.query.prior import Prior

Extent = tuple[float, float, float, float]  # west, south, east, north


def no_cell(conn: DB, set_id: int, collection: str, prior: Prior) -> str:
    """The prior covers no cell: say so, and how far the nearest cell is."""
    found = cellsets.nearest(conn, set_id, prior.geojson, prior.radius_m)
    away = "" if found is None else f" (nearest cell {_distance(found[1])} away)"
    return f"the prior ({prior.describe()}) covers no cell of collection {collection!r}{away}"


def swapped(prior: Prior | None, extent: Extent | None, collection: str) -> str | None:
    """A warning when a circle prior's centre lies outside the collection's extent but
    would lie inside it with latitude and longitude swapped."""
    if prior is None or extent is None or prior.radius_m <= 0:
        return None
    geometry = json.loads(prior.geojson)
    if geometry.get("type") != "Point":
        return None
    lon, lat = geometry["coordinates"][:2]
    if _inside(lon, lat, extent) or not _inside(lat, lon, extent):
        return None
    return (
        f"the prior's centre (latitude {lat:g}, longitude {lon:g}) lies outside collection "
        f"{collection!r} but would lie inside it with the two swapped: a circle prior is "
        f"LAT,LON,RADIUS_M (did you mean {lon:g},{lat:g},{prior.radius_m:g}?)"
    )


def _inside(lon: float, lat: float, extent: Extent) -> bool:
    west, south, east, north = extent
    return west <= lon <= east and south <= lat <= north


def _distance(metres: float) -> str:
    return f"{metres / 1000:,.1f} km" if metres >= 1000 else f"{metres:,.0f} m"
