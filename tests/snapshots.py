"""Prepared worlds built once per test process and cloned for every later test that asks.

Ingesting Lund (SIFT on 15 photos), splitting it and indexing every cell costs seconds that
dozens of tests paid again for the same bytes. The first test of a process that asks for a
world builds it for real, through the same calls and assertions as before; the catalogue is
then copied into a template database (``CREATE DATABASE ... TEMPLATE``) and the data folder
into a snapshot folder. A later test gets its own database re-created from that template
under the name its fixtures gave it, and a copy of the folder — copied, not hard-linked,
because tests damage shards and index files in place to check they are caught.
"""

import shutil
import uuid
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from pathlib import Path

import psycopg
from pgtools import short_tmpdir
from sqlalchemy import Engine
from sqlalchemy.engine import URL


@dataclass(frozen=True)
class Snapshot:
    template: str  # database on the same server
    data: Path  # copy of the data folder


_taken: dict[Hashable, Snapshot] = {}


def _admin(url: URL) -> psycopg.Connection:
    """The maintenance database of ``url``'s server (a world's template lives beside it)."""
    libpq = url.set(drivername="postgresql", database="postgres")
    return psycopg.connect(libpq.render_as_string(hide_password=False), autocommit=True)


def _server(url: URL) -> Hashable:
    return (url.host, url.port, tuple(sorted(url.query.items())))


def _copy_data(src: Path, dest: Path) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copytree(src, dest, dirs_exist_ok=True, symlinks=True)


def _release(engine: Engine, url: URL, conn: psycopg.Connection) -> None:
    """No session may be connected to a database that is copied or dropped."""
    engine.dispose()
    conn.execute(
        "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
        "WHERE datname = %s AND pid <> pg_backend_pid()",
        (url.database,),
    )


def cloned(key: Hashable, engine: Engine, url: URL, data: Path, build: Callable[[], None]) -> None:
    """Leave the world ``key`` in the database of ``url`` and the folder ``data``: built by
    ``build()`` the first time in this process (on this server), cloned after that.

    ``url``'s database must hold nothing the world does not: it is re-created."""
    full_key = (_server(url), key)
    snap = _taken.get(full_key)
    if snap is not None and not snap.data.is_dir():
        snap = None  # its folder was removed under us (a /tmp cleaner): build it again
    if snap is None:
        build()
        template = "w_" + uuid.uuid4().hex[:12]
        folder = short_tmpdir("glw-")
        with _admin(url) as conn:
            _release(engine, url, conn)
            conn.execute(f'CREATE DATABASE "{template}" TEMPLATE "{url.database}"')
        _copy_data(data, folder)
        _taken[full_key] = Snapshot(template, folder)
        return
    with _admin(url) as conn:
        _release(engine, url, conn)
        conn.execute(f'DROP DATABASE IF EXISTS "{url.database}" WITH (FORCE)')
        conn.execute(f'CREATE DATABASE "{url.database}" TEMPLATE "{snap.template}"')
    _copy_data(snap.data, data)


def has(key: Hashable, url: URL) -> bool:
    return (_server(url), key) in _taken


def remove_all() -> None:
    """Remove this process's snapshot folders (conftest's pytest_unconfigure: xdist workers
    end without running atexit handlers). Their template databases go with the server."""
    for snap in _taken.values():
        shutil.rmtree(snap.data, ignore_errors=True)
    _taken.clear()
