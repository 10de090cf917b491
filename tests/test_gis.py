"""The gis layers as a GIS client sees them: GDAL on PostGIS, the reader role, drift."""

import json
import shutil
import subprocess
import uuid
from collections.abc import Iterator
from pathlib import Path

import psycopg
import pytest
from gis_world import (
    LAYERS,
    MUNICH,
    World,
    build,
    layer_names,
    libpq_keywords,
    needs,
    ogrinfo,
)
from pgtools import short_tmpdir
from pyproj import Geod
from sqlalchemy import text
from sqlalchemy.engine import URL

from geolocate import schema
from geolocate.database import make_engine

READER = "geolocate_reader"


@pytest.fixture(scope="module")
def world(module_db_url: URL) -> Iterator[World]:
    data = short_tmpdir("glg-")
    engine = make_engine(module_db_url)
    try:
        yield build(engine, module_db_url, data)
    finally:
        engine.dispose()
        shutil.rmtree(data, ignore_errors=True)


def test_gdal_lists_every_layer_typed_in_epsg_4326_with_all_its_features(world: World) -> None:
    source = "PG:" + libpq_keywords(world.url)
    assert set(LAYERS) <= set(layer_names(source))
    for layer, geometry in LAYERS.items():
        info = ogrinfo(source, layer)
        assert (info.geometry, info.epsg, info.count) == (geometry, 4326, world.counts[layer]), (
            layer
        )
    with psycopg.connect(world.url.set(drivername="postgresql").render_as_string(False)) as conn:
        registered = conn.execute(
            "SELECT f_table_name, type, srid FROM geometry_columns "
            "WHERE f_table_schema = 'gis' ORDER BY 1"
        ).fetchall()
    assert registered == [
        ("cell_membership", "POINT", 4326),
        ("cells", "POLYGON", 4326),
        ("coverage", "POLYGON", 4326),
        ("images", "POINT", 4326),
        ("plan_points", "POINT", 4326),
        ("query_results", "LINESTRING", 4326),
    ]


def test_cells_of_both_zones_are_circles_on_the_ground(world: World) -> None:
    geod = Geod(ellps="WGS84")
    url = world.url.set(drivername="postgresql").render_as_string(False)
    with psycopg.connect(url) as conn:
        rows = conn.execute(
            "SELECT collection, srid, lon, lat, radius_m, ST_AsGeoJSON(geom) FROM gis.cells"
        ).fetchall()
        unique = conn.execute(
            "SELECT (SELECT count(DISTINCT id) = count(*) FROM gis.cells), "
            "(SELECT count(DISTINCT id) = count(*) FROM gis.cell_membership), "
            "(SELECT count(DISTINCT id) = count(*) FROM gis.query_results)"
        ).fetchone()
    assert unique == (True, True, True)  # the feature ids
    assert {(r[0], r[1]) for r in rows} == {("lund", 32633), ("munich", 32632)}
    for _name, _srid, lon, lat, radius, geometry in rows:
        ring = json.loads(geometry)["coordinates"][0]
        assert len(ring) == 65 and ring[0] == ring[-1]  # 16 segments a quarter, closed
        _, _, dist = geod.inv([lon] * len(ring), [lat] * len(ring), *zip(*ring, strict=True))
        # UTM's scale factor within a zone: 0.9996 at the central meridian, ~1.0004 at the edge
        assert all(abs(d / radius - 1) < 1.5e-3 for d in dist), (radius, min(dist), max(dist))
    munich = [(r[2], r[3]) for r in rows if r[0] == "munich"]
    assert all(abs(lat - MUNICH[0]) < 0.1 and abs(lon - MUNICH[1]) < 0.1 for lon, lat in munich)


def test_query_results_run_from_truth_to_estimate(world: World) -> None:
    url = world.url.set(drivername="postgresql").render_as_string(False)
    with psycopg.connect(url) as conn:
        rows = conn.execute(
            "SELECT r.error_m, r.right_rank, r.within_m, ST_AsGeoJSON(r.geom), q.truth_lon, "
            "q.truth_lat, q.est_lon, q.est_lat, q.results FROM gis.query_results r "
            "JOIN evaluation_queries q ON q.run_id = r.run_id AND q.ordinal = r.ordinal"
        ).fetchall()
    geod = Geod(ellps="WGS84")
    answered = 0
    for error_m, right_rank, within_m, geometry, tlon, tlat, elon, elat, results in rows:
        right = [h["rank"] for h in results if h["distance_m"] <= within_m]
        assert right_rank == (min(right) if right else None)
        if elon is None:
            assert geometry is None
            continue
        answered += 1
        start, end = json.loads(geometry)["coordinates"]
        assert start == pytest.approx([tlon, tlat]) and end == pytest.approx([elon, elat])
        assert geod.inv(*start, *end)[2] == pytest.approx(error_m, abs=0.05)
    assert answered > 0


def test_the_reader_role_reads_the_layers_and_nothing_else(world: World) -> None:
    """As the README says: a login role in geolocate_reader, here used by GDAL."""
    alice = "gis_user_" + uuid.uuid4().hex[:8]
    url = world.url.set(drivername="postgresql").render_as_string(False)
    with psycopg.connect(url, autocommit=True) as conn:
        assert conn.execute(
            "SELECT rolcanlogin FROM pg_roles WHERE rolname = %s", (READER,)
        ).fetchone() == (False,)
        conn.execute(f"CREATE ROLE {alice} LOGIN IN ROLE {READER}")
    try:
        as_alice = world.url.set(username=alice)
        source = "PG:" + libpq_keywords(as_alice)
        names = layer_names(source + " schemas=gis")  # GDAL's listing ignores privileges
        assert sorted(names) == sorted(name.split(".")[1] for name in LAYERS)
        assert ogrinfo(source, "gis.cells").count == world.counts["gis.cells"]
        denied = subprocess.run(
            [needs("ogrinfo"), "-ro", "-so", source, "images"], capture_output=True, text=True
        )
        assert "permission denied for table images" in denied.stderr
        with psycopg.connect(as_alice.set(drivername="postgresql").render_as_string(False)) as c:
            with pytest.raises(psycopg.errors.InsufficientPrivilege, match="images"):
                c.execute("SELECT source_path FROM images LIMIT 1")
            c.rollback()
            with pytest.raises(psycopg.errors.InsufficientPrivilege, match="schema gis"):
                c.execute("CREATE VIEW gis.mine AS SELECT 1")
    finally:
        with psycopg.connect(url, autocommit=True) as conn:
            conn.execute(f"DROP ROLE {alice}")


def test_no_file_path_reaches_a_layer(world: World) -> None:
    url = world.url.set(drivername="postgresql").render_as_string(False)
    with psycopg.connect(url) as conn:
        columns = conn.execute(
            "SELECT table_name, column_name FROM information_schema.columns "
            "WHERE table_schema = 'gis'"
        ).fetchall()
        values = conn.execute("SELECT row_to_json(i)::text FROM gis.images i").fetchall()
    assert not [c for c in columns if "path" in c[1] or c[1] in ("photo", "source")]
    assert not [v for (v,) in values if ".jpg" in v or str(world.data) in v]


def test_a_revoked_grant_is_drift_and_upgrade_restores_it(db_url: URL) -> None:
    engine = make_engine(db_url)
    try:
        with engine.begin() as conn:
            conn.execute(text(f"REVOKE SELECT ON gis.cells FROM {READER}"))
        problems = schema.check(engine)
        assert len(problems) == 1 and "view gis.cells differs" in problems[0], problems
        schema.upgrade(engine)
        assert schema.check(engine) == []
        with engine.connect() as conn:
            assert conn.execute(
                text(f"SELECT has_table_privilege('{READER}', 'gis.cells', 'SELECT')")
            ).scalar_one()
    finally:
        engine.dispose()


def test_a_dropped_layer_is_drift(db_url: URL) -> None:
    engine = make_engine(db_url)
    try:
        with engine.begin() as conn:
            conn.execute(text("DROP VIEW gis.query_results"))
        problems = schema.check(engine)
        assert problems == [
            "db/950_gis.sql: view gis.query_results is missing: run `geolocate db upgrade` "
            "to re-apply it"
        ]
    finally:
        engine.dispose()


def test_reapplying_the_files_with_the_role_already_there_is_harmless(db_url: URL) -> None:
    """The role is the cluster's: every test database is a clone that finds it made."""
    engine = make_engine(db_url)
    try:
        with engine.begin() as conn:
            assert schema.apply_sql_files(conn) == []
        assert schema.check(engine) == []
    finally:
        engine.dispose()


def test_export_and_the_layer_draw_the_same_polygons(world: World, tmp_path: Path) -> None:
    from flow import cli

    out = tmp_path / "lund.geojson"
    done = cli(world.url, world.data, "cells", "export", "-c", "lund", "-o", str(out))
    assert done.exit_code == 0, done.output
    exported = {
        f["properties"]["cell_id"]: f["geometry"]["coordinates"]
        for f in json.loads(out.read_text())["features"]
    }
    url = world.url.set(drivername="postgresql").render_as_string(False)
    with psycopg.connect(url) as conn:
        drawn = dict(
            conn.execute(
                "SELECT id, ST_AsGeoJSON(geom, 7)::json -> 'coordinates' FROM gis.cells "
                "WHERE collection = 'lund'"
            ).fetchall()
        )
    assert exported == drawn and len(drawn) > 0


def test_a_box_on_the_cells_layer_is_answered_by_its_index(db_url: URL) -> None:
    """The view's polygon and the index's expression must stay the same (the model's
    GIS_POLYGON): else every bbox or tile request transforms every circle."""
    engine = make_engine(db_url)
    try:
        with engine.begin() as conn:
            conn.execute(text("SET LOCAL enable_seqscan = off"))
            plan = "\n".join(
                conn.execute(
                    text(
                        "EXPLAIN SELECT id FROM gis.cells WHERE "
                        "ST_Intersects(geom, ST_MakeEnvelope(13.19, 55.69, 13.2, 55.7, 4326))"
                    )
                ).scalars()
            )
    finally:
        engine.dispose()
    assert "ix_cells_geom_wgs84" in plan, plan
