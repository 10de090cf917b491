"""Positions-only manifests registered in bulk: the same rows and messages as the per-row
reader, idempotent re-runs, index rebuilds that leave the schema as it was, kill -9."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.database import make_engine
from geolocate.ingest import bulk, bulk_insert
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.ingest.sources import BadRow, Item, scan
from geolocate.synth.positions import write_positions
from geolocate.workspace import Workspace


def options(**kw: object) -> IngestOptions:
    return IngestOptions(**{"positions_only": True, **kw})  # type: ignore[arg-type]


def stored(engine: Engine, collection: str = "c") -> dict[str, tuple[float, float, float | None]]:
    with engine.connect() as conn:
        rows = conn.execute(
            text(
                "SELECT i.source_path, ST_Y(i.geom_wgs84), ST_X(i.geom_wgs84), i.heading_deg "
                "FROM images i JOIN collections c ON c.id = i.collection_id WHERE c.name = :n"
            ),
            {"n": collection},
        )
        return {r[0]: (r[1], r[2], r[3]) for r in rows}


def reference(manifest: Path, **kw: object) -> tuple[dict[str, Item], set[str]]:
    """What the per-row reader makes of a manifest: the first item of each path, messages."""
    items: dict[str, Item] = {}
    messages = set()
    for entry in scan([manifest], **kw):  # type: ignore[arg-type]
        if isinstance(entry, BadRow):
            messages.add(str(entry.error))
        else:
            items.setdefault(entry.path, entry)
    return items, messages


def schema_of_images(engine: Engine) -> set[str]:
    with engine.connect() as conn:
        return set(
            conn.execute(
                text(
                    "SELECT pg_get_indexdef(indexrelid) FROM pg_index "
                    "WHERE indrelid = 'images'::regclass UNION ALL "
                    "SELECT conname || ' ' || pg_get_constraintdef(oid) FROM pg_constraint "
                    "WHERE conrelid = 'images'::regclass"
                )
            ).scalars()
        )


def consistent_geom(engine: Engine) -> bool:
    with engine.connect() as conn:
        return bool(
            conn.execute(
                text(
                    "SELECT bool_and(ST_OrderingEquals(i.geom, ST_Transform(i.geom_wgs84, c.srid)))"
                    " FROM images i JOIN collections c ON c.id = i.collection_id"
                )
            ).scalar_one()
        )


# Rows COPY takes but the set-based checks do not: Python checks them again.
CHECKED_AGAIN = [
    "db/a.jpg,55.70,13.20,90",
    "../outside.jpg,55.7,13.2,",  # outside the folder
    "db/./d.jpg,55.71,13.21,",  # normalised by Python, stored
    "db/e.jpg,nan,13.2,",  # not finite
    "db/f.jpg,0,0,",  # null island
    "db/g.jpg,95,13.2,",  # out of range
    "db/h.jpg,,13.2,",  # no latitude
    " db/j.jpg ,55.74,13.24,",  # Python strips the path
    "db/a.jpg,55.75,13.25,",  # listed again: the first line wins
    "db/k.jpg,55.76,13.26,inf",  # heading not finite
    "db/.hidden.jpg,55.77,13.27,",  # a dot segment: Python decides (stored)
    "Straße/ö.jpg,55.78,13.28,",  # not ASCII inside: taken as it is
]
# Rows COPY refuses: their chunk is read by Python.
REFUSED = [
    "db/b.jpg,north,13.2,0",  # not a number
    "db/c.jpg,55.7",  # fewer columns
    "db/h2.jpg,55.72,13.22,1_0",  # Python reads 1_0 as 10
    "db/i.jpg,55.73,0x10,",  # PostgreSQL alone reads hex
    "",  # a blank line
]


@pytest.mark.parametrize(
    ("messy", "chunk_bytes"), [(CHECKED_AGAIN, 16 << 20), (CHECKED_AGAIN + REFUSED, 4096)]
)
def test_bulk_load_stores_and_reports_what_the_row_reader_would(
    engine: Engine,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    messy: list[str],
    chunk_bytes: int,
) -> None:
    monkeypatch.setattr(bulk, "CHUNK_BYTES", chunk_bytes)
    manifest = tmp_path / "set" / "m.csv"
    manifest.parent.mkdir()
    n = 3000
    clean = [f"db/p{i:05d}.jpg,{55 + i * 1e-5:.7f},{13 + i * 2e-5:.7f},{i % 360}" for i in range(n)]
    # The messy rows land in the middle of the clean ones, in a CRLF file.
    lines = clean[: n // 2] + messy + clean[n // 2 :]
    manifest.write_bytes(("path,lat,lon,heading\r\n" + "\r\n".join(lines) + "\r\n").encode())
    items, messages = reference(manifest)
    summary = ingest(Workspace(engine, tmp_path, "c"), [manifest], options())
    got = stored(engine)
    assert set(got) == set(items)
    for path, item in items.items():
        assert got[path] == (item.lat, item.lon, item.heading_deg)
    assert {str(e) for _, e in summary.failures} == messages
    assert any(f"m.csv:{n // 2 + 5}: lat 'nan' is not finite" in m for m in messages)
    assert summary.ingested == len(items) and summary.present == 1  # db/a.jpg again
    assert consistent_geom(engine)
    with engine.connect() as conn:
        recorded = set(conn.execute(text("SELECT detail FROM ingest_failures")).scalars())
    assert recorded == messages

    again = ingest(Workspace(engine, tmp_path, "c"), [manifest], options())
    assert (again.ingested, again.present) == (0, len(items) + 1)
    assert stored(engine) == got
    # Which rows took which road: COPY for the clean chunks, Python for the rest.
    outcome = bulk.register_manifest(engine, manifest, "c", max_pixels=1 << 27)
    refused_chunks = len(messy) > len(CHECKED_AGAIN)
    assert outcome.copied_rows >= (n // 2 if refused_chunks else n + len(messy) - 1)
    taken = 3  # db/a.jpg twice and Straße/ö.jpg pass the set-based checks
    assert outcome.python_rows >= len(CHECKED_AGAIN) - taken
    assert outcome.python_rows < n // 2 if refused_chunks else outcome.python_rows == 9


def test_quoted_manifest_is_read_by_python_with_the_same_result(
    engine: Engine, tmp_path: Path
) -> None:
    manifest = tmp_path / "m.csv"
    manifest.write_text(
        'path,lat,lon,role\n"a, b.jpg",55.7,13.2,db\nq.jpg,55.8,13.3,query\n"c.jpg",55.9,x,db\n'
    )
    items, messages = reference(manifest, role="db")
    summary = ingest(Workspace(engine, tmp_path, "c"), [manifest], options(role="db"))
    assert set(stored(engine)) == set(items) == {str(tmp_path / "a, b.jpg")}
    assert {str(e) for _, e in summary.failures} == messages
    assert any("m.csv:4: lon 'x' is not a number" in m for m in messages)


def test_a_large_load_rebuilds_the_indexes_and_leaves_the_schema_as_it_was(
    engine: Engine, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    manifest = tmp_path / "positions.csv"
    write_positions(manifest, 6000, seed=3)
    with open(manifest, "a") as handle:  # a row listed twice: the unique rebuild catches it
        handle.write(manifest.read_text().splitlines()[1] + "\n")
    before = schema_of_images(engine)
    monkeypatch.setattr(bulk_insert, "BULK_MIN_ROWS", 1000)
    first = bulk.register_manifest(engine, manifest, "c", max_pixels=1 << 27)
    assert first.rebuilt_indexes and first.failures == []
    assert (first.ingested, first.present) == (6000, 1)
    assert schema_of_images(engine) == before
    # A second collection, smaller than the table: inserted into the live indexes.
    small = tmp_path / "small.csv"
    write_positions(small, 1500, seed=4)
    second = bulk.register_manifest(engine, small, "d", max_pixels=1 << 27)
    assert not second.rebuilt_indexes and second.ingested == 1500
    items, _ = reference(manifest)
    assert set(stored(engine, "c")) == set(items) and len(stored(engine, "d")) == 1500
    assert consistent_geom(engine)
    with engine.connect() as conn:
        analysed = conn.execute(
            text("SELECT reltuples FROM pg_class WHERE oid = 'images'::regclass")
        ).scalar_one()
    assert analysed >= 6000


def _cli(url: URL, data: Path, *args: str) -> list[str]:
    script = Path(sys.executable).with_name("geolocate")
    return [
        str(script),
        "--database-url",
        url.render_as_string(hide_password=False),
        "--data-dir",
        str(data),
        "ingest",
        "-q",
        "--positions-only",
        *args,
    ]


def _backend_running(engine: Engine, pattern: str) -> int | None:
    with engine.connect() as conn:
        return conn.execute(
            text(
                "SELECT pid FROM pg_stat_activity WHERE state = 'active' AND query ILIKE :p "
                "AND pid <> pg_backend_pid() LIMIT 1"
            ),
            {"p": pattern},
        ).scalar_one_or_none()


def _gone(engine: Engine, pid: int, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with engine.connect() as conn:
            alive = conn.execute(
                text("SELECT count(*) FROM pg_stat_activity WHERE pid = :p"), {"p": pid}
            ).scalar_one()
        if not alive:
            return
        time.sleep(0.2)
    raise AssertionError(f"backend {pid} still runs after its client was killed")


KILLED_ROWS = 400_000  # enough for the load to dwell in each stage the test kills it in


@pytest.fixture(scope="module")
def uninterrupted(
    module_db_url: URL, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, dict[str, tuple[float, float, float | None]]]:
    """The manifest the kill tests load, and what an uninterrupted load of it stores (one
    reference for the three stages; loading it was a third of each test's time)."""
    folder = tmp_path_factory.mktemp("killed")
    manifest = folder / "positions.csv"
    write_positions(manifest, KILLED_ROWS, seed=5)
    done = subprocess.run(
        _cli(module_db_url, folder / "data", str(manifest), "-c", "reference"),
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    engine = make_engine(module_db_url)
    try:
        return manifest, stored(engine, "reference")
    finally:
        engine.dispose()


@pytest.mark.parametrize(
    "stage", ["COPY manifest_rows%", "INSERT INTO images%", "%ADD CONSTRAINT%"]
)
@pytest.mark.slow
def test_kill_9_mid_load_leaves_nothing_and_a_rerun_is_exact(
    engine: Engine,
    db_url: URL,
    tmp_path: Path,
    stage: str,
    uninterrupted: tuple[Path, dict[str, tuple[float, float, float | None]]],
) -> None:
    manifest, expected = uninterrupted
    data = tmp_path / "data"
    before = schema_of_images(engine)
    proc = subprocess.Popen(_cli(db_url, data, str(manifest), "-c", "killed"))
    deadline = time.monotonic() + 240
    pid = None
    while pid is None and time.monotonic() < deadline and proc.poll() is None:
        pid = _backend_running(engine, stage)
        time.sleep(0.01)
    assert pid is not None, f"the load never reached {stage!r}"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    _gone(engine, pid)  # the server notices the dead client and rolls back
    assert stored(engine, "killed") == {}
    assert schema_of_images(engine) == before

    rerun = subprocess.run(
        _cli(db_url, data, str(manifest), "-c", "killed", "--json"), capture_output=True, text=True
    )
    assert rerun.returncode == 0, rerun.stderr
    killed = stored(engine, "killed")
    assert len(killed) == KILLED_ROWS and killed == expected
    assert schema_of_images(engine) == before


@pytest.mark.slow
def test_two_loads_of_one_manifest_at_once_store_each_row_once(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    manifest = tmp_path / "positions.csv"
    write_positions(manifest, 150_000, seed=6)
    data = tmp_path / "data"
    procs = [
        subprocess.Popen(_cli(db_url, data, str(manifest), "-c", "shared"), stderr=subprocess.PIPE)
        for _ in range(2)
    ]
    for proc in procs:
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err.decode()
    assert len(stored(engine, "shared")) == 150_000
