"""The tests' cloned worlds (snapshots.py) are the world a real build leaves: the same rows,
the same files, byte for byte, and a test that damages its copy damages nobody else's."""

from pathlib import Path

from flow import prepared
from pgtools import create_database, database_url, drop_database
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.database import make_engine
from geolocate.embedded import EmbeddedCluster

TABLES = ("collections", "images", "feature_shards", "cells", "cell_members", "cell_indexes")


def rows(engine: Engine) -> dict[str, list[tuple[object, ...]]]:
    with engine.connect() as conn:
        return {
            t: [tuple(r) for r in conn.execute(text(f"SELECT * FROM {t} ORDER BY 1, 2"))]
            for t in TABLES
        }


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def test_a_cloned_world_equals_the_built_one_and_is_its_own(
    pg_cluster: EmbeddedCluster, template_db: str, tmp_path: Path
) -> None:
    worlds: list[tuple[URL, Engine, Path]] = []

    def world() -> tuple[Engine, Path]:
        """Lund at n_max 6 in a fresh database: built (in this process, once) or cloned."""
        url = database_url(pg_cluster, create_database(pg_cluster, template=template_db))
        engine, data = make_engine(url), tmp_path / str(len(worlds))
        worlds.append((url, engine, data))
        prepared(engine, url, data, "lund", n_max=6)
        return engine, data

    try:
        first, data = world()
        second, copy = world()
        assert rows(first)["images"] and rows(second) == rows(first)
        built = files(data)
        assert any(name.startswith("indexes/") for name in built)
        assert files(copy) == built
        shard = next(copy.glob("features/collection-*/*.npy"))
        shard.write_bytes(b"damaged")  # in place, as the repair tests do
        with second.begin() as conn:
            conn.execute(text("DELETE FROM cell_indexes"))
        third, other = world()
        assert files(other) == built and files(data) == built
        assert rows(third) == rows(first)
    finally:
        for url, engine, _ in worlds:
            engine.dispose()
            drop_database(pg_cluster, url.database or "")
