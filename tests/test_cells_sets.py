"""Cell set versions, the build lock, incremental updates and the SQL interface."""

import math
import threading

import numpy as np
import psycopg
import pytest
from cells_helpers import (
    CX,
    CY,
    SRID,
    add_collection,
    add_positions,
    clustered,
    current_cells,
    dynamic,
    fixed,
    update,
)
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.catalogue.locks import Lock
from geolocate.cells.geometry import MEMBER_TOLERANCE_M
from geolocate.errors import CellBuildBusy, CellSetMissing


def libpq(url: URL) -> str:
    return url.set(drivername="postgresql").render_as_string(hide_password=False)


def test_each_build_is_a_new_version_and_readers_keep_theirs(engine: Engine, db_url: URL) -> None:
    col = add_collection(engine)
    add_positions(engine, col, *clustered(2000, seed=1))
    first = dynamic(engine, "c", n_max=200)
    assert first.version == 1
    old = {c["id"]: c["members"] for c in current_cells(engine, col)}
    # An index build reading the current set in one snapshot ...
    with psycopg.connect(libpq(db_url)) as reader:
        reader.execute("BEGIN ISOLATION LEVEL REPEATABLE READ")
        seen = reader.execute(
            "SELECT cell_id FROM cell_stats WHERE collection_id = %s ORDER BY 1", (col,)
        ).fetchall()
        second = dynamic(engine, "c", n_max=100)
        # ... still sees its version, whole, after another build committed
        again = reader.execute(
            "SELECT cell_id FROM cell_stats WHERE collection_id = %s ORDER BY 1", (col,)
        ).fetchall()
        assert again == seen and {r[0] for r in seen} == set(old)
        reader.execute("COMMIT")
    assert second.version == 2
    new = {c["id"]: c for c in current_cells(engine, col)}
    assert not set(new) & set(old) and len(new) == second.n_cells
    with engine.connect() as conn:
        versions = conn.execute(
            text("SELECT version, is_current, n_cells FROM cell_set_stats ORDER BY version")
        ).all()
        # the previous version stays queryable, cells and members unchanged
        kept = dict(
            conn.execute(
                text(
                    "SELECT m.cell_id, m.image_ids FROM cell_set_cells sc JOIN cell_sets s "
                    "ON s.id = sc.set_id JOIN cell_member_lists m ON m.cell_id = sc.cell_id "
                    "WHERE s.version = 1"
                )
            ).all()
        )
    assert versions == [(1, False, first.n_cells), (2, True, second.n_cells)]
    assert kept == old


def test_a_second_concurrent_build_is_refused(engine: Engine, db_url: URL) -> None:
    col = add_collection(engine)
    add_positions(engine, col, *clustered(1500, seed=2))
    inside, release = threading.Event(), threading.Event()
    errors: list[BaseException] = []

    def slow_progress(_: object) -> None:
        inside.set()
        release.wait(30)

    def first() -> None:
        try:
            dynamic(engine, "c", n_max=100, progress=slow_progress)
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    worker = threading.Thread(target=first)
    worker.start()
    try:
        assert inside.wait(30)
        with pytest.raises(CellBuildBusy, match="another cells build or update of collection 'c'"):
            dynamic(engine, "c", n_max=100)
        with pytest.raises(CellBuildBusy):
            update(engine, "c")
    finally:
        release.set()
        worker.join(60)
    assert not errors
    # once the first is done, building works again
    assert dynamic(engine, "c", n_max=100).version == 2
    # a lock held elsewhere (e.g. by a killed build's session) also refuses, naming its pid
    with psycopg.connect(libpq(db_url), autocommit=True) as other:
        other.execute("SELECT pg_advisory_lock(%s, %s)", (int(Lock.CELLS), col))
        pid = other.execute("SELECT pg_backend_pid()").fetchone()
        with pytest.raises(CellBuildBusy, match=f"pid {pid[0] if pid else ''}"):
            fixed(engine, "c", radius=1000)


def test_update_folds_in_new_images_and_splits_only_what_overflows(engine: Engine) -> None:
    col = add_collection(engine)
    ids = add_positions(engine, col, *clustered(3000, seed=4))
    dynamic(engine, "c", n_max=200, min_radius=10)
    before = {c["id"]: c for c in current_cells(engine, col)}
    assert update(engine, "c").changed == {"added": [], "removed": []}  # nothing new
    # new images: a burst in one spot (overflows its cells) and a few far outside every cell
    rng = np.random.default_rng(9)
    burst = add_positions(
        engine,
        col,
        CX + 300 + rng.normal(0, 60, 250),
        CY - 200 + rng.normal(0, 60, 250),
        prefix="b",
    )
    far = add_positions(engine, col, [CX + 80_000, CX + 80_500], [CY, CY + 300], prefix="f")
    report = update(engine, "c")
    assert report.version == 2
    after = {c["id"]: c for c in current_cells(engine, col)}
    added, removed = set(report.changed["added"]), set(report.changed["removed"])
    assert added == set(after) - set(before) and removed == set(before) - set(after)
    assert removed and added
    # unchanged cells are shared, members and all; changed ones held a new image
    for cid in set(before) & set(after):
        assert after[cid]["members"] == before[cid]["members"]
        assert not set(after[cid]["members"]) & set(burst + far)
    for cid in removed:
        c = before[cid]
        with engine.connect() as conn:
            d = conn.execute(
                text(
                    "SELECT min(ST_Distance(geom, ST_SetSRID(ST_MakePoint(:x, :y), :s))) "
                    "FROM images WHERE id = ANY(:ids)"
                ),
                {"x": c["x"], "y": c["y"], "s": SRID, "ids": burst + far},
            ).scalar_one()
        assert d <= c["radius"] + MEMBER_TOLERANCE_M
    covered = set().union(*(set(c["members"]) for c in after.values()))
    assert covered == set(ids + burst + far)
    for c in after.values():
        assert c["n_images"] <= 200 or c["over_limit"]
        assert c["n_images"] == len(c["members"])
    with engine.connect() as conn:
        n_images = conn.execute(
            text("SELECT n_images FROM cell_sets WHERE collection_id = :c AND version = 2"),
            {"c": col},
        ).scalar_one()
    assert n_images == len(ids) + len(burst) + len(far)


def test_update_of_a_fixed_set_extends_the_grid(engine: Engine) -> None:
    col = add_collection(engine)
    ids = add_positions(engine, col, *clustered(800, seed=6))
    fixed(engine, "c", radius=2000)
    far = add_positions(engine, col, [CX + 50_000], [CY + 50_000], prefix="f")
    report = update(engine, "c")
    cells = current_cells(engine, col)
    assert set().union(*(set(c["members"]) for c in cells)) == set(ids + far)
    assert {c["radius"] for c in cells} == {2000.0}
    assert report.changed["added"]


def test_update_needs_a_cell_set(engine: Engine) -> None:
    col = add_collection(engine)
    add_positions(engine, col, [CX], [CY])
    with pytest.raises(CellSetMissing, match="collection 'c' has no cells yet") as raised:
        update(engine, "c")
    # the library names the step; the CLI turns it into `geolocate cells build -c c`
    assert (raised.value.step, raised.value.collection) == ("cells build", "c")


def test_cells_for_prior_is_exact_for_circles(engine: Engine) -> None:
    col = add_collection(engine)
    add_positions(engine, col, *clustered(3000, seed=7))
    dynamic(engine, "c", n_max=150)
    cells = current_cells(engine, col)
    with engine.connect() as conn:
        # a prior disc of 500 m around a point, given in WGS84 as a polygon
        px, py = CX + 1234.5, CY - 765.4
        got = (
            conn.execute(
                text(
                    "SELECT cell_id FROM cells_for_prior(ST_Transform(ST_Buffer("
                    "ST_SetSRID(ST_MakePoint(:x, :y), :s), 500, 64), 4326)) ORDER BY 1"
                ),
                {"x": px, "y": py, "s": SRID},
            )
            .scalars()
            .all()
        )
        prior = conn.execute(
            text("SELECT ST_Buffer(ST_SetSRID(ST_MakePoint(:x, :y), :s), 500, 64)"),
            {"x": px, "y": py, "s": SRID},
        ).scalar_one()
        expected = [
            c["id"]
            for c in cells
            if conn.execute(
                text(
                    "SELECT ST_Distance(ST_SetSRID(ST_MakePoint(:x, :y), :s), "
                    "ST_Transform(ST_Transform(CAST(:p AS geometry), 4326), :s))"
                ),
                {"x": c["x"], "y": c["y"], "s": SRID, "p": prior},
            ).scalar_one()
            <= c["radius"]
        ]
        # a WGS84 point with SRID 0 is read as WGS84: the cells containing it
        lon, lat = conn.execute(
            text(
                "SELECT ST_X(g), ST_Y(g) FROM "
                "ST_Transform(ST_SetSRID(ST_MakePoint(:x, :y), :s), 4326) g"
            ),
            {"x": px, "y": py, "s": SRID},
        ).one()
        at_point = (
            conn.execute(
                text(
                    "SELECT cell_id FROM cells_for_prior(ST_MakePoint(:lon, :lat), 'c') ORDER BY 1"
                ),
                {"lon": lon, "lat": lat},
            )
            .scalars()
            .all()
        )
    assert got == sorted(expected) and got
    assert at_point == sorted(
        c["id"] for c in cells if math.hypot(c["x"] - px, c["y"] - py) <= c["radius"]
    )
    assert set(at_point) <= set(got)


def test_cell_members_view_unnests_the_lists(engine: Engine) -> None:
    col = add_collection(engine)
    add_positions(engine, col, *clustered(500, seed=3))
    dynamic(engine, "c", n_max=100)
    with engine.connect() as conn:
        n_rows = conn.execute(
            text("SELECT count(*) FROM cell_members m JOIN cell_stats s ON s.cell_id = m.cell_id")
        ).scalar_one()
        total = conn.execute(text("SELECT sum(n_images) FROM cell_stats")).scalar_one()
        lat, lon = conn.execute(text("SELECT avg(lat), avg(lon) FROM cell_stats")).one()
    assert n_rows == total
    assert 55 < lat < 57 and 14 < lon < 16
    assert col
