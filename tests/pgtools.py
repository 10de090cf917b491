"""Throwaway databases on the test cluster, for conftest's fixtures and for tests that need
a catalogue shared by a whole module (import from here: two conftest.py files exist)."""

import tempfile
import uuid
from pathlib import Path

import psycopg
from sqlalchemy.engine import URL

from geolocate.database import parse_url
from geolocate.embedded import DB_USER, EmbeddedCluster


def short_tmpdir(prefix: str) -> Path:
    """A short folder under /tmp that the server account can enter (sockets need short paths)."""
    path = Path(tempfile.mkdtemp(prefix=prefix, dir="/tmp"))
    path.chmod(0o755)
    return path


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
