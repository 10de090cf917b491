"""`collections delete` while the collection is queried (issue 25, item 4).

Before: the delete proceeded and the running `query --batch` died with a `KeyError`
traceback. Now every query, evaluation and calibration holds the collection in use
(``Lock.USE``, shared) and the delete refuses while one does; a query that starts while a
delete is removing the collection waits for it and ends with one line. Real `geolocate`
processes on a real catalogue.
"""

import subprocess
from pathlib import Path

import pytest
from flow import advisory_locks, cli, command, wait_for
from photos import shared_data
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.catalogue import collections
from geolocate.catalogue.locks import Lock
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.workspace import Workspace

World = tuple[URL, Path, Path]  # catalogue, data folder, query photo


@pytest.fixture(scope="module")
def lund_set() -> Path:
    """The Lund photos (module scope: found before the tests' environment is cleared)."""
    return shared_data() / "lund"


@pytest.fixture
def lund(engine: Engine, db_url: URL, tmp_path: Path, lund_set: Path) -> World:
    """Lund's database photos in one indexed cell."""
    data = tmp_path / "data"
    summary = ingest(
        Workspace(engine, data, "lund"), [lund_set / "manifest.csv"], IngestOptions(role="db")
    )
    assert summary.failures == []
    for step in (["cells", "build", "-c", "lund"], ["index", "build", "-c", "lund"]):
        done = cli(db_url, data, *step)
        assert done.exit_code == 0, done.output
    return db_url, data, lund_set / "images" / "02.jpg"


def geolocate(world: World, *args: str) -> list[str]:
    db_url, data, _ = world
    return command(db_url, data, *args)


def use_locks(engine: Engine, collection_id: int, granted: bool) -> int:
    """Sessions holding (or waiting for) the collection's use lock."""
    return advisory_locks(engine, Lock.USE, collection_id, granted)


def test_delete_refuses_while_a_batch_query_runs(
    engine: Engine, lund: World, tmp_path: Path
) -> None:
    listing = tmp_path / "batch.txt"
    listing.write_text(f"{lund[2]}\n" * 12)
    with engine.connect() as conn:
        col = collections.require(conn, "lund")
    query = subprocess.Popen(
        geolocate(lund, "query", "--batch", str(listing), "-c", "lund", "--json"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for(
            lambda: use_locks(engine, col.id, granted=True) > 0, "the query's use lock", timeout=120
        )
        refused = subprocess.run(
            geolocate(lund, "collections", "delete", "lund", "--yes"),
            capture_output=True,
            text=True,
            timeout=120,
        )
        still_running = query.poll() is None
        out, err = query.communicate(timeout=300)
    finally:
        if query.poll() is None:
            query.kill()
    assert refused.returncode == 3, refused.stderr
    lines = refused.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: collection 'lund' is in use by a query")
    assert "nothing was deleted" in lines[0]
    assert still_running, "the batch ended before the delete: the test proved nothing"
    assert query.returncode == 0, err[-2000:]
    assert len(out.strip().splitlines()) == 12  # every photo answered
    with engine.connect() as conn:
        assert collections.find(conn, "lund") is not None

    deleted = subprocess.run(
        geolocate(lund, "collections", "delete", "lund", "--yes"), capture_output=True, text=True
    )
    assert deleted.returncode == 0, deleted.stderr
    assert use_locks(engine, col.id, granted=True) == 0


def test_a_query_whose_collection_is_being_deleted_ends_with_one_line(
    engine: Engine, lund: World
) -> None:
    with engine.connect() as conn:
        col = collections.require(conn, "lund")
    # What `collections delete` does: the use lock alone, then the rows in one transaction.
    deleter = engine.connect().execution_options(isolation_level="AUTOCOMMIT")
    deleter.execute(text("SELECT pg_advisory_lock(:k, :c)"), {"k": int(Lock.USE), "c": col.id})
    query = subprocess.Popen(
        geolocate(lund, "query", str(lund[2]), "-c", "lund"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for(
            lambda: use_locks(engine, col.id, granted=False) > 0, "the query waiting", timeout=120
        )
        with engine.begin() as conn:
            collections.delete(conn, col)
        deleter.execute(
            text("SELECT pg_advisory_unlock(:k, :c)"), {"k": int(Lock.USE), "c": col.id}
        )
        out, err = query.communicate(timeout=120)
    finally:
        deleter.close()
        if query.poll() is None:
            query.kill()
    assert query.returncode == 1, err
    assert out == ""
    assert err.strip().splitlines() == [
        "error: collection 'lund' does not exist (there are no collections yet: ingest "
        "photos first)"
    ]
