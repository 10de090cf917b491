"""`geolocate cells` on the command line: bad input, stats, plots and export."""

import itertools
import json
import math
from pathlib import Path

import pytest
from cells_helpers import add_collection, add_positions, clustered, uniform_disc
from sqlalchemy import Engine
from sqlalchemy.engine import URL
from typer.testing import CliRunner

from geolocate.cli import app

runner = CliRunner()


def cells(url: URL, *args: str) -> "object":
    return runner.invoke(
        app, ["--database-url", url.render_as_string(hide_password=False), "cells", *args]
    )


def one_line_error(result: object, code: int, *fragments: str) -> None:
    assert result.exit_code == code, result.output  # type: ignore[attr-defined]
    lines = result.output.strip().splitlines()  # type: ignore[attr-defined]
    assert len(lines) == 1, result.output  # type: ignore[attr-defined]
    assert lines[0].startswith("error:") and "Traceback" not in lines[0]
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.mark.parametrize(
    ("args", "code", "fragments"),
    [
        (
            ["build", "-c", "nowhere"],
            1,
            ["collection 'nowhere' does not exist", "known: empty, full"],
        ),
        (["build", "-c", "empty"], 1, ["collection 'empty' has no images"]),
        (["build", "-c", "full", "--n-max", "0"], 2, ["--n-max must be at least 1"]),
        (["build", "-c", "full", "--n-max", "-5"], 2, ["--n-max must be at least 1"]),
        (["build", "-c", "full", "--scheme", "fixed", "--radius", "0"], 2, ["--radius must be"]),
        (["build", "-c", "full", "--scheme", "fixed", "--radius", "-3"], 2, ["--radius must be"]),
        (
            ["build", "-c", "full", "--scheme", "fixed"],
            2,
            ["--radius is needed by the fixed scheme"],
        ),
        (
            ["build", "-c", "full", "--scheme", "fixed", "--radius", "10", "--spacing", "50"],
            2,
            ["--spacing is wider", "would leave gaps"],
        ),
        (["build", "-c", "full", "--scheme", "grid"], 2, ["'grid' is not one of 'dynamic'"]),
        (["build", "-c", "full", "--min-radius", "0"], 2, ["--min-radius must be"]),
        (["build", "-c", "full", "--count", "features"], 1, ["has features yet"]),
        (
            ["update", "-c", "full"],
            1,
            ["has no cells yet: run `geolocate cells build -c full` first"],
        ),
        (["update", "-c", "nowhere"], 1, ["does not exist"]),
        (["stats"], 2, ["--collection must be given: the catalogue holds 2 (empty, full)"]),
        (["stats", "-c", "full"], 1, ["has no cells yet: run `geolocate cells build -c full`"]),
        (["export", "-c", "full", "--format", "shp"], 2, ["'shp' is not one of 'geojson'"]),
    ],
)
def test_bad_input_is_one_line(
    engine: Engine, db_url: URL, args: list[str], code: int, fragments: list[str]
) -> None:
    col = add_collection(engine, "full")
    add_collection(engine, "empty")
    add_positions(engine, col, *clustered(300, seed=1))
    one_line_error(cells(db_url, *args), code, *fragments)


def test_build_stats_plot_and_export(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    col = add_collection(engine, "disc")
    add_positions(engine, col, *uniform_disc(2000, 5000.0))
    built = cells(db_url, "build", "-c", "disc", "--n-max", "1000", "--min-radius", "1", "--json")
    assert built.exit_code == 0, built.output
    report = json.loads(built.stdout)
    assert report["n_cells"] == 4 and report["version"] == 1

    result = cells(db_url, "stats", "--json", "-o", str(tmp_path / "plots"))
    assert result.exit_code == 0, result.output
    stats = json.loads(result.stdout)
    assert stats["n_cells"] == 4
    assert stats["rho"] == pytest.approx(2 * math.pi / (math.pi + 2), rel=1e-9)
    assert stats["radius_m"]["min"] == stats["radius_m"]["max"]
    assert sum(stats["size_histogram"]["counts"]) == 4
    for name in ("cell_sizes.png", "cell_map.png"):
        png = tmp_path / "plots" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000

    text = cells(db_url, "stats")
    assert text.exit_code == 0 and "rho = 1.2220" in text.output
    # The size histogram has a header and whole-number bins, none printed twice.
    lines = text.output.splitlines()
    header = next(i for i, line in enumerate(lines) if line.split() == HEADER)
    spans = [line[:21].strip() for line in lines[header + 1 :] if not line.startswith("overlap")]
    assert spans and len(spans) == len(set(spans)) and all(s[0].isdigit() for s in spans)

    geojson = cells(db_url, "export", "--format", "geojson", "-o", str(tmp_path / "c.geojson"))
    assert geojson.exit_code == 0, geojson.output
    fc = json.loads((tmp_path / "c.geojson").read_text())
    assert_rfc7946(fc, lon=(14, 16), lat=(55, 57))
    assert fc["type"] == "FeatureCollection" and len(fc["features"]) == 4
    feature = fc["features"][0]
    assert feature["geometry"]["type"] == "Polygon"
    lon, lat = feature["geometry"]["coordinates"][0][0]
    assert 14 < lon < 16 and 55 < lat < 57
    assert {"cell_id", "radius_m", "n_images", "depth", "orientation"} <= set(feature["properties"])

    records = json.loads(cells(db_url, "export", "--format", "json").stdout)
    assert len(records) == 4 and records[0]["srid"] == 32633
    assert records[0]["radius_m"] == pytest.approx(stats["radius_m"]["min"])


HEADER = ["images", "per", "cell", "cells"]


def assert_rfc7946(fc: dict, lon: tuple[float, float], lat: tuple[float, float]) -> None:  # type: ignore[type-arg]
    """What a validator checks of polygons (RFC 7946 3.1.6, 4): closed linear rings of at
    least four positions, exterior rings counter-clockwise (positive signed area in lon/lat),
    [longitude, latitude] order, no ``crs`` member anywhere."""
    assert fc["type"] == "FeatureCollection" and "crs" not in fc
    for feature in fc["features"]:
        assert feature["type"] == "Feature" and "crs" not in feature
        geometry = feature["geometry"]
        assert geometry["type"] == "Polygon" and "crs" not in geometry
        exterior, *holes = geometry["coordinates"]
        assert holes == []
        assert len(exterior) >= 4 and exterior[0] == exterior[-1]  # closed
        assert all(len(p) == 2 for p in exterior)
        xs, ys = [p[0] for p in exterior], [p[1] for p in exterior]
        assert all(lon[0] < x < lon[1] for x in xs) and all(lat[0] < y < lat[1] for y in ys)
        area = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in itertools.pairwise(exterior))
        assert area > 0, "exterior ring must be counter-clockwise"


def test_size_histogram_bins_are_whole_numbers() -> None:
    import numpy as np

    from geolocate.cells.stats import histogram_lines, size_histogram

    few = size_histogram(np.array([3, 3, 4, 5, 5, 5]))
    assert few == {"edges": [3, 4, 5, 6], "counts": [2, 1, 3]}
    lines = histogram_lines(few)
    assert lines[0].split() == HEADER
    assert [line.split()[:2] for line in lines[1:]] == [["3", "2"], ["4", "1"], ["5", "3"]]
    wide = size_histogram(np.array([1, 2, 50, 95, 96]))
    assert wide["edges"][0] == 1 and wide["edges"][-1] > 96 and sum(wide["counts"]) == 5
    assert len(set(np.diff(wide["edges"]))) == 1  # equal, whole-number widths
    spans = [line[:21].strip() for line in histogram_lines(wide)[1:]]
    assert spans[0] == "1 .. 10" and len(set(spans)) == len(spans)


def test_update_and_fixed_from_the_cli(engine: Engine, db_url: URL) -> None:
    col = add_collection(engine, "c")
    add_positions(engine, col, *clustered(500, seed=2))
    assert cells(db_url, "build", "-c", "c", "--scheme", "fixed", "--radius", "3000").exit_code == 0
    add_positions(engine, col, *clustered(20, seed=3), prefix="n")
    result = cells(db_url, "update", "-c", "c")
    assert result.exit_code == 0, result.output
    assert "version 2" in result.output and "rebuild the indexes of cells" in result.output


@pytest.mark.parametrize(("n", "min_radius"), [(1, None), (3, None), (3, "40")])
def test_images_sharing_one_position_make_one_cell_of_the_minimum_radius(
    engine: Engine, db_url: URL, n: int, min_radius: str | None
) -> None:
    """The probe: Lund's 27.jpg and 29.jpg share a GPS fix; with every image in one place
    the root circle had radius 0 and `cells build` died on ck_cells_radius_positive."""
    col = add_collection(engine, "one-fix")
    add_positions(engine, col, [500_100.0] * n, [6_200_100.0] * n)
    extra = ["--min-radius", min_radius] if min_radius else []
    built = cells(db_url, "build", "-c", "one-fix", "--n-max", "2", "--json", *extra)
    assert built.exit_code == 0, built.output
    report = json.loads(built.stdout)
    radius = float(min_radius or 25)  # the default minimum radius
    assert report["n_cells"] == 1
    assert report["min_radius_m"] == report["max_radius_m"] == pytest.approx(radius)
    records = json.loads(cells(db_url, "export", "--format", "json").stdout)
    assert [r["n_images"] for r in records] == [n]
