"""`geolocate plan roads` and `plan grid` on hand-made roads and regions, real PostGIS."""

import csv
import json
import math
from pathlib import Path

import osmium
import pytest
from flow import cli
from pyproj import Transformer
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

# Local metres from a UTM 33N origin on multiples of 80 m, so an 80 m grid lands on
# multiples of 80 of these local coordinates too (Lund lies in zone 33).
X0, Y0 = 360_000.0, 6_176_000.0
TO_LONLAT = Transformer.from_crs(32633, 4326, always_xy=True)
TO_UTM = Transformer.from_crs(4326, 32633, always_xy=True)

T_JUNCTION = [[(0, 0), (400, 0)], [(200, 0), (200, -240)]]  # B ends on A's middle
PARALLEL = [[(0, 500), (400, 500)], [(0, 510), (400, 510)]]  # 10 m apart


def lonlat(x: float, y: float) -> list[float]:
    lon, lat = TO_LONLAT.transform(X0 + x, Y0 + y)
    return [lon, lat]


def local(lat: float, lon: float) -> tuple[float, float]:
    x, y = TO_UTM.transform(lon, lat)
    return x - X0, y - Y0


def write_lines(path: Path, lines: list[list[tuple[float, float]]]) -> Path:
    features = [
        {
            "type": "Feature",
            "properties": {"name": f"road {n}"},
            "geometry": {"type": "LineString", "coordinates": [lonlat(*p) for p in line]},
        }
        for n, line in enumerate(lines)
    ]
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return path


def write_square(path: Path, x0: float, y0: float, x1: float, y1: float) -> Path:
    ring = [lonlat(x, y) for x, y in [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]]
    path.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    return path


def points(csv_path: Path) -> dict[tuple[float, float], list[dict[str, str]]]:
    """Views per point (local metres, rounded to cm)."""
    found: dict[tuple[float, float], list[dict[str, str]]] = {}
    with csv_path.open() as f:
        for row in csv.DictReader(f):
            x, y = local(float(row["lat"]), float(row["lon"]))
            found.setdefault((round(x, 2), round(y, 2)), []).append(row)
    return found


def nearest(p: tuple[float, float], others: list[tuple[float, float]]) -> float:
    return min(math.dist(p, q) for q in others if q != p)


@pytest.fixture
def roads(tmp_path: Path) -> Path:
    return write_lines(tmp_path / "town.geojson", T_JUNCTION + PARALLEL)


def test_roads_make_a_point_every_spacing_one_at_the_junction_none_side_by_side(
    db_url: URL, data_dir: Path, roads: Path, tmp_path: Path, engine: Engine
) -> None:
    made = cli(db_url, data_dir, "plan", "roads", str(roads), "-o", str(tmp_path / "p"), "--json")
    assert made.exit_code == 0, made.output
    report = json.loads(made.stdout)
    # T: 200 m halves of A in 3 steps each (7 points), B's 240 m in 3 more; the junction is
    # one point. The parallel pair: 6 points each, 10 m apart: one of each pair stays.
    assert (report["plan"], report["srid"], report["n_road_points"]) == ("town", 32633, 16)
    assert report["n_views"] == 16 * 12
    views = points(tmp_path / "p" / "points.csv")
    assert len(views) == 16
    for rows in views.values():
        assert [r["heading_deg"] for r in rows] == [f"{30 * k:g}" for k in range(12)]
        assert {(r["fov_deg"], r["width"], r["height"], r["source"]) for r in rows} == {
            ("67", "640", "640", "road")
        }
    where = list(views)
    assert min(nearest(p, where) for p in where) >= 40  # none closer than spacing / 2
    assert min(math.dist(p, (200, 0)) for p in where) < 0.05  # the junction itself
    t_points = [p for p in where if p[1] < 100]
    assert len(t_points) == 10
    assert max(nearest(p, t_points) for p in t_points) <= 80.01  # no gap along a road
    assert len([p for p in where if p[1] > 400]) == 6
    with engine.connect() as conn:
        stats = conn.execute(
            text("SELECT n_road_points, n_grid_points, n_views FROM plan_stats")
        ).one()
        layer = conn.execute(
            text("SELECT count(*), min(sampling) FROM gis.plan_points WHERE plan = 'town'")
        ).one()
    assert tuple(stats) == (16, 0, 192) and tuple(layer) == (16, "road")
    geo = json.loads((tmp_path / "p" / "points.geojson").read_text())
    assert len(geo["features"]) == 16 and geo["features"][0]["geometry"]["type"] == "Point"


def test_grid_over_a_square_leaves_out_points_near_roads_and_reruns_identically(
    db_url: URL, data_dir: Path, roads: Path, tmp_path: Path
) -> None:
    out = tmp_path / "p"
    region = write_square(tmp_path / "square.geojson", -1, -321, 401, 81)
    steps = [
        ("plan", "roads", str(roads), "-o", str(out)),
        ("plan", "grid", str(region), "-o", str(out), "--plan", "town", "--away-from-roads", "30"),
    ]
    for step in steps:
        done = cli(db_url, data_dir, *step, "--json")
        assert done.exit_code == 0, done.output
    report = json.loads(done.stdout)
    # 6 x 6 grid points on multiples of 80 m; the row on road A (y = 0) is within 30 m of
    # its points; B's column (x = 200) is 40 m from the nearest grid columns.
    assert (report["n_road_points"], report["n_grid_points"]) == (16, 30)
    first = (out / "points.csv").read_bytes(), (out / "points.geojson").read_bytes()
    grid = [p for p, rows in points(out / "points.csv").items() if rows[0]["source"] == "grid"]
    assert len(grid) == 30 and all(round(x) % 80 == 0 and round(y) % 80 == 0 for x, y in grid)
    assert not [p for p in grid if abs(p[1]) < 1]
    for step in steps:  # the same inputs again: the same plan, byte for byte
        assert cli(db_url, data_dir, *step).exit_code == 0
    assert ((out / "points.csv").read_bytes(), (out / "points.geojson").read_bytes()) == first


def write_pbf(path: Path, ways: list[tuple[dict[str, str], list[tuple[float, float]]]]) -> Path:
    """An OpenStreetMap extract written with pyosmium's own writer."""
    nodes, way_rows, next_id = [], [], 1
    for n, (tags, line) in enumerate(ways, 1):
        refs = []
        for x, y in line:
            lon, lat = lonlat(x, y)
            nodes.append(osmium.osm.mutable.Node(id=next_id, location=(lon, lat)))
            refs.append(next_id)
            next_id += 1
        way_rows.append(osmium.osm.mutable.Way(id=n, nodes=refs, tags=tags))
    writer = osmium.SimpleWriter(str(path))
    try:
        for node in nodes:
            writer.add_node(node)
        for way in way_rows:
            writer.add_way(way)
    finally:
        writer.close()
    return path


def test_an_osm_extract_gives_its_chosen_highway_classes(
    db_url: URL, data_dir: Path, tmp_path: Path
) -> None:
    pbf = write_pbf(
        tmp_path / "town.osm.pbf",
        [
            ({"highway": "residential"}, [(0, 0), (400, 0)]),  # 6 points
            ({"highway": "footway"}, [(0, 200), (400, 200)]),
            ({"building": "yes"}, [(0, 300), (20, 300), (20, 320), (0, 300)]),
        ],
    )
    out = tmp_path / "p"
    done = cli(db_url, data_dir, "plan", "roads", str(pbf), "-o", str(out), "--json")
    assert done.exit_code == 0, done.output
    assert json.loads(done.stdout)["n_road_points"] == 12  # both highways, not the building
    args = ("plan", "roads", str(pbf), "-o", str(out), "--highway", "residential", "--json")
    only = cli(db_url, data_dir, *args, "--headings", "4")
    assert only.exit_code == 0, only.output
    assert (json.loads(only.stdout)["n_road_points"], json.loads(only.stdout)["n_views"]) == (6, 24)


def test_bad_inputs_get_one_line_and_exit_2(db_url: URL, data_dir: Path, tmp_path: Path) -> None:
    out = str(tmp_path / "p")
    empty = tmp_path / "empty.geojson"
    empty.write_text("")
    broken = tmp_path / "broken.geojson"
    broken.write_text('{"type": "FeatureCollection", "features": [')
    only_points = tmp_path / "points.geojson"
    only_points.write_text(json.dumps({"type": "Point", "coordinates": [13.19, 55.7]}))
    flat = tmp_path / "flat.geojson"
    flat.write_text(
        json.dumps(
            {
                "type": "Polygon",
                "coordinates": [[lonlat(0, 0), lonlat(100, 0), lonlat(200, 0), lonlat(0, 0)]],
            }
        )
    )
    no_roads = write_pbf(tmp_path / "fields.osm.pbf", [({"landuse": "farmland"}, [(0, 0), (9, 9)])])
    roads = write_lines(tmp_path / "roads.geojson", T_JUNCTION)
    big = write_square(tmp_path / "big.geojson", 0, 0, 10_000, 10_000)
    cases = [
        (("roads", str(empty)), "is empty"),
        (("roads", str(broken)), "is not valid GeoJSON"),
        (("roads", str(only_points)), "has no LineString or MultiLineString"),
        (("roads", str(tmp_path / "missing.geojson")), "does not exist"),
        (("roads", str(no_roads)), "has no roads (highway=* ways)"),
        (("roads", str(roads), "--spacing", "0"), "--spacing must be more than 0"),
        (("roads", str(roads), "--spacing", "-5"), "--spacing must be more than 0"),
        (("roads", str(roads), "--max-points", "5"), "would make up to 12 points"),
        (("grid", str(flat)), "the region has zero area"),
        (("grid", str(roads)), "has no Polygon or MultiPolygon"),
        (("grid", str(big), "--max-points", "1000"), "would make about 15,625 grid points"),
        (("grid", str(big), "--plan", "nope"), None),  # a new plan: fine
    ]
    for args, expected in cases:
        done = cli(db_url, data_dir, "plan", *args, "-o", out)
        if expected is None:
            assert done.exit_code == 0, done.output
            continue
        assert done.exit_code == 2, (args, done.output)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0], (args, done.stderr)
        assert "Traceback" not in done.output


def test_the_python_api_makes_the_same_plan(
    db_url: URL, data_dir: Path, roads: Path, tmp_path: Path
) -> None:
    from geolocate.api import open_handle

    with open_handle(data_dir, db_url.render_as_string(hide_password=False)) as g:
        report = g.plan_roads(roads, tmp_path / "api", spacing_m=80.0)
    assert (report["plan"], report["n_road_points"], report["n_views"]) == ("town", 16, 192)
    assert (tmp_path / "api" / "points.csv").read_text().count("\n") == 1 + 192
