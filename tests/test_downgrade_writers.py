"""`db downgrade` while a job writes the catalogue (issue 25, item 5).

Before: `db downgrade -1 --yes` during an ingest went through (an ingest between two of
its batches holds no table lock) and the ingest died with `UndefinedColumn`. Now every
writing job shares the catalogue's write lock (``Lock.WRITE``) and the downgrade takes it
alone without waiting. Real `geolocate` processes on real photos.
"""

import subprocess
from pathlib import Path

import pytest
from flow import advisory_locks, command, wait_for
from photos import shared_data
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate import schema
from geolocate.catalogue.locks import Lock

ALL_ONE_BY_ONE = ("--role", "all", "--workers", "1")  # 29 photos: long enough to catch


@pytest.fixture(scope="module")
def lund_manifest() -> Path:
    """Found at module set-up, before the tests' environment is cleared."""
    return shared_data() / "lund" / "manifest.csv"


geolocate = command


def write_locks(engine: Engine, granted: bool) -> int:
    """Sessions holding (or waiting for) the catalogue-wide lock every writer shares."""
    return advisory_locks(engine, Lock.WRITE, 0, granted)


def test_downgrade_is_refused_while_an_ingest_runs(
    engine: Engine, db_url: URL, tmp_path: Path, lund_manifest: Path
) -> None:
    ingest = subprocess.Popen(
        geolocate(db_url, tmp_path, "ingest", str(lund_manifest), "-c", "lund", *ALL_ONE_BY_ONE),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for(
            lambda: write_locks(engine, granted=True) > 0, "the ingest's write lock", timeout=120
        )
        refused = subprocess.run(
            geolocate(db_url, tmp_path, "db", "downgrade", "-1", "--yes"),
            capture_output=True,
            text=True,
            timeout=120,
        )
        still_running = ingest.poll() is None
        _, err = ingest.communicate(timeout=300)
    finally:
        if ingest.poll() is None:
            ingest.kill()
    assert refused.returncode == 3, refused.stderr
    lines = refused.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: geolocate jobs are writing the")
    assert "nothing was downgraded" in lines[0]
    assert still_running, "the ingest ended before the downgrade: the test proved nothing"
    assert ingest.returncode == 0, err[-2000:]
    assert schema.state(engine).at_head
    with engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM images")).scalar_one() == 29

    done = subprocess.run(
        geolocate(db_url, tmp_path, "db", "downgrade", "-1", "--yes"),
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    assert not schema.state(engine).at_head


def test_a_job_that_waited_out_a_downgrade_stops_with_one_line(
    engine: Engine, db_url: URL, tmp_path: Path, lund_manifest: Path
) -> None:
    # What `db downgrade` does: the write lock alone, then the migration.
    downgrader = engine.connect().execution_options(isolation_level="AUTOCOMMIT")
    downgrader.execute(text("SELECT pg_advisory_lock(:k, 0)"), {"k": int(Lock.WRITE)})
    ingest = subprocess.Popen(
        geolocate(db_url, tmp_path, "ingest", str(lund_manifest), "-c", "lund"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for(lambda: write_locks(engine, granted=False) > 0, "the ingest waiting", timeout=120)
        schema.downgrade(engine, "-1")
        downgrader.execute(text("SELECT pg_advisory_unlock(:k, 0)"), {"k": int(Lock.WRITE)})
        _, err = ingest.communicate(timeout=120)
    finally:
        downgrader.close()
        if ingest.poll() is None:
            ingest.kill()
    assert ingest.returncode == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: the database schema is"), err
    assert "run `geolocate db upgrade`" in lines[0]
    with engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM images")).scalar_one() == 0
