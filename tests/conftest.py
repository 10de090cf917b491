"""Test fixtures: one throwaway PostGIS cluster per test session, a database per test.

The cluster is the tool's own embedded cluster (geolocate.embedded), started in a fresh
temporary folder, so the tests exercise exactly what users run — including running the
server as the `postgres` account when the tests run as root. Every test database is
cloned from a migrated template (CREATE DATABASE ... TEMPLATE), which takes a fraction of
a second and leaves no state behind.
"""

import os
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path

import psycopg
import pytest
from sqlalchemy import Engine
from sqlalchemy.engine import URL

from geolocate import schema
from geolocate.database import make_engine, parse_url
from geolocate.embedded import DB_USER, EmbeddedCluster

TEMPLATE_DB = "geolocate_template"


def short_tmpdir(prefix: str) -> Path:
    """A short folder under /tmp that the server account can enter (sockets need short paths)."""
    path = Path(tempfile.mkdtemp(prefix=prefix, dir="/tmp"))
    path.chmod(0o755)
    return path


@pytest.fixture(autouse=True)
def _clean_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """No GEOLOCATE_* variable of the developer's shell leaks into a test."""
    for name in list(os.environ):
        if name.startswith("GEOLOCATE_"):
            monkeypatch.delenv(name)


@pytest.fixture(scope="session")
def pg_cluster() -> Iterator[EmbeddedCluster]:
    root = short_tmpdir("glt-")
    cluster = EmbeddedCluster(root)
    cluster.start()
    try:
        yield cluster
    finally:
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)


def admin(cluster: EmbeddedCluster) -> psycopg.Connection:
    st = cluster.status()
    return psycopg.connect(
        host=str(st.socket_dir), port=st.port, user=DB_USER, dbname="postgres", autocommit=True
    )


def database_url(cluster: EmbeddedCluster, dbname: str) -> URL:
    return parse_url(cluster.url()).set(database=dbname)


def create_database(cluster: EmbeddedCluster, *, template: str | None = None) -> str:
    name = "t_" + uuid.uuid4().hex[:12]
    with admin(cluster) as conn:
        conn.execute(f'CREATE DATABASE "{name}"' + (f' TEMPLATE "{template}"' if template else ""))
    return name


def drop_database(cluster: EmbeddedCluster, name: str) -> None:
    with admin(cluster) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(scope="session")
def template_db(pg_cluster: EmbeddedCluster) -> str:
    """A database migrated to head, cloned by every test that needs the catalogue."""
    drop_database(pg_cluster, TEMPLATE_DB)
    with admin(pg_cluster) as conn:
        conn.execute(f'CREATE DATABASE "{TEMPLATE_DB}"')
    engine = make_engine(database_url(pg_cluster, TEMPLATE_DB))
    schema.upgrade(engine)
    engine.dispose()
    return TEMPLATE_DB


@pytest.fixture
def db_url(pg_cluster: EmbeddedCluster, template_db: str) -> Iterator[URL]:
    """URL of a fresh catalogue database at head, dropped after the test."""
    name = create_database(pg_cluster, template=template_db)
    try:
        yield database_url(pg_cluster, name)
    finally:
        drop_database(pg_cluster, name)


@pytest.fixture(scope="module")
def module_db_url(pg_cluster: EmbeddedCluster, template_db: str) -> Iterator[URL]:
    """A catalogue at head shared by the tests of one module (that ingest photos once)."""
    name = create_database(pg_cluster, template=template_db)
    try:
        yield database_url(pg_cluster, name)
    finally:
        drop_database(pg_cluster, name)


@pytest.fixture
def engine(db_url: URL) -> Iterator[Engine]:
    eng = make_engine(db_url)
    try:
        yield eng
    finally:
        eng.dispose()


@pytest.fixture
def empty_db_url(pg_cluster: EmbeddedCluster) -> Iterator[URL]:
    """URL of an empty database (no PostGIS, no schema)."""
    name = create_database(pg_cluster)
    try:
        yield database_url(pg_cluster, name)
    finally:
        drop_database(pg_cluster, name)


@pytest.fixture
def data_dir() -> Iterator[Path]:
    """A fresh data folder; any embedded server started in it is stopped afterwards."""
    root = short_tmpdir("gld-")
    try:
        yield root
    finally:
        EmbeddedCluster(root).stop()
        shutil.rmtree(root, ignore_errors=True)
