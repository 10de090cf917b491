"""Check a GeoJSON prior before PostGIS sees it: areas only, WGS84 ranges, closed rings.

PostGIS answers a malformed geometry with an internal error that prints the SQL, and a
geometry without area (a Point, a line) as a prior selects cells but then keeps no result
(the post-filter is a distance of 0 from it): both are refused here with one line.
"""

import json
import math
from typing import Any

from geolocate.errors import ConfigError

AREAL = ("Polygon", "MultiPolygon")
WITHOUT_AREA = ("Point", "MultiPoint", "LineString", "MultiLineString")
MAX_DEPTH = 8  # GeometryCollections inside GeometryCollections


class _Invalid(Exception):
    pass


def parse(text: str, where: str) -> dict[str, Any]:
    """The geometry of a GeoJSON text (a geometry, Feature or FeatureCollection).

    Several geometries become one GeometryCollection. Raises ConfigError naming ``where``.
    """
    try:
        data = json.loads(text, parse_constant=_no_constant)
    except RecursionError:
        raise ConfigError(f"{where}: nested too deeply to be a GeoJSON prior") from None
    except ValueError as exc:
        raise ConfigError(f"{where}: not readable GeoJSON ({exc})") from None
    try:
        geoms = _geometries(data)
        if not geoms:
            raise _Invalid("holds no GeoJSON geometry")
        for geom in geoms:
            _check(geom, 0)
    except _Invalid as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return geoms[0] if len(geoms) == 1 else {"type": "GeometryCollection", "geometries": geoms}


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number GeoJSON allows")


def _geometries(data: Any) -> list[dict[str, Any]]:
    if not isinstance(data, dict):
        raise _Invalid(f"expected a GeoJSON object, not a JSON {_kind(data)}")
    kind = data.get("type")
    if kind == "FeatureCollection":
        features = data.get("features")
        if not isinstance(features, list):
            raise _Invalid("a FeatureCollection needs a list of features")
        return [g for f in features for g in _geometries(f)]
    if kind == "Feature":
        geometry = data.get("geometry")
        return [] if geometry is None else [_object(geometry)]
    return [data]


def _object(value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise _Invalid(f"expected a GeoJSON geometry object, not a JSON {_kind(value)}")
    return value


def _check(geom: dict[str, Any], depth: int) -> None:
    kind = _object(geom).get("type")
    if kind in WITHOUT_AREA:
        raise _Invalid(
            f"a GeoJSON {kind} has no area, so no result could lie inside it: give a "
            "Polygon or MultiPolygon, or a circle (LAT,LON,RADIUS_M) as the circle prior"
        )
    if kind == "GeometryCollection":
        members = geom.get("geometries")
        if not isinstance(members, list) or not members:
            raise _Invalid("a GeometryCollection needs a non-empty list of geometries")
        if depth >= MAX_DEPTH:
            raise _Invalid(f"GeometryCollections nested more than {MAX_DEPTH} deep")
        for member in members:
            _check(_object(member), depth + 1)
        return
    if kind not in AREAL:
        raise _Invalid(f"unknown GeoJSON geometry type {kind!r} (expected Polygon, MultiPolygon)")
    coords = geom.get("coordinates")
    polygons = [coords] if kind == "Polygon" else _list(coords, "MultiPolygon coordinates")
    if not polygons:
        raise _Invalid("a MultiPolygon needs at least one polygon")
    for polygon in polygons:
        rings = _list(polygon, "Polygon coordinates")
        if not rings:
            raise _Invalid("a Polygon needs at least one ring")
        for ring in rings:
            _ring(_list(ring, "a Polygon ring"))


def _ring(ring: list[Any]) -> None:
    points = [_position(p) for p in ring]
    if len(points) < 4:
        raise _Invalid(f"a Polygon ring needs at least 4 positions, not {len(points)}")
    if points[0] != points[-1]:
        raise _Invalid(
            f"a Polygon ring must end where it starts ({points[0]} ... {points[-1]}): "
            "repeat the first position at the end"
        )


def _position(value: Any) -> tuple[float, float]:
    parts = _list(value, "a position")
    if len(parts) not in (2, 3) or not all(_is_number(p) for p in parts):
        raise _Invalid(f"a position must be [longitude, latitude], not {_short(value)}")
    lon, lat = float(parts[0]), float(parts[1])
    if not (math.isfinite(lon) and math.isfinite(lat)) or abs(lon) > 180 or abs(lat) > 90:
        raise _Invalid(
            f"position [{parts[0]}, {parts[1]}] is outside WGS84 "
            "(longitude -180..180, latitude -90..90; GeoJSON puts longitude first)"
        )
    return lon, lat


def _list(value: Any, what: str) -> list[Any]:
    if not isinstance(value, list):
        raise _Invalid(f"{what} must be a list, not a JSON {_kind(value)}")
    return value


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _kind(value: Any) -> str:
    names = {dict: "object", list: "list", str: "string", bool: "boolean", type(None): "null"}
    return names.get(type(value), "number")
