"""The embedded PostGIS cluster: lifecycle, persistence, crash recovery, bad setups."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psycopg
import pytest

from geolocate.embedded import DB_NAME, DB_USER, EmbeddedCluster
from geolocate.errors import DataDirError, PostgisNotInstalled, PostgresNotInstalled
from geolocate.pginstall import PostgresInstall, check_postgis, find_postgres


def connect(cluster: EmbeddedCluster) -> psycopg.Connection:
    st = cluster.status()
    return psycopg.connect(
        host=str(st.socket_dir), port=st.port, user=DB_USER, dbname=DB_NAME, autocommit=True
    )


def wait_until_gone(pid: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    raise AssertionError(f"process {pid} still alive")


def test_fresh_start_persists_rows_across_restart(data_dir: Path) -> None:
    cluster = EmbeddedCluster(data_dir)
    assert not cluster.initialized
    assert cluster.start() is True
    st = cluster.status()
    assert st.running and st.socket_dir == data_dir / "pg" / "run"
    assert st.listen_addresses in (None, "")  # no TCP unless asked
    with connect(cluster) as conn:
        assert conn.execute("SELECT postgis_lib_version()").fetchone() is not None
        conn.execute("CREATE TABLE kept (v text)")
        conn.execute("INSERT INTO kept VALUES ('still here')")
    assert cluster.stop() is True
    assert not cluster.status().running
    assert cluster.start() is True
    with connect(cluster) as conn:
        assert conn.execute("SELECT v FROM kept").fetchall() == [("still here",)]


def test_start_twice_and_stop_when_stopped_are_harmless(data_dir: Path) -> None:
    cluster = EmbeddedCluster(data_dir)
    assert cluster.stop() is False  # never initialised
    assert cluster.start() is True
    pid = cluster.status().pid
    assert cluster.start() is False
    assert cluster.status().pid == pid
    assert cluster.stop() is True
    assert cluster.stop() is False


@pytest.mark.slow
def test_concurrent_starts_share_one_server(data_dir: Path) -> None:
    code = (
        "import sys; from pathlib import Path; from geolocate.embedded import EmbeddedCluster;"
        "EmbeddedCluster(Path(sys.argv[1])).start()"
    )
    procs = [
        subprocess.Popen([sys.executable, "-c", code, str(data_dir)], stderr=subprocess.PIPE)
        for _ in range(3)
    ]
    for proc in procs:
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err.decode()
    cluster = EmbeddedCluster(data_dir)
    assert cluster.status().running
    with connect(cluster) as conn:
        (servers,) = conn.execute(
            "SELECT count(*) FROM pg_stat_activity WHERE backend_type = 'checkpointer'"
        ).fetchone()  # type: ignore[misc]
        assert servers == 1


@pytest.mark.slow
def test_processes_preparing_one_data_dir_at_once_never_collide(data_dir: Path) -> None:
    """The probe: two commands starting together failed with "data dir ... is not writable
    (No such file or directory)" — both wrote and removed one shared probe file."""
    code = (
        "import sys; from pathlib import Path; from geolocate.embedded import EmbeddedCluster;"
        "c = EmbeddedCluster(Path(sys.argv[1]));"
        "[c._prepare_root() for _ in range(int(sys.argv[2]))]"
    )
    rounds = "40" if os.geteuid() == 0 else "400"  # as root each round also runs runuser
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code, str(data_dir), rounds], stderr=subprocess.PIPE
        )
        for _ in range(4)
    ]
    errors = [proc.communicate(timeout=120)[1].decode() for proc in procs]
    assert [proc.returncode for proc in procs] == [0, 0, 0, 0], errors
    assert not [p for p in (data_dir / "pg").iterdir() if p.name.startswith(".write-test")]


@pytest.mark.slow
def test_restart_after_kill_9_with_stale_pid_file(data_dir: Path) -> None:
    cluster = EmbeddedCluster(data_dir)
    cluster.start()
    with connect(cluster) as conn:
        conn.execute("CREATE TABLE t (v int)")
        conn.execute("INSERT INTO t VALUES (42)")
    pid = cluster.status().pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    wait_until_gone(pid)
    assert (cluster.pgdata / "postmaster.pid").exists()  # left behind by the crash
    assert not cluster.status().running
    assert cluster.start() is True
    with connect(cluster) as conn:
        assert conn.execute("SELECT v FROM t").fetchall() == [(42,)]


@pytest.mark.slow
def test_pid_file_naming_an_unrelated_live_process_is_stale(data_dir: Path) -> None:
    cluster = EmbeddedCluster(data_dir)
    cluster.start()
    cluster.stop()
    sleeper = subprocess.Popen(["sleep", "60"])
    try:
        # What a crash leaves when the server's old PID now belongs to another program.
        (cluster.pgdata / "postmaster.pid").write_text(f"{sleeper.pid}\n{cluster.pgdata}\n")
        assert not cluster.status().running
        assert cluster.start() is True
        assert cluster.status().pid != sleeper.pid
    finally:
        sleeper.kill()


# These two use the short data_dir folder, not tmp_path: under pytest-xdist tmp_path is deep
# enough that the socket-length check would refuse the path before the check under test.
def test_data_dir_that_cannot_be_created_is_named(data_dir: Path) -> None:
    blocker = data_dir / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(DataDirError) as err:
        EmbeddedCluster(blocker / "data").start()
    assert str(blocker / "data") in str(err.value)
    assert "--data-dir" in str(err.value)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through permission bits")
def test_read_only_data_dir_is_named(tmp_path: Path) -> None:
    tmp_path.chmod(0o500)
    try:
        with pytest.raises(DataDirError, match="not writable"):
            EmbeddedCluster(tmp_path / "data").start()
    finally:
        tmp_path.chmod(0o700)


@pytest.mark.skipif(os.geteuid() != 0, reason="only root hands the server to 'postgres'")
def test_data_dir_the_server_account_cannot_enter(data_dir: Path) -> None:
    private = data_dir / "private"
    private.mkdir(mode=0o700)
    with pytest.raises(DataDirError, match="cannot be reached by the 'postgres' account"):
        EmbeddedCluster(private / "data").start()


def test_socket_path_too_long_is_refused() -> None:
    deep = Path("/tmp") / ("d" * 120)
    with pytest.raises(DataDirError, match="too deep for a Unix socket"):
        EmbeddedCluster(deep).start()
    assert not deep.exists()  # refused before anything was written


def test_missing_server_binaries_name_the_install_command(tmp_path: Path) -> None:
    with pytest.raises(PostgresNotInstalled) as err:
        find_postgres(tmp_path)
    assert str(tmp_path) in str(err.value)
    assert "apt-get install postgresql" in str(err.value)


def test_missing_postgis_names_the_package(tmp_path: Path) -> None:
    real = find_postgres()
    without_postgis = PostgresInstall(real.bindir, real.major, sharedir=tmp_path)
    with pytest.raises(PostgisNotInstalled) as err:
        check_postgis(without_postgis)
    assert f"postgresql-{real.major}-postgis-3" in str(err.value)
    check_postgis(real)  # the real installation has it


@pytest.mark.slow
def test_tcp_port_listens_on_localhost_with_password(data_dir: Path) -> None:
    cluster = EmbeddedCluster(data_dir, tcp_port=55432 + os.getpid() % 1000)
    cluster.start()
    url = cluster.url()
    assert url.startswith("postgresql://geolocate:") and "@127.0.0.1:" in url
    with psycopg.connect(url) as conn:
        assert conn.execute("SELECT 1").fetchone() == (1,)
    wrong = url.replace(cluster.password_file.read_text().strip(), "wrong-password")
    with pytest.raises(psycopg.OperationalError, match="password authentication failed"):
        psycopg.connect(wrong)
