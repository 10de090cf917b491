"""Test fixtures: one throwaway PostGIS cluster per test session, a database per test.

The cluster is the tool's own embedded cluster (geolocate.embedded), started in a fresh
temporary folder, so the tests exercise exactly what users run — including running the
server as the `postgres` account when the tests run as root. Every test database is
cloned from a migrated template (CREATE DATABASE ... TEMPLATE), which takes a fraction of
a second and leaves no state behind.
"""

import contextlib
import os
import shutil
from collections.abc import Generator, Iterator
from pathlib import Path

import psutil
import pytest
import snapshots
from pgtools import admin, create_database, database_url, drop_database, short_tmpdir
from sqlalchemy import Engine
from sqlalchemy.engine import URL

from geolocate import schema
from geolocate.database import make_engine
from geolocate.embedded import EmbeddedCluster

TEMPLATE_DB = "geolocate_template"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--cpu-durations",
        type=int,
        default=None,
        metavar="N",
        help="show the N tests that used the most CPU (the test process, its pools, "
        "subprocesses and Dask workers, and the test PostGIS; 0: all): unlike --durations, "
        "it barely moves when other work shares the machine",
    )


_cpu_used: dict[str, float] = {}
_servers: list[int] = []  # the test PostGIS's postmaster: its backends' CPU counts too


def _cpu_now() -> float:
    """CPU seconds of this process tree and the test server's: each live process's own and
    what it reaped (pool workers are the forkserver's children, not ours)."""
    roots = [psutil.Process()]
    for pid in _servers:
        with contextlib.suppress(psutil.Error):
            roots.append(psutil.Process(pid))
    seen: set[int] = set()
    total = 0.0
    for root in roots:
        procs = [root]
        with contextlib.suppress(psutil.Error):
            procs += root.children(recursive=True)
        for proc in procs:
            if proc.pid in seen:
                continue
            seen.add(proc.pid)
            with contextlib.suppress(psutil.Error):
                t = proc.cpu_times()
                total += t.user + t.system + t.children_user + t.children_system
    return total


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item) -> Generator[None]:
    if item.config.getoption("--cpu-durations") is None:
        yield
        return
    start = _cpu_now()
    yield
    _cpu_used[item.nodeid] = _cpu_now() - start


def pytest_terminal_summary(terminalreporter, config: pytest.Config) -> None:  # type: ignore[no-untyped-def]
    n = config.getoption("--cpu-durations")
    if n is None or not _cpu_used:  # under xdist the workers hold the numbers: run -n 0
        return
    ranked = sorted(_cpu_used.items(), key=lambda kv: -kv[1])
    terminalreporter.write_sep("=", f"most CPU per test (total {sum(_cpu_used.values()):.1f} s)")
    for nodeid, seconds in ranked[: n or None]:
        terminalreporter.write_line(f"{seconds:8.2f}s cpu  {nodeid}")


def pytest_unconfigure(config: pytest.Config) -> None:
    snapshots.remove_all()


def pytest_configure(config: pytest.Config) -> None:
    """pytest-xdist's workers get COLUMNS=80; the CLI's consoles, made when the test modules
    import them, would keep that width and wrap a table that a test widens for one call
    (``env={"COLUMNS": ...}``). Without it their width follows each call's environment."""
    os.environ.pop("COLUMNS", None)
    os.environ.pop("LINES", None)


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
    pid = cluster.status().pid
    if pid is not None:
        _servers.append(pid)
    try:
        yield cluster
    finally:
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)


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
