"""Read a plan's inputs: roads (GeoJSON lines or an OpenStreetMap extract) and regions.

Geometries come out as GeoJSON text, which PostGIS parses (ST_GeomFromGeoJSON). Anything
a user can get wrong is a ConfigError (exit 2) naming the file and what to do.
"""

import json
import math
from pathlib import Path
from typing import Any

from geolocate.errors import ConfigError

LINES = ("LineString", "MultiLineString")
AREAS = ("Polygon", "MultiPolygon")


def _load_geojson(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read {path} ({exc}): give a GeoJSON file") from None
    if not text.strip():
        raise ConfigError(f"{path} is empty: give a GeoJSON file")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path} is not valid GeoJSON ({exc.msg} at line {exc.lineno})") from None


def _geometries(path: Path, data: Any) -> list[dict[str, Any]]:
    """Every geometry of a FeatureCollection, a Feature or a bare geometry."""
    if not isinstance(data, dict) or "type" not in data:
        raise ConfigError(f"{path} is not GeoJSON: no 'type' member at the top")
    kind = data["type"]
    if kind == "FeatureCollection":
        features = data.get("features")
        if not isinstance(features, list):
            raise ConfigError(f"{path}: a FeatureCollection needs a 'features' list")
        return [g for f in features for g in _geometries(path, f)]
    if kind == "Feature":
        geometry = data.get("geometry")
        return [] if geometry is None else _geometries(path, geometry)
    if kind == "GeometryCollection":
        return [g for part in data.get("geometries") or [] for g in _geometries(path, part)]
    return [data]


def _check_position(path: Path, position: Any) -> None:
    ok = (
        isinstance(position, list)
        and len(position) >= 2
        and all(isinstance(v, int | float) and math.isfinite(v) for v in position[:2])
        and -180 <= position[0] <= 180
        and -90 <= position[1] <= 90
    )
    if not ok:
        raise ConfigError(
            f"{path}: {str(position)[:40]} is not a position [lon, lat] in degrees (WGS84, "
            "as GeoJSON wants)"
        )


def _check_coordinates(path: Path, coordinates: Any, depth: int) -> None:
    """Nested lists `depth` deep above [lon, lat] positions."""
    if not isinstance(coordinates, list) or (depth > 0 and not coordinates):
        raise ConfigError(f"{path}: a geometry has missing or empty coordinates")
    if depth == 0:
        _check_position(path, coordinates)
        return
    for part in coordinates:
        _check_coordinates(path, part, depth - 1)


DEPTH = {"LineString": 1, "MultiLineString": 2, "Polygon": 2, "MultiPolygon": 3}


def _typed(path: Path, kinds: tuple[str, ...], what: str) -> list[str]:
    found = [g for g in _geometries(path, _load_geojson(path)) if g.get("type") in kinds]
    if not found:
        raise ConfigError(f"{path} has no {' or '.join(kinds)}: give {what} as GeoJSON")
    for geometry in found:
        _check_coordinates(path, geometry.get("coordinates"), DEPTH[str(geometry["type"])])
    return [json.dumps({"type": g["type"], "coordinates": g["coordinates"]}) for g in found]


def read_roads(path: Path, highway: frozenset[str] | None = None) -> list[str]:
    """The road lines of a GeoJSON file or an `.osm.pbf` extract, as GeoJSON geometries."""
    if not path.is_file():
        raise ConfigError(f"{path} does not exist: give a GeoJSON file or an .osm.pbf extract")
    if path.name.endswith((".pbf", ".osm")):
        return _osm_roads(path, highway)
    if highway is not None:
        raise ConfigError("--highway applies to OpenStreetMap extracts (.osm.pbf) only")
    return _typed(path, LINES, "roads (LineString or MultiLineString)")


def read_region(path: Path) -> str:
    """The region of a GeoJSON file as one (Multi)Polygon GeoJSON geometry."""
    if not path.is_file():
        raise ConfigError(f"{path} does not exist: give a GeoJSON file with a Polygon")
    polygons = _typed(path, AREAS, "a region (Polygon or MultiPolygon)")
    parts = [json.loads(p) for p in polygons]
    rings = [
        ring
        for p in parts
        for ring in (p["coordinates"] if p["type"] == "MultiPolygon" else [p["coordinates"]])
    ]
    return json.dumps({"type": "MultiPolygon", "coordinates": rings})


def _osm_roads(path: Path, highway: frozenset[str] | None) -> list[str]:
    import osmium  # only here: GeoJSON input needs no libosmium

    lines = []
    try:
        for way in osmium.FileProcessor(str(path)).with_locations():
            if not isinstance(way, osmium.osm.Way):
                continue
            kind = way.tags.get("highway")
            if kind is None or (highway is not None and kind not in highway):
                continue
            try:
                coords = [[n.lon, n.lat] for n in way.nodes]
            except osmium.InvalidLocationError:
                continue  # a way cut at the extract's edge
            if len(coords) >= 2:
                lines.append(json.dumps({"type": "LineString", "coordinates": coords}))
    except RuntimeError as exc:
        raise ConfigError(f"cannot read {path} as OpenStreetMap data ({exc})") from None
    if not lines:
        which = "" if highway is None else f" of class {','.join(sorted(highway))}"
        raise ConfigError(
            f"{path} has no roads (highway=* ways{which}): give an extract that holds roads"
        )
    return lines
