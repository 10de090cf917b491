"""Manifests with a role column, and failures of a collection that was never created."""

import json
from pathlib import Path

import pytest
from flow import cli
from photos import copy_photos, manifest, shared_data
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.errors import InvalidOption
from geolocate.ingest.pipeline import IngestOptions, count_entries, ingest
from geolocate.progress import Event
from geolocate.workspace import Workspace

FAST = {"max_side": 512, "max_features": 300, "workers": 2}


def lund_manifest() -> Path:
    return shared_data() / "lund" / "manifest.csv"


def stored(engine: Engine, name: str) -> set[str]:
    with engine.connect() as conn:
        found = conn.execute(
            text(
                "SELECT i.source_path FROM images i JOIN collections c ON c.id = i.collection_id "
                "WHERE c.name = :n"
            ),
            {"n": name},
        )
        return {Path(p).name for p in found.scalars()}


def test_a_role_column_gives_the_db_rows_unless_told(engine: Engine, tmp_path: Path) -> None:
    roles = {n: row["role"] for n, row in manifest("lund").items()}
    db = {n for n, r in roles.items() if r == "db"}
    events: list[Event] = []
    summary = ingest(
        Workspace(engine, tmp_path, "lund"), [lund_manifest()], IngestOptions(**FAST), events.append
    )
    assert stored(engine, "lund") == db and summary.ingested == 15
    assert summary.role == "db" and summary.skipped_by_role == {"query": 14}
    assert summary.as_dict()["skipped_rows"] == 14
    # The bar counts only the rows it ingests: 15, not the manifest's 29.
    totals = [e.total for e in events if e.total is not None]
    assert totals == [15]
    assert sum(e.advance for e in events) == 15

    assert count_entries([lund_manifest()], "query") == 14
    assert count_entries([lund_manifest()], "all") == 29
    both = ingest(
        Workspace(engine, tmp_path, "all"), [lund_manifest()], IngestOptions(role="all", **FAST)
    )
    assert both.ingested == 29 and both.skipped_by_role == {} and both.role is None


def test_a_role_without_a_role_column_is_refused(engine: Engine, tmp_path: Path) -> None:
    plain = tmp_path / "plain.csv"
    plain.write_text("path,lat,lon\nimages/01.jpg,55.7,13.2\n")
    with pytest.raises(InvalidOption, match="has no role column") as raised:
        ingest(Workspace(engine, tmp_path, "x"), [plain], IngestOptions(role="db", **FAST))
    assert raised.value.field == "role"  # the CLI names --role


def test_the_cli_says_what_it_skipped_and_why(db_url: URL, tmp_path: Path) -> None:
    args = ["ingest", str(lund_manifest()), "-c", "lund", "--max-side", "512", "-q"]
    done = cli(db_url, tmp_path, *args)
    assert done.exit_code == 0, done.output
    assert "skipped: role query (not db)" in done.stdout
    assert "skipped 14 manifest rows whose role is not db (--role all takes every row)" in (
        done.stdout
    )
    again = cli(db_url, tmp_path, *args, "--role", "query", "--json")
    summary = json.loads(again.stdout)
    assert summary["ingested"] == 14 and summary["skipped_by_role"] == {"db": 15}
    bad = cli(db_url, tmp_path, *args, "--role", "sky")
    assert bad.exit_code == 2 and "'sky' is not one of 'all', 'db', 'query'" in bad.output


def test_failures_of_a_collection_never_created_are_reported(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    folder = tmp_path / "bad"
    folder.mkdir()
    (folder / "empty.jpg").write_bytes(b"")
    (folder / "notes.jpg").write_text("not a photo")
    data = tmp_path / "data"
    first = cli(db_url, data, "ingest", str(folder), "-c", "fresh", "-q")
    assert first.exit_code == 3
    assert "collection 'fresh' was not created" in first.stderr
    with engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM collections")).scalar_one() == 0
    report = cli(db_url, data, "ingest", "--report", "-c", "fresh")
    assert report.exit_code == 0, report.output
    assert "empty.jpg" in report.stdout and "notes.jpg" in report.stdout
    assert "2 failures stored for collection 'fresh'" in report.stdout
    assert "was not created" in report.stdout
    assert cli(db_url, data, "ingest", "--report", "-c", "other").exit_code == 1

    # A later ingest creates the collection; the failures stored by name now belong to it.
    copy_photos("lund", folder, ["01.jpg"])
    second = cli(db_url, data, "ingest", str(folder), "-c", "fresh", "-q", "--max-side", "512")
    assert second.exit_code == 3 and "was not created" not in second.stderr
    rows = json.loads(cli(db_url, data, "ingest", "--report", "-c", "fresh", "--json").stdout)
    assert sorted(Path(r["path"]).name for r in rows) == ["empty.jpg", "notes.jpg"]
    with engine.connect() as conn:
        owners = conn.execute(
            text("SELECT count(*) FILTER (WHERE collection_id IS NULL) FROM ingest_failures")
        ).scalar_one()
        counted = conn.execute(
            text("SELECT n_ingest_failures FROM collection_stats WHERE name = 'fresh'")
        ).scalar_one()
    assert owners == 0 and counted == 2


def test_ingest_without_a_collection_name_needs_one_first(db_url: URL, tmp_path: Path) -> None:
    done = cli(db_url, tmp_path, "ingest", str(lund_manifest()))
    assert done.exit_code == 2
    assert "--collection must be given: it names the collection this creates" in done.output
