"""`geolocate ogc`: the gis layers as OGC API - Features, read by GDAL's OAPIF driver.

Every server here listens on 127.0.0.1 only, gets a bounded number of requests and is
stopped by the test (SIGINT, as Ctrl-C).
"""

import asyncio
import json
import math
import re
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import asyncpg
import pytest
import uvicorn
from fastapi import FastAPI
from flow import cli, runner
from gis_world import LAYERS, MUNICH, needs, ogrinfo
from pgtools import short_tmpdir
from sqlalchemy import text
from sqlalchemy.engine import URL

from geolocate.cli import app as cli_app
from geolocate.database import make_engine
from geolocate.gis.ogc import ogc_app

LUND = (55.7047, 13.1910)
STARTUP_S = 90.0  # the embedded default runs initdb and the migrations first


@pytest.fixture(scope="module")
def catalogue(module_db_url: URL) -> Iterator[tuple[URL, dict[str, int]]]:
    """Two collections of positions in UTM zones 33 and 32, split into cells."""
    data = short_tmpdir("glo-")
    for name, origin in (("lund", LUND), ("munich", MUNICH)):
        csv = data / f"{name}.csv"
        steps = [
            ["synth", "positions", str(csv), "--count", "180", "--seed", "1", "--origin",
             ",".join(map(str, origin)), "--extent-km", "3", "-q"],
            ["ingest", str(csv), "-c", name, "--positions-only", "-q"],
            ["cells", "build", "-c", name, "--n-max", "30", "-q"],
        ]  # fmt: skip
        for step in steps:
            done = cli(module_db_url, data, *step)
            assert done.exit_code == 0, done.output
    engine = make_engine(module_db_url)
    with engine.connect() as conn:
        cells = dict(
            conn.execute(text("SELECT collection, count(*) FROM cell_stats GROUP BY 1")).all()
        )
    engine.dispose()
    assert min(cells.values()) > 3
    yield module_db_url, cells
    shutil.rmtree(data, ignore_errors=True)


@contextmanager
def ogc_server(*args: str) -> Iterator[str]:
    """`geolocate [args] ogc --port 0`: yields its base URL once it answers."""
    script = Path(sys.executable).with_name("geolocate")
    proc = subprocess.Popen(
        [str(script), *args, "ogc", "--port", "0"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    try:
        ready, _, _ = select.select([proc.stderr], [], [], STARTUP_S)
        line = proc.stderr.readline() if ready else ""
        found = re.search(r"OGC API - Features on (http://127\.0\.0\.1:\d+/)", line)
        assert found, f"no start line: {line!r}"
        base = found.group(1)
        deadline = time.monotonic() + 30
        while True:
            try:
                get(base + "collections?f=json")
                break
            except OSError:
                assert time.monotonic() < deadline and proc.poll() is None, "it never answered"
                time.sleep(0.2)
        yield base
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            # 130: stopped by Ctrl-C, as the shell reports it; quietly
            assert proc.wait(timeout=30) == 130
            assert "Traceback" not in proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def get(url: str) -> tuple[str, bytes]:
    with urllib.request.urlopen(url, timeout=30) as response:
        return str(response.headers.get("content-type")), response.read()


def get_json(url: str) -> dict:  # type: ignore[type-arg]
    return dict(json.loads(get(url)[1]))


def url_arg(url: URL) -> str:
    return url.render_as_string(hide_password=False)


def test_gdal_lists_the_layers_and_copies_every_cell(
    catalogue: tuple[URL, dict[str, int]], tmp_path: Path
) -> None:
    url, cells = catalogue
    with ogc_server("--database-url", url_arg(url)) as base:
        listed = subprocess.run(
            [needs("ogrinfo"), "-ro", "-q", f"OAPIF:{base}"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert listed.returncode == 0, listed.stderr
        assert set(re.findall(r"^\d+: (\S+)", listed.stdout, re.M)) == set(LAYERS)
        gpkg = tmp_path / "cells.gpkg"
        # A page smaller than the layer: GDAL follows the `next` links to the last cell.
        copied = subprocess.run(
            [needs("ogr2ogr"), "-f", "GPKG", str(gpkg), f"OAPIF:{base}", "gis.cells",
             "-oo", "PAGE_SIZE=7"],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert copied.returncode == 0, copied.stderr
    info = ogrinfo(str(gpkg), "gis.cells")
    assert (info.geometry, info.epsg, info.count) == ("Polygon", 4326, sum(cells.values()))
    summed = subprocess.run(
        [needs("ogrinfo"), "-ro", "-q", str(gpkg), "-sql",
         'SELECT collection, count(*) AS n FROM "gis.cells" GROUP BY collection'],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    found = dict(
        re.findall(r"collection \(String\) = (\w+)\s+n \(Integer\) = (\d+)", summed.stdout)
    )
    assert {k: int(v) for k, v in found.items()} == cells, summed.stdout


def test_items_filter_by_property_and_bbox_and_cells_come_as_tiles(
    catalogue: tuple[URL, dict[str, int]],
) -> None:
    url, cells = catalogue
    with ogc_server("--database-url", url_arg(url)) as base:
        items = base + "collections/gis.cells/items?f=geojson"
        munich = get_json(items + "&collection=munich&limit=1000")
        assert munich["numberMatched"] == cells["munich"] == len(munich["features"])
        lat, lon = LUND
        boxed = get_json(items + f"&bbox={lon - 0.2},{lat - 0.2},{lon + 0.2},{lat + 0.2}")
        assert boxed["numberMatched"] == cells["lund"]
        assert {f["properties"]["collection"] for f in boxed["features"]} == {"lund"}
        paged = get_json(items + "&limit=2")
        assert len(paged["features"]) == 2 and any(ln["rel"] == "next" for ln in paged["links"])

        z = 10
        x, y = tile_of(*MUNICH, z)
        kind, body = get(base + f"collections/gis.cells/tiles/WebMercatorQuad/{z}/{x}/{y}")
    assert kind == "application/vnd.mapbox-vector-tile" and len(body) > 100


def tile_of(lat: float, lon: float, z: int) -> tuple[int, int]:
    n = 2**z
    y = (1 - math.asinh(math.tan(math.radians(lat))) / math.pi) / 2 * n
    return int((lon + 180) / 360 * n), int(y)


def test_the_server_reads_as_geolocate_reader(catalogue: tuple[URL, dict[str, int]]) -> None:
    url, _ = catalogue
    # The test cluster has no TCP port: a socket folder given as host= must win over the
    # URL's localhost, as libpq has it (asyncpg's URL parser would try TCP).
    assert url.query["host"].startswith("/")
    app = ogc_app(url.set(host="localhost"))

    async def probe() -> tuple[str, str]:
        async with app.router.lifespan_context(app), app.state.pool.acquire() as conn:
            user = await conn.fetchval("SELECT current_user")
            try:
                await conn.fetchval("SELECT count(*) FROM images")
                denied = "no"
            except asyncpg.InsufficientPrivilegeError as exc:
                denied = str(exc)
            return str(user), denied

    user, denied = asyncio.run(probe())
    assert user == "geolocate_reader" and "permission denied for table images" in denied


def test_mounted_under_another_app_it_serves_below_its_path(
    catalogue: tuple[URL, dict[str, int]],
) -> None:
    url, _ = catalogue
    ogc = ogc_app(url, mounted_at="/ogc")
    parent = FastAPI(lifespan=lambda _app: ogc.router.lifespan_context(ogc))
    parent.mount("/ogc", ogc)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(parent, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 30
        while not server.started:
            assert time.monotonic() < deadline and thread.is_alive(), "it never started"
            time.sleep(0.05)
        listed = get_json(f"http://127.0.0.1:{port}/ogc/collections?f=json")
        items = listed["collections"][0]["links"][1]["href"]
        assert items.startswith(f"http://127.0.0.1:{port}/ogc/collections/gis.")
        page = get_json(items + "?f=geojson")
    finally:
        server.should_exit = True
        thread.join(timeout=30)
        sock.close()
    assert not thread.is_alive()
    assert {c["id"] for c in listed["collections"]} == set(LAYERS)
    assert listed["links"][0]["href"] == f"http://127.0.0.1:{port}/ogc/collections"
    assert page["type"] == "FeatureCollection"  # the link it gave leads to its items


def test_on_the_embedded_default_it_serves_the_empty_layers(data_dir: Path) -> None:
    with ogc_server("--data-dir", str(data_dir)) as base:
        listed = get_json(base + "collections?f=json")
        cells = get_json(base + "collections/gis.cells/items?f=geojson")
    assert {c["id"] for c in listed["collections"]} == set(LAYERS)
    assert cells["numberMatched"] == 0 and cells["features"] == []


def test_a_busy_port_is_one_line(catalogue: tuple[URL, dict[str, int]]) -> None:
    url, _ = catalogue
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        result = runner.invoke(
            cli_app, ["--database-url", url_arg(url), "ogc", "--port", str(port)]
        )
    assert result.exit_code == 2  # a configuration error, as for any bad setting
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and f"cannot listen on 127.0.0.1:{port}" in lines[0], result.output
