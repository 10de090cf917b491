"""`geolocate coverage` on Lund: its db photos against its queries and a region around it."""

import csv
import json
from pathlib import Path

import pytest
from flow import cli
from photos import shared_data
from pyproj import Transformer
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

TO_UTM = Transformer.from_crs(4326, 32633, always_xy=True)
TO_LONLAT = Transformer.from_crs(32633, 4326, always_xy=True)


def lonlat(x: float, y: float) -> list[float]:
    return list(TO_LONLAT.transform(x, y))


@pytest.fixture
def lund(db_url: URL, data_dir: Path, tmp_path: Path) -> dict[str, Path]:
    """Lund's db photos registered by position; its queries plus two far off the street."""
    manifest = shared_data() / "lund" / "manifest.csv"
    done = cli(db_url, data_dir, "ingest", str(manifest), "-c", "lund", "--positions-only")
    assert done.exit_code == 0, done.output
    with manifest.open() as f:
        rows = [r for r in csv.DictReader(f) if r["role"] == "query"]
    x, y = TO_UTM.transform(float(rows[0]["lon"]), float(rows[0]["lat"]))
    off = [lonlat(x, y + 250), lonlat(x - 220, y - 150)]  # a park, a backyard: no photo near
    queries = tmp_path / "queries.csv"
    with queries.open("w") as f:
        f.write("path,lat,lon,role\n")
        for r in rows:
            f.write(f"{r['path']},{r['lat']},{r['lon']},query\n")
        for n, (lon, lat) in enumerate(off):
            f.write(f"off{n}.jpg,{lat},{lon},query\n")
    ring = [
        lonlat(x + dx, y + dy)
        for dx, dy in [(-300, -300), (300, -300), (300, 300), (-300, 300), (-300, -300)]
    ]
    region = tmp_path / "region.geojson"
    region.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    return {"queries": queries, "region": region, "origin": Path(f"{x},{y}")}


def test_off_street_queries_and_most_of_the_region_are_uncovered(
    db_url: URL, data_dir: Path, lund: dict[str, Path], tmp_path: Path, engine: Engine
) -> None:
    out = tmp_path / "cov"
    args = ("--queries", str(lund["queries"]), "--region", str(lund["region"]), "-o", str(out))
    done = cli(db_url, data_dir, "coverage", "-c", "lund", *args, "--json")
    assert done.exit_code == 0, done.output
    report = json.loads(done.stdout)
    q = report["queries"]
    # Every Lund query has a db photo within 30 m; the two off the street have none.
    assert (q["n"], q["n_within"]) == (16, 14)
    far = [p["distance_m"] for p in q["per_query"][-2:]]
    assert all(80 < d < 300 for d in far), far
    assert all(p["distance_m"] <= 30 for p in q["per_query"][:-2])
    area = report["area"]
    assert 3600 <= area["n_cells"] <= 61 * 61  # 10 m cells touching a 600 m square
    assert 0.8 < area["uncovered_share"] < 0.99  # one short street in 36 ha
    assert area["uncovered_m2"] == pytest.approx(area["uncovered_m2_grid"], rel=0.1)
    best = area["capture_next"][0]
    assert best["gain_m2"] >= 0.9 * 3.14159 * 50**2  # a lattice point far from the street
    with engine.connect() as conn:  # the off-street queries lie in an uncovered polygon
        inside = conn.execute(
            text(
                "SELECT count(*) FROM json_array_elements(CAST(:fc AS json) -> 'features') f "
                "JOIN unnest(CAST(:lat AS float8[]), CAST(:lon AS float8[])) AS q(lat, lon) "
                "ON ST_Contains(ST_GeomFromGeoJSON(f -> 'geometry'), "
                "ST_SetSRID(ST_MakePoint(q.lon, q.lat), 4326))"
            ),
            {
                "fc": (out / "uncovered.geojson").read_text(),
                "lat": [p["lat"] for p in q["per_query"]],
                "lon": [p["lon"] for p in q["per_query"]],
            },
        ).scalar_one()
        layer = conn.execute(
            text("SELECT count(*), sum(area_m2), min(rank) FROM gis.coverage")
        ).one()
    assert inside == 2
    assert layer[0] == area["n_uncovered_polygons"] and layer[2] == 1
    assert layer[1] == pytest.approx(area["uncovered_m2"])
    for name in ("distances.csv", "distances.png", "coverage.png", "capture-next.csv"):
        assert (out / name).stat().st_size > 0
    with (out / "capture-next.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 20


def test_a_plan_ranks_its_points_by_the_uncovered_area_they_would_see(
    db_url: URL, data_dir: Path, lund: dict[str, Path], tmp_path: Path
) -> None:
    made = cli(
        db_url,
        data_dir,
        "plan",
        "grid",
        str(lund["region"]),
        "-o",
        str(tmp_path / "p"),
        "--plan",
        "lund-grid",
        "--spacing",
        "100",
    )
    assert made.exit_code == 0, made.output
    done = cli(db_url, data_dir, "coverage", "-c", "lund", "--plan", "lund-grid", "--json")
    assert done.exit_code == 0, done.output
    ranked = json.loads(done.stdout)["area"]["capture_next"]
    assert len(ranked) == 20 and all(n["source"] == "grid" for n in ranked)
    gains = [n["gain_m2"] for n in ranked]
    assert gains == sorted(gains, reverse=True) and gains[0] > 0


def test_bad_coverage_requests_get_one_line_and_exit_2(
    db_url: URL, data_dir: Path, lund: dict[str, Path], tmp_path: Path
) -> None:
    flat = tmp_path / "flat.geojson"
    x, y = (float(v) for v in str(lund["origin"]).split(","))
    line = [lonlat(x, y), lonlat(x + 100, y), lonlat(x + 200, y), lonlat(x, y)]
    flat.write_text(json.dumps({"type": "Polygon", "coordinates": [line]}))
    cases = [
        ((), "nothing to measure"),
        (("--region", str(lund["region"]), "--plan", "x"), "not both"),
        (("--plan", "nope"), "no capture plan named 'nope'"),
        (("--region", str(flat)), "the region has zero area"),
        (("--queries", str(lund["queries"]), "--within", "0"), "--within must be more than 0"),
    ]
    for args, expected in cases:
        done = cli(db_url, data_dir, "coverage", "-c", "lund", *args)
        assert done.exit_code == 2, (args, done.output)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0], (args, done.stderr)


def test_photos_taken_at_a_plan_show_fig_2_per_source(
    db_url: URL, data_dir: Path, lund: dict[str, Path], tmp_path: Path
) -> None:
    """A database photographed at a road + grid plan: the street's queries are covered by
    the road photos, the two off the street only by the grid (the paper's Fig. 2 a-c)."""
    with (shared_data() / "lund" / "manifest.csv").open() as f:
        db = [r for r in csv.DictReader(f) if r["role"] == "db"]
    street = tmp_path / "street.geojson"
    line = [[float(r["lon"]), float(r["lat"])] for r in (db[0], db[-1])]
    street.write_text(json.dumps({"type": "LineString", "coordinates": line}))
    out = tmp_path / "plan"
    steps = [
        ("plan", "roads", str(street), "-o", str(out), "--spacing", "40"),
        (
            "plan",
            "grid",
            str(lund["region"]),
            "-o",
            str(out),
            "--plan",
            "street",
            "--spacing",
            "60",
        ),
    ]
    for step in steps:
        done = cli(db_url, data_dir, *step)
        assert done.exit_code == 0, done.output
    photos = tmp_path / "photos.csv"  # one photo per planned view, by position only
    with (out / "points.csv").open() as f, photos.open("w") as w:
        w.write("path,lat,lon,heading,role\n")
        for n, r in enumerate(csv.DictReader(f)):
            w.write(f"v{n}.jpg,{r['lat']},{r['lon']},{r['heading_deg']},db\n")
    done = cli(db_url, data_dir, "ingest", str(photos), "-c", "planned", "--positions-only")
    assert done.exit_code == 0, done.output
    args = ("--queries", str(lund["queries"]), "--plan", "street", "-o", str(tmp_path / "c"))
    done = cli(db_url, data_dir, "coverage", "-c", "planned", *args, "--json")
    assert done.exit_code == 0, done.output
    by_source = json.loads(done.stdout)["queries"]["by_source"]
    assert by_source["road"]["n_within"] == 14
    assert by_source["both"]["n_within"] == 16
    assert by_source["grid"]["n_within"] >= 2
    assert (tmp_path / "c" / "distances.png").stat().st_size > 0
