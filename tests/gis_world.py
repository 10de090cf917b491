"""A catalogue of two collections in two UTM zones, for the GIS layer tests.

Lund (zone 33): the real photos ingested, split into cells, indexed and evaluated with
its query photos. A synthetic town near Munich (zone 32): positions only (the smallest
synthetic city there is), split into cells, never indexed.
"""

import json
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest
from flow import cli, prepared
from photos import shared_data
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

MUNICH = (48.137, 11.575)
LAYERS = {  # layer -> its geometry as ogrinfo names it
    "gis.images": "Point",
    "gis.cells": "Polygon",
    "gis.cell_membership": "Point",
    "gis.query_results": "Line String",
    "gis.plan_points": "Point",
    "gis.coverage": "Polygon",
}


@dataclass(frozen=True)
class World:
    url: URL
    data: Path
    counts: dict[str, int]  # layer -> rows it must hold, counted from the tables


def build(engine: Engine, url: URL, data: Path) -> World:
    prepared(engine, url, data, "lund", n_max=6)
    evaluated = cli(url, data, "evaluate", "-c", "lund", "--queries", str(shared_data() / "lund"))
    assert evaluated.exit_code == 0, evaluated.output
    positions = data / "munich.csv"
    steps = [
        ["synth", "positions", str(positions), "--count", "240", "--seed", "3", "--origin",
         ",".join(map(str, MUNICH)), "--extent-km", "4", "-q"],
        ["ingest", str(positions), "-c", "munich", "--positions-only", "-q"],
        ["cells", "build", "-c", "munich", "--n-max", "40", "-q"],
    ]  # fmt: skip
    for step in steps:
        done = cli(url, data, *step)
        assert done.exit_code == 0, done.output
    with engine.connect() as conn:
        counts = {
            "gis.images": conn.execute(text("SELECT count(*) FROM images")).scalar_one(),
            "gis.cells": conn.execute(text("SELECT count(*) FROM cell_stats")).scalar_one(),
            "gis.cell_membership": conn.execute(
                text(
                    "SELECT count(*) FROM cell_members m JOIN cell_stats s ON s.cell_id = m.cell_id"
                )
            ).scalar_one(),
            "gis.query_results": conn.execute(
                text("SELECT count(*) FROM evaluation_queries")
            ).scalar_one(),
            "gis.plan_points": conn.execute(text("SELECT count(*) FROM plan_points")).scalar_one(),
            "gis.coverage": conn.execute(text("SELECT count(*) FROM coverage_gaps")).scalar_one(),
        }
        srids = set(conn.execute(text("SELECT srid FROM collections")).scalars())
    assert srids == {32632, 32633}
    assert counts["gis.query_results"] == 14 and counts["gis.cells"] > 10
    return World(url, data, counts)


def needs(tool: str) -> str:
    found = shutil.which(tool)
    if found is None:
        pytest.skip(f"{tool} not found: install gdal-bin (GDAL's command-line tools)")
    return found


def libpq_keywords(url: URL) -> str:
    """``dbname=... host=... port=... user=...``: the form GDAL's PG: driver documents."""
    parts = {
        "dbname": url.database,
        "host": url.host or url.query.get("host"),
        "port": url.port or url.query.get("port"),
        "user": url.username,
        "password": url.password,
    }
    return " ".join(f"{k}={v}" for k, v in parts.items() if v)


@dataclass(frozen=True)
class LayerInfo:
    geometry: str
    count: int
    epsg: int | None


def ogrinfo(source: str, layer: str) -> LayerInfo:
    """A layer's geometry type, feature count and CRS as ``ogrinfo -so`` reports them."""
    done = subprocess.run(
        [needs("ogrinfo"), "-ro", "-so", source, layer], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    out = done.stdout
    geometry = re.search(r"^Geometry: (.+)$", out, re.M)
    count = re.search(r"^Feature Count: (\d+)$", out, re.M)
    srs = out.split("Layer SRS WKT:", 1)[-1].split("Data axis", 1)[0]
    ids = re.findall(r'ID\["EPSG",(\d+)\]', srs)
    assert geometry and count, out
    return LayerInfo(geometry.group(1), int(count.group(1)), int(ids[-1]) if ids else None)


def layer_names(source: str) -> list[str]:
    done = subprocess.run(
        [needs("ogrinfo"), "-ro", "-q", source], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    return re.findall(r"^\d+: (\S+)", done.stdout, re.M)


def features(geojson_text: str) -> list[dict]:  # type: ignore[type-arg]
    collection = json.loads(geojson_text)
    assert collection["type"] == "FeatureCollection"
    return list(collection["features"])
