"""collections list / delete and db gc, on real ingested photos and real indexes."""

import json
import shutil
from pathlib import Path

import pytest
from flow import cli
from photos import copy_photos, manifest, shared_data
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.catalogue import locks
from geolocate.catalogue.locks import Lock
from geolocate.housekeeping import gc
from geolocate.ingest import catalogue
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.ingest.worker import scan_item
from geolocate.workspace import Workspace

FAST = IngestOptions(max_side=512, max_features=300, workers=2)
NAMES = ["01.jpg", "03.jpg", "05.jpg", "07.jpg"]


def build(engine: Engine, db_url: URL, data: Path, name: str, photos: Path) -> None:
    """Ingest, cells (n_max 2: several cells), indexes and one evaluation run."""
    summary = ingest(Workspace(engine, data, name), [photos], FAST)
    assert summary.failures == []
    for args in (
        ["cells", "build", "-c", name, "--n-max", "2", "--min-radius", "1"],
        ["index", "build", "-c", name],
    ):
        done = cli(db_url, data, *args)
        assert done.exit_code == 0, done.output
    row = manifest("lund")["02.jpg"]
    queries = data / f"{name}-queries.csv"
    queries.write_text(
        f"path,lat,lon\n{shared_data() / 'lund' / row['path']},{row['lat']},{row['lon']}\n"
    )
    done = cli(db_url, data, "evaluate", "-c", name, "--queries", str(queries), "--json")
    assert done.exit_code == 0, done.output


def count(engine: Engine, sql: str) -> int:
    with engine.connect() as conn:
        return int(conn.execute(text(sql)).scalar_one())


@pytest.mark.slow
def test_list_and_delete_a_collection(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    data = tmp_path / "data"
    build(engine, db_url, data, "a", copy_photos("lund", tmp_path / "a", NAMES)[0].parent)
    build(engine, db_url, data, "b", copy_photos("lund", tmp_path / "b", NAMES[:2])[0].parent)

    listed = json.loads(cli(db_url, data, "collections", "list", "--json").stdout)
    assert [c["name"] for c in listed] == ["a", "b"]
    a = listed[0]
    assert a["n_images"] == 4 and a["n_cells"] > 1 and a["n_indexed_cells"] == a["n_cells"]
    assert a["n_runs"] == 1 and len(a["extent_wgs84"]) == 4
    table = cli(db_url, data, "collections", "list")
    assert table.exit_code == 0
    assert table.stdout.splitlines()[0].startswith("a  EPSG:32633  4 images (4 ready), 1,200 ")
    assert "1 run, extent 13.19" in table.stdout

    with engine.connect() as conn:
        a_id = conn.execute(text("SELECT id FROM collections WHERE name = 'a'")).scalar_one()
        a_cell = conn.execute(
            text("SELECT min(id) FROM cells WHERE collection_id = :c"), {"c": a_id}
        ).scalar_one()
    # Refused while another job holds one of the collection's locks: nothing deleted.
    for kind, key, job in ((Lock.SHARDS, a_id, "an ingest"),
                           (Lock.INDEX, a_cell, f"an index build of cell {a_cell}")):  # fmt: skip
        with engine.connect() as holder:
            held = holder.execution_options(isolation_level="AUTOCOMMIT")
            locks.lock(held, kind, key, shared=kind is Lock.SHARDS)  # as an ingest holds it
            refused = cli(db_url, data, "collections", "delete", "a", "--yes")
            locks.unlock(held, kind, key, shared=kind is Lock.SHARDS)  # pooled: not closed
        assert refused.exit_code == 3, refused.output
        assert f"collection 'a' is in use by {job} (PostgreSQL pid" in refused.output
        assert "nothing was deleted" in refused.output
        assert count(engine, "SELECT count(*) FROM images") == 6

    deleted = cli(db_url, data, "collections", "delete", "a", "--yes")
    assert deleted.exit_code == 0, deleted.output
    assert "deleted collection 'a'" in deleted.stdout
    assert "4 images" in deleted.stdout and "1 evaluation run" in deleted.stdout
    assert "4 feature shards" not in deleted.stdout  # one batch: one shard
    assert "1 feature shard" in deleted.stdout and "index folders" in deleted.stdout
    for table_name in ("images", "feature_shards", "evaluation_runs", "cell_sets", "cells"):
        remaining = count(engine, f"SELECT count(*) FROM {table_name} WHERE collection_id = {a_id}")
        assert remaining == 0, table_name
    assert count(engine, "SELECT count(*) FROM cell_indexes") > 0  # b's stay
    assert not (data / "features" / f"collection-{a_id}").exists()
    assert not (data / "indexes" / f"collection-{a_id}").exists()
    assert not (data / "evaluations" / "run-1").exists()  # a's run, in the data folder
    assert (data / "evaluations" / "run-2").is_dir()
    again = cli(db_url, data, "collections", "delete", "a", "--yes")
    assert again.exit_code == 1 and "collection 'a' does not exist (known: b)" in again.output
    # b still answers queries.
    query = cli(db_url, data, "query", str(shared_data() / "lund" / "images" / "02.jpg"), "-c", "b")
    assert query.exit_code == 0, query.output


@pytest.mark.slow
def test_gc_reclaims_what_no_row_points_to(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    data = tmp_path / "data"
    photos = copy_photos("lund", tmp_path / "p", NAMES)[0].parent
    build(engine, db_url, data, "c", photos)
    with engine.connect() as conn:
        col = conn.execute(text("SELECT id FROM collections")).scalar_one()
        in_service = [
            Path(p) for p in conn.execute(text("SELECT path FROM cell_indexes")).scalars()
        ]
    indexes = data / "indexes" / f"collection-{col}"
    cell_of_tmp = int(in_service[0].name.split(".")[0].removeprefix("cell-"))

    # What killed and overlapping jobs leave behind:
    shard = next((data / "features" / f"collection-{col}").glob("*.npy"))
    shutil.copyfile(shard, shard.with_name("0" * 32 + ".npy"))  # renamed, never committed
    shutil.copytree(data / in_service[0], indexes / f"cell-{cell_of_tmp}.dead00000000.tmp")
    shutil.copytree(data / in_service[1], indexes / "cell-999999.0123456789ab")  # no row
    (data / "features" / "collection-424242").mkdir(parents=True)  # a collection deleted by hand
    (data / "features" / "collection-424242" / "x.npy").write_bytes(b"x")
    partitions = indexes / "ikdt-young"  # another kind of index, in another layout
    partitions.mkdir()
    # Two overlapping ingests of the same photos: the one that lost wrote a shard that no
    # image points to (its rows were already there).
    items = [scan_item(i, FAST.max_pixels, True) for i in catalogue_items(photos)]
    from geolocate.features.store import write_shard
    from geolocate.ingest.worker import ExtractOptions, extract_item

    extracted = [extract_item(s, ExtractOptions(512, 300, FAST.max_pixels)) for s in items]
    import numpy as np

    features = np.concatenate([e.features for e in extracted])  # type: ignore[union-attr]
    lost = write_shard(data, col, features)
    with engine.begin() as conn:
        outcome = catalogue.commit_features(
            conn,
            col,
            lost,
            [(e.scanned, len(e.features), 0) for e in extracted],  # type: ignore[union-attr]
        )
    assert outcome.stored == []  # nothing of it is used

    # A build of cell_of_tmp is running: its .tmp folder is kept, whatever its age.
    with engine.connect() as holder:
        held = holder.execution_options(isolation_level="AUTOCOMMIT")
        locks.lock(held, Lock.INDEX, cell_of_tmp)
        dry = cli(db_url, data, "db", "gc", "--dry-run", "--json")
        locks.unlock(held, Lock.INDEX, cell_of_tmp)
    assert dry.exit_code == 0, dry.output
    found = {Path(o["path"]).name: o for o in json.loads(dry.stdout)["orphans"]}
    assert found[f"cell-{cell_of_tmp}.dead00000000.tmp"]["action"] == (
        f"kept: a build of cell {cell_of_tmp} holds its lock"
    )
    assert found["cell-999999.0123456789ab"]["action"] == "would remove"
    assert found["0" * 32 + ".npy"]["action"] == "would remove"
    assert found["collection-424242"]["action"] == "would remove"
    assert found[Path(lost.path).name]["kind"] == "shard no image uses"
    assert found["ikdt-young"]["action"] == "kept: younger than the grace period"
    assert (indexes / "cell-999999.0123456789ab").is_dir()  # a dry run removes nothing

    done = cli(db_url, data, "db", "gc")
    assert done.exit_code == 0, done.output
    assert not (indexes / f"cell-{cell_of_tmp}.dead00000000.tmp").exists()  # lock free now
    assert not (indexes / "cell-999999.0123456789ab").exists()
    assert not (data / "features" / "collection-424242").exists()
    assert not (data / lost.path).exists()
    assert not shard.with_name("0" * 32 + ".npy").exists()
    assert partitions.is_dir() and "reclaimed" in done.stdout
    assert all((data / p).is_dir() for p in in_service)
    assert count(engine, "SELECT count(*) FROM feature_shards") == 1
    # Everything in service still works.
    query = cli(db_url, data, "query", str(shared_data() / "lund" / "images" / "02.jpg"), "-c", "c")
    assert query.exit_code == 0 and "note:" not in query.stdout, query.output
    assert json.loads(cli(db_url, data, "db", "gc", "--json").stdout)["orphans"] == [
        {"path": str(partitions.relative_to(data)), "kind": "index folder no row names",
         "bytes": 0, "action": "kept: younger than the grace period"}
    ]  # fmt: skip


def test_a_new_kind_of_index_extends_the_referenced_folders(
    engine: Engine, db_url: URL, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = tmp_path / "data"
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO collections (name, srid) VALUES ('k', 32633)"))
        col = conn.execute(text("SELECT id FROM collections")).scalar_one()
    kept = data / "indexes" / f"collection-{col}" / "ikdt-1" / "part-0"
    kept.mkdir(parents=True)
    stale = data / "indexes" / f"collection-{col}" / "ikdt-0"
    stale.mkdir()
    rel = str(kept.relative_to(data))
    monkeypatch.setattr(
        gc, "INDEX_FOLDER_SOURCES", [*gc.INDEX_FOLDER_SOURCES, f"SELECT '{rel}' AS path"]
    )
    report = gc.collect(engine, data, grace_s=0)
    assert kept.is_dir() and not stale.exists()
    assert [o.path for o in report.orphans] == [str(stale.relative_to(data))]


def catalogue_items(photos: Path) -> list:  # type: ignore[type-arg]
    from geolocate.ingest.sources import Item

    return [Item(path=str(p)) for p in sorted(photos.glob("*.jpg"))]


@pytest.mark.slow
def test_index_build_reclaims_its_cells_leftovers(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    """A killed build's *.tmp folder and a complete folder it never committed are removed by
    the next build of that cell (under its lock); the folder in service stays."""
    data = tmp_path / "data"
    photos = copy_photos("lund", tmp_path / "p", NAMES)[0].parent
    build(engine, db_url, data, "c", photos)
    with engine.connect() as conn:
        cell, path = conn.execute(text("SELECT cell_id, path FROM cell_indexes LIMIT 1")).one()
    served = data / path
    killed = served.with_name(f"cell-{cell}.dead00000000.tmp")
    uncommitted = served.with_name(f"cell-{cell}.0123456789ab")
    neighbour = served.with_name(f"cell-{cell}0.0123456789ab")  # cell 10x: not this cell's
    for folder in (killed, uncommitted, neighbour):
        shutil.copytree(served, folder)
    done = cli(db_url, data, "index", "build", "-c", "c", "--cells", str(cell))
    assert done.exit_code == 0, done.output
    with engine.connect() as conn:
        now = conn.execute(text("SELECT path FROM cell_indexes WHERE cell_id = :c"), {"c": cell})
        current = data / now.scalar_one()
    assert current.is_dir() and not killed.exists() and not uncommitted.exists()
    assert neighbour.is_dir()
