"""Notes a query adds to its answer about its prior: why it found nothing, what looks wrong
(latitude and longitude swapped: outside the collection, inside it the other way round).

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
    """A warning when the prior lies outside the collection's extent but would meet it
    with latitude and longitude swapped: a circle's centre, or a box."""
    if prior is None or extent is None:
        return None
    geometry = json.loads(prior.geojson)
    if geometry.get("type") == "Point" and prior.radius_m > 0:
        lon, lat = geometry["coordinates"][:2]
        if _inside(lon, lat, extent) or not _inside(lat, lon, extent):
            return None
        return (
            f"the prior's centre (latitude {lat:g}, longitude {lon:g}) lies outside "
            f"collection {collection!r} but would lie inside it with the two swapped: a circle "
            f"prior is LAT,LON,RADIUS_M (did you mean {lon:g},{lat:g},{prior.radius_m:g}?)"
        )
    if geometry.get("type") == "Polygon" and prior.label.startswith("box "):
        xs = [p[0] for p in geometry["coordinates"][0]]
        ys = [p[1] for p in geometry["coordinates"][0]]
        box = (min(xs), min(ys), max(xs), max(ys))
        if _meets(box, extent) or not _meets((box[1], box[0], box[3], box[2]), extent):
            return None
        return (
            f"the prior box lies outside collection {collection!r} but would meet it with "
            "latitude and longitude swapped: a box prior is WEST,SOUTH,EAST,NORTH, longitude "
            f"first (did you mean {box[1]:g},{box[0]:g},{box[3]:g},{box[2]:g}?)"
        )
    return None


def _meets(box: Extent, extent: Extent) -> bool:
    return (
        box[0] <= extent[2] and extent[0] <= box[2] and box[1] <= extent[3] and extent[1] <= box[3]
    )


def _inside(lon: float, lat: float, extent: Extent) -> bool:
    west, south, east, north = extent
    return west <= lon <= east and south <= lat <= north


def _distance(metres: float) -> str:
    return f"{metres / 1000:,.1f} km" if metres >= 1000 else f"{metres:,.0f} m"
