"""`geolocate db downgrade` on a populated catalogue: refused unless --yes, nothing lost by
accident, and what --yes deletes leaves no files behind."""

import re
from pathlib import Path

import pytest
from flow import cli, prepared
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate import downgrade, schema


def counts(engine: Engine) -> dict[str, int]:
    with engine.connect() as conn:
        return {
            t: conn.execute(text(f"SELECT count(*) FROM {t}")).scalar_one()
            for t in ("images", "feature_shards", "cells", "cell_indexes")
        }


@pytest.mark.slow
def test_downgrade_that_drops_rows_is_refused_unless_yes(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=6)
    before = counts(engine)
    index_dirs = sorted((tmp_path / "indexes").glob("collection-*/*"))
    shards = sorted((tmp_path / "features").glob("collection-*/*.npy"))
    assert index_dirs and shards

    refused = cli(db_url, tmp_path, "db", "downgrade", "0003")
    assert refused.exit_code == 1, refused.output
    message = " ".join(refused.output.split())
    assert f"{before['cell_indexes']} rows of cell_indexes" in message
    assert "--yes" in message
    assert schema.state(engine).at_head  # nothing happened
    assert counts(engine) == before

    # The example of its own --help: one step down. Since 0016 that step drops what
    # `index build` learned about upright (real data of a kept row): refused, then --yes.
    step = cli(db_url, tmp_path, "db", "downgrade", "-1")
    assert step.exit_code == 1, step.output
    assert "columns query_params, upright_evidence, upright_source of 1 row of collections" in (
        " ".join(step.output.split())
    )
    step = cli(db_url, tmp_path, "db", "downgrade", "-1", "--yes")
    assert step.exit_code == 0, step.output
    assert not schema.state(engine).at_head
    # Down to 0004 drops the evaluation tables, which are empty: no --yes needed.
    empty = cli(db_url, tmp_path, "db", "downgrade", "0004")
    assert empty.exit_code == 0, empty.output
    assert "schema at 0004" in empty.output
    assert counts(engine) == before

    # To base: every table; --yes deletes the rows and the files they named.
    refused = cli(db_url, tmp_path, "db", "downgrade", "base")
    assert refused.exit_code == 1
    for table in ("images", "feature_shards", "cells", "cell_indexes", "collections"):
        assert re.search(rf"\d+ rows? of {table}\b", refused.output.replace("\n", " ")), table
    done = cli(db_url, tmp_path, "db", "downgrade", "base", "--yes")
    assert done.exit_code == 0, done.output
    assert f"{before['images']} rows of images" in " ".join(done.output.split())
    assert f"removed {len(shards)} from features/, {len(index_dirs)} from indexes/" in done.output
    assert not any(p.exists() for p in [*index_dirs, *shards])
    assert "empty" in cli(db_url, tmp_path, "db", "current").output


def test_downgrade_below_the_partitions_removes_their_folders(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    """Below 0007 the partition sets go; their folders (indexes and top tree) go with them."""
    prepared(engine, db_url, tmp_path, "lund", n_max=100)
    for placement in ("ikdt", "dkdt"):
        built = cli(db_url, tmp_path, "index", "build", "-c", "lund", "--placement", placement,
                    "--leaves", "2")  # fmt: skip
        assert built.exit_code == 0, built.output
    sets = sorted((tmp_path / "indexes").glob("collection-*/partitions-*"))
    assert len(sets) == 2 and all(any(s.rglob("*.npy")) for s in sets)
    done = cli(db_url, tmp_path, "db", "downgrade", "0005", "--yes")
    assert done.exit_code == 0, done.output
    assert "rows of partition_sets" in " ".join(done.output.split())
    assert not any(s.exists() for s in sets), [p for s in sets for p in s.rglob("*")]
    assert any((tmp_path / "indexes").glob("collection-*/cell-*")) or any(
        (tmp_path / "indexes").rglob("flann.idx")
    )  # the cells' indexes stay: their rows do


@pytest.mark.slow
def test_downgrade_that_drops_columns_of_kept_rows_names_them(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=100)
    with engine.begin() as conn:  # keep only what 0001 has rows in: images and collections
        conn.execute(text("DELETE FROM cell_sets"))
        conn.execute(text("DELETE FROM cells"))
    assert cli(db_url, tmp_path, "db", "downgrade", "0002", "--yes").exit_code == 0
    refused = cli(db_url, tmp_path, "db", "downgrade", "0001")
    assert refused.exit_code == 1
    message = " ".join(refused.output.split())
    assert "columns n_features, shard_id, shard_offset of 15 rows of images" in message
    assert re.search(r"\d+ rows? of feature_shards", message)


def test_downgrade_of_an_empty_catalogue_needs_no_yes(engine: Engine, db_url: URL) -> None:
    result = cli(db_url, Path("/nonexistent"), "db", "downgrade", "base")
    assert result.exit_code == 0, result.output
    assert "deleted" not in result.output


def test_unknown_or_impossible_target_is_one_line(engine: Engine, db_url: URL) -> None:
    unknown = cli(db_url, Path("/nonexistent"), "db", "downgrade", "f00d")
    assert unknown.exit_code == 1
    assert "cannot downgrade to 'f00d'" in unknown.output
    assert "Traceback" not in unknown.output
    assert cli(db_url, Path("/nonexistent"), "db", "downgrade", "base").exit_code == 0
    below = cli(db_url, Path("/nonexistent"), "db", "downgrade", "-1")
    assert below.exit_code == 1
    assert "cannot downgrade to '-1'" in below.output


def test_downgrade_while_a_job_holds_the_tables_is_refused(
    engine: Engine, db_url: URL, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(downgrade, "LOCK_TIMEOUT", "1s")
    with engine.connect() as job:  # a reader of evaluation_runs, as a running report is
        job.execute(text("SELECT count(*) FROM evaluation_runs"))
        result = cli(db_url, Path("/nonexistent"), "db", "downgrade", "0004")
        job.rollback()
    assert result.exit_code == 1
    assert "waited 1s for tables another session is using" in " ".join(result.output.split())
    assert schema.state(engine).at_head
