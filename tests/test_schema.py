"""The catalogue schema as SQL: constraints, triggers, views, and drift detection."""

import json
from pathlib import Path

import pytest
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL
from sqlalchemy.exc import IntegrityError

from geolocate import schema
from geolocate.config import Settings
from geolocate.database import open_catalogue
from geolocate.errors import SchemaError

LUND = (13.1953889, 55.6981667)  # lon, lat of the first photo in shared/data/lund


def add_collection(conn, name: str, srid: int) -> int:  # type: ignore[no-untyped-def]
    return conn.execute(
        text("INSERT INTO collections (name, srid) VALUES (:n, :s) RETURNING id"),
        {"n": name, "s": srid},
    ).scalar_one()


def add_image(
    conn, collection: int, path: str, lon: float, lat: float, digest: bytes | None = None
):  # type: ignore[no-untyped-def]
    return conn.execute(
        text(
            "INSERT INTO images (collection_id, source_path, content_hash, geom_wgs84) "
            "VALUES (:c, :p, :h, ST_SetSRID(ST_MakePoint(:lon, :lat), 4326)) RETURNING id"
        ),
        {"c": collection, "p": path, "h": digest, "lon": lon, "lat": lat},
    ).scalar_one()


@pytest.mark.slow
def test_projected_point_is_derived_in_the_collection_srid(engine: Engine) -> None:
    with engine.begin() as conn:
        col = add_collection(conn, "lund", 32633)
        image = add_image(conn, col, "01.jpg", *LUND)
        srid, lon, lat = conn.execute(
            text(
                "SELECT ST_SRID(geom), ST_X(ST_Transform(geom, 4326)), "
                "ST_Y(ST_Transform(geom, 4326)) FROM images WHERE id = :i"
            ),
            {"i": image},
        ).one()
        assert srid == 32633
        assert lon == pytest.approx(LUND[0], abs=1e-9) and lat == pytest.approx(LUND[1], abs=1e-9)
        # Moving the WGS84 point moves the projected one: ~111 m per 0.001 deg of latitude.
        conn.execute(
            text(
                "UPDATE images SET geom_wgs84 = ST_SetSRID(ST_MakePoint(:x, :y), 4326) "
                "WHERE id = :i"
            ),
            {"x": LUND[0], "y": LUND[1] + 0.001, "i": image},
        )
        moved = conn.execute(
            text(
                "SELECT ST_Distance(geom, ST_Transform(ST_SetSRID(ST_MakePoint(:x, :y), 4326), "
                "32633)) FROM images WHERE id = :i"
            ),
            {"x": LUND[0], "y": LUND[1], "i": image},
        ).scalar_one()
        assert 110 < moved < 112


def _consistent(conn) -> bool:  # type: ignore[no-untyped-def]
    """Every image's geom is its WGS84 point in its collection's SRID."""
    return bool(
        conn.execute(
            text(
                "SELECT bool_and(ST_SRID(i.geom) = c.srid "
                "AND ST_OrderingEquals(i.geom, ST_Transform(i.geom_wgs84, c.srid))) "
                "FROM images i JOIN collections c ON c.id = i.collection_id"
            )
        ).scalar_one()
    )


def test_geom_equals_the_projected_wgs84_point_whoever_writes(engine: Engine) -> None:
    with engine.begin() as conn:
        lund = add_collection(conn, "lund", 32633)
        west = add_collection(conn, "west", 32632)
        image = add_image(conn, lund, "01.jpg", *LUND)
        # A bulk writer gives the SRID itself (no trigger runs): the same geom results.
        conn.execute(
            text(
                "INSERT INTO images (collection_id, srid, source_path, geom_wgs84) VALUES "
                "(:c, 32633, 'bulk.jpg', ST_SetSRID(ST_MakePoint(:x, :y), 4326))"
            ),
            {"c": lund, "x": LUND[0], "y": LUND[1]},
        )
        assert _consistent(conn)
        # The collection moves to another zone: its images' geom follows.
        conn.execute(text("UPDATE collections SET srid = 3006 WHERE id = :c"), {"c": lund})
        assert _consistent(conn)
        # An image moved to another collection takes its SRID.
        conn.execute(
            text("UPDATE images SET collection_id = :w WHERE id = :i"), {"w": west, "i": image}
        )
        assert (
            conn.execute(
                text("SELECT ST_SRID(geom) FROM images WHERE id = :i"), {"i": image}
            ).scalar_one()
            == 32632
        )
        assert _consistent(conn)
    # Nobody can write geom, nor an SRID other than the collection's.
    with engine.begin() as conn, pytest.raises(Exception, match="generated column"):
        conn.execute(text("UPDATE images SET geom = ST_SetSRID(ST_MakePoint(0, 0), 32633)"))
    with engine.begin() as conn, pytest.raises(IntegrityError, match="fk_images_collection_id"):
        conn.execute(
            text(
                "INSERT INTO images (collection_id, srid, source_path, geom_wgs84) VALUES "
                "(:c, 32633, 'wrong.jpg', ST_SetSRID(ST_MakePoint(:x, :y), 4326))"
            ),
            {"c": west, "x": LUND[0], "y": LUND[1]},
        )


def test_utm_srid_picks_the_zone_and_hemisphere(engine: Engine) -> None:
    cases = {
        (13.19, 55.69): 32633,
        (-0.14, 50.82): 32630,
        (-70.6, -33.4): 32719,
        (179.9, 0.1): 32660,
    }
    with engine.connect() as conn:
        for (lon, lat), expected in cases.items():
            got = conn.execute(
                text("SELECT utm_srid(ST_SetSRID(ST_MakePoint(:x, :y), 4326))"),
                {"x": lon, "y": lat},
            ).scalar_one()
            assert got == expected, (lon, lat)


@pytest.mark.parametrize("srid", [4326, 999999])
def test_collection_srid_must_be_metric(engine: Engine, srid: int) -> None:
    with pytest.raises(IntegrityError, match=f"SRID {srid}"), engine.begin() as conn:
        add_collection(conn, "bad", srid)


def test_content_hash_is_unique_per_collection(engine: Engine) -> None:
    digest = bytes(range(32))
    with engine.begin() as conn:
        a = add_collection(conn, "a", 32633)
        b = add_collection(conn, "b", 32633)
        add_image(conn, a, "x.jpg", *LUND, digest)
        add_image(conn, b, "x.jpg", *LUND, digest)  # another collection may hold the same file
        add_image(conn, a, "pending-1.jpg", *LUND)  # hash unknown yet: no conflict
        add_image(conn, a, "pending-2.jpg", *LUND)
    with (
        pytest.raises(IntegrityError, match="uq_images_collection_id_content_hash"),
        engine.begin() as conn,
    ):
        add_image(conn, a, "copy-of-x.jpg", *LUND, digest)


def test_source_path_is_unique_per_collection(engine: Engine) -> None:
    with engine.begin() as conn:
        col = add_collection(conn, "a", 32633)
        add_image(conn, col, "same.jpg", *LUND)
    with (
        pytest.raises(IntegrityError, match="uq_images_collection_id_source_path"),
        engine.begin() as conn,
    ):
        add_image(conn, col, "same.jpg", *LUND)


def test_collection_stats_view_counts_by_status(engine: Engine) -> None:
    with engine.begin() as conn:
        col = add_collection(conn, "lund", 32633)
        for i in range(3):
            add_image(conn, col, f"{i}.jpg", LUND[0] + i * 0.001, LUND[1])
        conn.execute(text("UPDATE images SET status = 'ready' WHERE source_path = '0.jpg'"))
        row = conn.execute(
            text(
                "SELECT n_images, n_registered, n_ready, n_failed, ST_XMin(extent_wgs84), "
                "ST_XMax(extent_wgs84), ST_SRID(extent_wgs84) FROM collection_stats "
                "WHERE name = 'lund'"
            )
        ).one()
    assert tuple(row[:4]) == (3, 2, 1, 0)
    assert row[4] == pytest.approx(LUND[0]) and row[5] == pytest.approx(LUND[0] + 0.002)
    assert row[6] == 4326


def test_status_outside_the_known_values_is_rejected(engine: Engine) -> None:
    with pytest.raises(IntegrityError, match="ck_images_status"), engine.begin() as conn:
        col = add_collection(conn, "c", 32633)
        image = add_image(conn, col, "x.jpg", *LUND)
        conn.execute(text("UPDATE images SET status = 'done' WHERE id = :i"), {"i": image})


def test_deleting_a_collection_removes_its_images(engine: Engine) -> None:
    with engine.begin() as conn:
        col = add_collection(conn, "gone", 32633)
        add_image(conn, col, "x.jpg", *LUND)
        conn.execute(text("DELETE FROM collections WHERE id = :c"), {"c": col})
        assert conn.execute(text("SELECT count(*) FROM images")).scalar_one() == 0


def test_check_reports_table_drift(engine: Engine) -> None:
    assert schema.check(engine) == []
    with engine.begin() as conn:
        conn.execute(text("ALTER TABLE images ADD COLUMN added_by_hand integer"))
    problems = schema.check(engine)
    assert any("added_by_hand" in p for p in problems), problems


def test_changed_sql_file_is_detected_and_reapplied(engine: Engine) -> None:
    with engine.begin() as conn:
        conn.execute(
            text("UPDATE schema_sql_files SET sha256 = 'old' WHERE name = '110_images.sql'")
        )
        conn.execute(text("DROP TRIGGER images_set_srid ON images"))
    assert any("110_images.sql" in p for p in schema.check(engine))
    with pytest.raises(SchemaError, match="db upgrade"):
        schema.require_current(engine)
    schema.upgrade(engine)  # at head already: re-applies the files
    assert schema.check(engine) == []
    with engine.begin() as conn:
        col = add_collection(conn, "c", 32633)
        add_image(conn, col, "x.jpg", *LUND)
        assert conn.execute(text("SELECT ST_SRID(geom) FROM images")).scalar_one() == 32633


def test_sql_files_are_idempotent(engine: Engine) -> None:
    with engine.begin() as conn:
        schema.apply_sql_files(conn)
        assert schema.apply_sql_files(conn) == []  # nothing changed the second time


def test_external_database_behind_head_is_not_migrated_silently(engine: Engine, db_url) -> None:  # type: ignore[no-untyped-def]
    schema.downgrade(engine, "base")
    settings = Settings(database_url=db_url.render_as_string(hide_password=False))
    with pytest.raises(SchemaError, match="run `geolocate db upgrade`"):
        open_catalogue(settings)
    schema.upgrade(engine)
    open_catalogue(settings).dispose()


def test_downgrade_to_base_leaves_only_postgis(engine: Engine) -> None:
    schema.downgrade(engine, "base")
    with engine.connect() as conn:
        tables = set(
            conn.execute(
                text("SELECT tablename FROM pg_tables WHERE schemaname = 'public'")
            ).scalars()
        )
        functions = set(
            conn.execute(
                text(
                    "SELECT p.proname FROM pg_proc p JOIN pg_namespace n ON n.oid = p.pronamespace "
                    "WHERE n.nspname = 'public' AND p.proname IN "
                    "('utm_srid', 'images_set_srid', 'images_set_projected_point', "
                    "'collections_check_srid')"
                )
            ).scalars()
        )
    assert tables <= {"spatial_ref_sys", "alembic_version"}
    assert functions == set()


# -- drift of the db/*.sql objects: dropped or replaced by hand after the files were applied

DRIFTS = {
    "view collection_stats": "DROP VIEW collection_stats",
    "view cell_stats": "DROP VIEW cell_stats",
    "function cells_for_prior": "DROP FUNCTION cells_for_prior(geometry, text, float8, int)",
    "trigger images_set_srid": "DROP TRIGGER images_set_srid ON images",
    "function utm_srid": "CREATE OR REPLACE FUNCTION utm_srid(pt geometry) RETURNS integer "
    "LANGUAGE sql IMMUTABLE STRICT AS $$ SELECT 32633 $$",
}


@pytest.mark.parametrize("obj", list(DRIFTS))
def test_check_finds_drift_in_sql_objects_and_upgrade_repairs_it(engine: Engine, obj: str) -> None:
    with engine.begin() as conn:
        conn.execute(text(DRIFTS[obj]))
    problems = schema.check(engine)
    assert len(problems) == 1, problems
    assert obj in problems[0] and "geolocate db upgrade" in problems[0]
    assert not schema.state(engine).up_to_date
    schema.upgrade(engine)
    assert schema.check(engine) == []


def test_disabled_trigger_is_drift(engine: Engine) -> None:
    with engine.begin() as conn:
        conn.execute(text("ALTER TABLE images DISABLE TRIGGER images_set_srid"))
    assert any("images_set_srid differs" in p for p in schema.check(engine))


@pytest.mark.slow
def test_db_check_exits_1_on_drift_and_the_embedded_catalogue_repairs_itself(
    data_dir: Path,
) -> None:
    from flow import runner

    from geolocate.cli import app

    def run(*args: str):  # type: ignore[no-untyped-def]
        return runner.invoke(app, ["--data-dir", str(data_dir), *args])

    assert run("db", "status").exit_code == 0  # creates and migrates it
    assert run("db", "check").exit_code == 0
    url = run("db", "url", "--show-password").stdout.strip()
    import psycopg

    with psycopg.connect(url, autocommit=True) as conn:
        conn.execute("DROP TRIGGER images_set_srid ON images")
    check = run("db", "check")
    assert check.exit_code == 1
    assert "trigger images_set_srid is missing" in " ".join(check.output.split())
    assert run("db", "status").exit_code == 0  # opening the catalogue re-applies db/
    assert run("db", "check").exit_code == 0


def test_no_image_can_lack_its_projected_point(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    """The probe: with the point-deriving trigger gone, cells build covered 15 of 29 images
    silently. geom is now generated from geom_wgs84 and the SRID (a column kept equal to
    the collection's by a foreign key): a writer that bypasses the trigger filling the SRID
    is refused, and every stored image has its point."""
    from flow import cli

    with engine.begin() as conn:
        col = add_collection(conn, "c", 32633)
        for i in range(3):
            add_image(conn, col, f"{i}.jpg", LUND[0] + i * 0.001, LUND[1])
    with pytest.raises(IntegrityError), engine.begin() as conn:
        conn.execute(text("ALTER TABLE images DISABLE TRIGGER images_set_srid"))
        add_image(conn, col, "late.jpg", *LUND)
    with engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM images WHERE geom IS NULL")).scalar() == 0
    built = cli(db_url, tmp_path, "cells", "build", "-c", "c", "--n-max", "2", "--json")
    assert built.exit_code == 0, built.output
    assert json.loads(built.stdout)["n_images"] == 3
