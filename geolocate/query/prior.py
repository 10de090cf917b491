"""Location priors: where the photo is known to have been taken, roughly.

All forms become one WGS84 geometry handed to PostGIS. A circle stays a point plus a
radius in metres, so that cell selection and the post-filter are exact for it (distances
are measured in the collection's metric SRID), rather than a polygon approximation.
"""

import json
import math
from dataclasses import dataclass
from pathlib import Path

from PIL import Image

from geolocate.errors import ConfigError, InvalidOption, RejectedItem
from geolocate.ingest.exif import check_position, gps_position
from geolocate.query import geojson


@dataclass(frozen=True)
class Prior:
    """A WGS84 geometry (GeoJSON text), optionally grown by ``radius_m`` metres."""

    geojson: str
    radius_m: float = 0.0
    label: str = ""

    def describe(self) -> str:
        return self.label or "geometry"


def _numbers(text: str, count: int, form: str) -> list[float]:
    parts = [p.strip() for p in text.split(",")]
    try:
        # float() reads "1_0" as 10 (Python's digit grouping): no one writes a prior so.
        values = [float(p) for p in parts if "_" not in p]
    except ValueError:
        values = []
    if len(values) != count:
        raise ConfigError(f"prior {text!r} is not of the form {form}")
    for part, value in zip(parts, values, strict=True):
        if not math.isfinite(value):
            raise ConfigError(f"prior {text!r}: {part} is not a finite number")
    return values


def _radius(radius: float, what: str) -> None:
    if not math.isfinite(radius) or radius <= 0:
        raise ConfigError(f"{what} {radius} must be a positive, finite number of metres")


def circle(text: str) -> Prior:
    """``LAT,LON,RADIUS_M``."""
    lat, lon, radius = _numbers(text, 3, "LAT,LON,RADIUS_M (e.g. 55.698,13.195,500)")
    _check(lat, lon, text)
    return circle_at(lat, lon, radius)


def circle_at(lat: float, lon: float, radius_m: float) -> Prior:
    """The circle of ``radius_m`` metres around a WGS84 position."""
    _radius(radius_m, "prior radius")
    point = json.dumps({"type": "Point", "coordinates": [lon, lat]})
    return Prior(point, radius_m, f"within {radius_m:g} m of {lat:.6f},{lon:.6f}")


BBOX_FORM = (
    "WEST,SOUTH,EAST,NORTH, longitude first (e.g. 13.18,55.69,13.21,55.71), while a circle "
    "prior is LAT,LON,RADIUS_M, latitude first"
)


def bbox(text: str) -> Prior:
    """``WEST,SOUTH,EAST,NORTH`` in degrees."""
    w, s, e, n = _numbers(text, 4, BBOX_FORM)
    _check(s, w, text)
    _check(n, e, text)
    if not (w < e and s < n):
        raise ConfigError(f"prior box {text!r} needs WEST < EAST and SOUTH < NORTH: {BBOX_FORM}")
    ring = [[w, s], [e, s], [e, n], [w, n], [w, s]]
    return Prior(json.dumps({"type": "Polygon", "coordinates": [ring]}), 0.0, f"box {text}")


def geojson_file(path: Path) -> Prior:
    """A GeoJSON Polygon or MultiPolygon, Feature or FeatureCollection (their union), WGS84.

    Geometries without area (Point, LineString) are refused: nothing lies inside them. A
    point with a radius is the circle prior, LAT,LON,RADIUS_M.
    """
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"prior file {path}: not readable ({exc})") from None
    geometry = geojson.parse(text, f"prior file {path}")
    return Prior(json.dumps(geometry), 0.0, f"GeoJSON {path.name}")


def from_exif(photo: Path, radius_m: float) -> Prior:
    """The photo's own EXIF GPS position, as a circle of ``radius_m``."""
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise InvalidOption("prior_exif", radius_m, "must be a positive, finite number of metres")
    try:
        with Image.open(photo) as img:
            position = gps_position(img, photo)
    except RejectedItem as exc:
        raise InvalidOption("prior_exif", None, f"needs the photo's GPS: {exc}") from None
    except OSError as exc:
        raise InvalidOption("prior_exif", None, f"cannot read {photo} ({exc})") from None
    return circle_at(position.lat, position.lon, radius_m)


def _check(lat: float, lon: float, text: str) -> None:
    try:
        check_position(lat, lon, f"prior {text!r}")
    except RejectedItem as exc:
        raise ConfigError(str(exc)) from None


def from_text(text: str, where: str = "prior") -> Prior:
    """Any of the command line's forms in one text (the API's ``prior`` field): a GeoJSON
    object, ``WEST,SOUTH,EAST,NORTH`` (four numbers) or ``LAT,LON,RADIUS_M`` (three)."""
    stripped = text.strip()
    if stripped.startswith("{"):
        return Prior(json.dumps(geojson.parse(stripped, where)), 0.0, "GeoJSON")
    if stripped.count(",") == 3:
        return bbox(stripped)
    return circle(stripped)
