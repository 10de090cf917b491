"""`geolocate features repair`: the way back from a damaged or missing feature shard."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from flow import cli, prepared
from photos import manifest, shared_data
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.features.store import open_shard


def features_by_image(engine: Engine, data: Path) -> dict[int, np.ndarray]:
    with engine.connect() as conn:
        rows = conn.execute(
            text(
                "SELECT i.id, i.n_features, i.shard_offset, s.path FROM images i "
                "JOIN feature_shards s ON s.id = i.shard_id ORDER BY i.id"
            )
        ).all()
    return {
        r.id: np.array(open_shard(data, r.path)[r.shard_offset : r.shard_offset + r.n_features])
        for r in rows
    }


def answer(db_url: URL, data: Path, photo: Path) -> dict[str, object]:
    result = cli(db_url, data, "query", str(photo), "-c", "lund", "--json")
    assert result.exit_code == 0, result.output
    found = json.loads(result.stdout)
    return {"results": found["results"], "estimate": found["estimate"]}


@pytest.mark.slow
def test_flipped_bytes_in_a_shard_repair_then_rebuild_gives_the_same_answers(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=6)
    rows = manifest("lund").values()
    query = next(shared_data() / "lund" / r["path"] for r in rows if r["role"] == "query")
    before = answer(db_url, tmp_path, query)
    original = features_by_image(engine, tmp_path)
    with engine.connect() as conn:
        shard = conn.execute(text("SELECT path FROM feature_shards")).scalars().first()
    raw = bytearray((tmp_path / shard).read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (tmp_path / shard).write_bytes(bytes(raw))

    broken = cli(db_url, tmp_path, "index", "build", "-c", "lund", "--cells", "all")
    assert broken.exit_code == 1
    assert "does not match its checksum" in broken.output
    assert "geolocate features repair" in " ".join(broken.output.split())

    repaired = cli(db_url, tmp_path, "features", "repair", "-c", "lund", "-j", "2", "--json")
    assert repaired.exit_code == 0, repaired.output
    report = json.loads(repaired.stdout)
    assert report["damaged_shards"] == {shard: "does not match its checksum"}
    assert report["repaired_images"] == len(original) and report["photos_gone"] == []
    assert not (tmp_path / shard).exists()
    again = features_by_image(engine, tmp_path)  # same ids, the same records re-extracted
    assert again.keys() == original.keys()
    assert all(np.array_equal(again[i], original[i]) for i in original)

    rebuilt = cli(db_url, tmp_path, "index", "build", "-c", "lund", "--cells", "all", "--json")
    assert rebuilt.exit_code == 0, rebuilt.output
    assert {r["status"] for r in json.loads(rebuilt.stdout)} == {"built"}
    # The same features and FLANN's seed: the same trees, the same answer, score for score.
    assert answer(db_url, tmp_path, query) == before

    clean = cli(db_url, tmp_path, "features", "repair", "-c", "lund")
    assert clean.exit_code == 0 and "matches its checksum" in clean.output


def test_missing_shard_and_a_photo_gone(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    names = sorted(n for n, r in manifest("lund").items() if r["role"] == "db")[:4]
    photos = tmp_path / "photos"
    photos.mkdir()
    for name in names:
        shutil.copyfile(shared_data() / "lund" / manifest("lund")[name]["path"], photos / name)
    data = tmp_path / "data"
    ingested = cli(db_url, data, "ingest", str(photos), "-c", "lund", "--batch-size", "2", "-q")
    assert ingested.exit_code == 0, ingested.output
    with engine.connect() as conn:
        shard, first, second = conn.execute(
            text(
                "SELECT s.path, min(i.source_path), max(i.source_path) FROM feature_shards s "
                "JOIN images i ON i.shard_id = s.id GROUP BY s.path ORDER BY s.path LIMIT 1"
            )
        ).one()
        ids = dict(conn.execute(text("SELECT source_path, id FROM images")).all())
    (data / shard).unlink()
    held = tmp_path / "held.jpg"
    shutil.move(first, held)

    result = cli(db_url, data, "features", "repair", "-c", "lund")
    assert result.exit_code == 3, result.output
    assert f"shard {shard}: missing" in result.output
    assert f"photo gone: {first}: missing" in result.output
    assert "geolocate features extract -c lund" in " ".join(result.output.split())
    with engine.connect() as conn:
        state = dict(conn.execute(text("SELECT source_path, n_features FROM images")).all())
    assert state[first] is None and state[second] > 0
    assert cli(db_url, data, "cells", "build", "-c", "lund", "--n-max", "100").exit_code == 0
    assert cli(db_url, data, "index", "build", "-c", "lund").exit_code == 0

    shutil.move(held, first)  # the photo is back: features extract completes the same row
    assert cli(db_url, data, "features", "extract", "-c", "lund", "-q").exit_code == 0
    with engine.connect() as conn:
        after = dict(conn.execute(text("SELECT source_path, id FROM images")).all())
        n = conn.execute(
            text("SELECT n_features FROM images WHERE source_path = :p"), {"p": first}
        ).scalar_one()
    assert after == ids and n > 0
