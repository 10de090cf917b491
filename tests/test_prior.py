"""Priors from the command line and from GeoJSON files: bad ones are one line, exit 2."""

import json
from pathlib import Path

import pytest
from flow import cli
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.query import prior as priors

RING = [[13.18, 55.69], [13.21, 55.69], [13.21, 55.71], [13.18, 55.71], [13.18, 55.69]]
POLYGON = {"type": "Polygon", "coordinates": [RING]}


def deep(levels: int) -> str:
    return "[" * levels + "]" * levels


BAD_GEOJSON = {
    "a list": ("[1, 2]", "expected a GeoJSON object, not a JSON list"),
    "a number": ("42", "expected a GeoJSON object, not a JSON number"),
    "deep nesting": (deep(100_000), "nested too deeply"),
    "deep coordinates": (
        json.dumps({"type": "Polygon", "coordinates": json.loads(deep(200))}),
        "a position must be [longitude, latitude]",
    ),
    "latitude 95": (
        json.dumps({"type": "Polygon", "coordinates": [[[13, 55], [13, 95], [14, 55], [13, 55]]]}),
        "position [13, 95] is outside WGS84",
    ),
    "unknown type": (json.dumps({"type": "Circle", "coordinates": [1, 2]}), "unknown GeoJSON"),
    "unclosed ring": (
        json.dumps({"type": "Polygon", "coordinates": [RING[:-1]]}),
        "must end where it starts",
    ),
    "a point": (
        json.dumps({"type": "Point", "coordinates": [13.19, 55.7]}),
        "a GeoJSON Point has no area",
    ),
    "a feature with a line": (
        json.dumps(
            {"type": "Feature", "geometry": {"type": "LineString", "coordinates": RING[:2]}}
        ),
        "a GeoJSON LineString has no area",
    ),
    "NaN": ('{"type": "Polygon", "coordinates": [[[NaN, 55]]]}', "NaN is not a number"),
    "1e400": (
        '{"type": "Polygon", "coordinates": [[[1e400, 55], [13, 56], [14, 55], [1e400, 55]]]}',
        "is outside WGS84",
    ),
    "no geometry": (json.dumps({"type": "FeatureCollection", "features": []}), "no GeoJSON"),
}


def query(db_url: URL, data: Path, *args: str):  # type: ignore[no-untyped-def]
    return cli(db_url, data, "query", str(data / "photo.jpg"), "-c", "none", *args)


def assert_one_line(result, *fragments: str) -> None:  # type: ignore[no-untyped-def]
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.output, result.output
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.mark.parametrize("case", list(BAD_GEOJSON))
def test_malformed_geojson_prior_is_one_line(case: str, db_url: URL, tmp_path: Path) -> None:
    text_, expected = BAD_GEOJSON[case]
    path = tmp_path / "prior.geojson"
    path.write_text(text_)
    result = query(db_url, tmp_path, "--prior-geojson", str(path))
    assert_one_line(result, f"prior file {path}", expected)


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("55.7,13.2,nan", "nan is not a finite number"),
        ("55.7,13.2,inf", "inf is not a finite number"),
        ("1e400,13.2,100", "1e400 is not a finite number"),
        ("55.7,13.2,-5", "must be a positive, finite number of metres"),
    ],
)
def test_non_finite_circle_prior_is_refused(
    value: str, expected: str, db_url: URL, tmp_path: Path
) -> None:
    assert_one_line(query(db_url, tmp_path, "--prior", value), expected)


def test_non_finite_box_and_exif_radius_are_refused(db_url: URL, tmp_path: Path) -> None:
    assert_one_line(query(db_url, tmp_path, "--prior-bbox", "13,55,nan,56"), "not a finite")
    with pytest.raises(Exception, match="positive, finite number of metres"):
        priors.from_exif(tmp_path / "photo.jpg", float("inf"))


def test_valid_geojson_priors_reach_postgis_as_areas(engine: Engine, tmp_path: Path) -> None:
    shapes = {
        "polygon": POLYGON,
        "multipolygon": {"type": "MultiPolygon", "coordinates": [[RING]]},
        "feature collection": {
            "type": "FeatureCollection",
            "features": [
                {"type": "Feature", "geometry": POLYGON, "properties": {}},
                {"type": "Feature", "geometry": POLYGON, "properties": {}},
            ],
        },
    }
    copies = {"polygon": 1, "multipolygon": 1, "feature collection": 2}
    for name, shape in shapes.items():
        path = tmp_path / f"{name}.geojson"
        path.write_text(json.dumps(shape))
        prior = priors.geojson_file(path)
        with engine.connect() as conn:
            area = conn.execute(
                text("SELECT ST_Area(ST_GeomFromGeoJSON(:g)::geography)"), {"g": prior.geojson}
            ).scalar_one()
        # 0.03 x 0.02 degrees at 55.7 N, once per polygon (a collection sums its members)
        assert 4.1e6 * copies[name] < area < 4.3e6 * copies[name], (name, area)
