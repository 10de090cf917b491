"""The cluster's security model on real Dask processes: every socket of a cluster the tool
starts listens on loopback and speaks TLS (a plain or foreign client is refused), schedulers
are checked before any connection, certificates are made with private keys, and the
database password reaches workers through their environment, never inside a task."""

import inspect
import json
import pickle
import socket
import stat
import subprocess
import sys
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cloudpickle
import dask.config
import psutil
import pytest
from distributed import Client, LocalCluster
from distributed.protocol import deserialize
from distributed.protocol.serialize import Serialized
from distributed.security import Security
from typer.testing import CliRunner

from geolocate import schema
from geolocate.cli import app
from geolocate.database import make_engine, parse_url
from geolocate.distributed import cluster as local_cluster
from geolocate.distributed import tls
from geolocate.distributed.dask_engine import dask_executor
from geolocate.distributed.executor import open_executor
from geolocate.distributed.record import tls_dir
from geolocate.distributed.site import Site, make_site
from geolocate.distributed.tasks import SampleJob, sample_features
from geolocate.embedded import EmbeddedCluster

runner = CliRunner()
LOOPBACK = {"127.0.0.1", "::1"}


def listening(pids: list[int]) -> dict[int, list[tuple[str, int]]]:
    """Every listening inet socket of these processes and all their children."""
    procs = []
    for pid in pids:
        proc = psutil.Process(pid)
        procs += [proc, *proc.children(recursive=True)]
    return {
        p.pid: [
            (c.laddr.ip, c.laddr.port)
            for c in p.net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN
        ]
        for p in procs
        if p.is_running()
    }


def test_cluster_start_listens_on_loopback_only_and_speaks_tls_only(tmp_path: Path) -> None:
    data = tmp_path / "data"
    record = local_cluster.start(
        data, 2, database_url="postgresql://alice:pw-in-env@127.0.0.1:9/geolocate"
    )
    try:
        assert record.address.startswith("tls://127.0.0.1:")
        sockets = listening(record.pids())
        every = [addr for found in sockets.values() for addr in found]
        # scheduler comm + its HTTP server, each worker's comm, nanny and HTTP server
        assert len(every) >= 2 + 3 * 2, sockets
        assert {ip for ip, _port in every} <= LOOPBACK, sockets
        # the scheduler's HTTP server answers the health check and nothing else (no logs)
        comm = int(record.address.rsplit(":", 1)[1])
        [http] = [port for _ip, port in sockets[record.scheduler_pid] if port != comm]
        with urllib.request.urlopen(f"http://127.0.0.1:{http}/health", timeout=5) as answer:
            assert answer.status == 200
        for page in ("info/main/workers.html", "metrics", "info/main/logs.html"):
            with pytest.raises(urllib.error.HTTPError) as missing:
                urllib.request.urlopen(f"http://127.0.0.1:{http}/{page}", timeout=5)
            assert missing.value.code == 404, page
        folder = tls_dir(data)
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700
        for key in folder.glob("*.key"):
            assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
        assert not (folder / "ca.key").exists()  # nobody can sign another certificate
        # the password is in the workers' environment, not in the record
        workers = [psutil.Process(pid) for pid in record.worker_pids]
        for proc in workers:
            for child in proc.children(recursive=True):
                if "spawn_main" in " ".join(child.cmdline()):
                    assert "pw-in-env" in child.environ()["GEOLOCATE_DATABASE_URL"]
        assert "pw-in-env" not in (data / "cluster" / "cluster.json").read_text()
        # a plain-TCP client cannot talk to it, nor one with a certificate of another CA
        port = record.address.rsplit(":", 1)[1]
        with pytest.raises((OSError, TimeoutError)):
            Client(f"tcp://127.0.0.1:{port}", timeout=3, set_as_default=False)
        with pytest.raises((OSError, TimeoutError)):
            Client(record.address, timeout=3, set_as_default=False, security=Security.temporary())
        with Client(
            record.address, timeout=10, set_as_default=False, security=tls.client_security(folder)
        ) as client:
            assert client.submit(sum, [1, 2]).result() == 3
        status = runner.invoke(app, ["--data-dir", str(data), "cluster", "status", "--json"])
        assert status.exit_code == 0, status.output
    finally:
        local_cluster.stop(data)


def test_local_n_listens_on_loopback_only_and_speaks_tls(tmp_path: Path) -> None:
    site = make_site(tmp_path / "data")
    with dask_executor("local:2", site, False, 30.0) as executor:
        assert executor.address.startswith("tls://127.0.0.1:")
        sockets = listening([psutil.Process().pid])
        every = [addr for found in sockets.values() for addr in found]
        assert len(every) >= 2 + 3 * 2, sockets
        assert {ip for ip, _port in every} <= LOOPBACK, sockets
        port = executor.address.rsplit(":", 1)[1]
        with pytest.raises((OSError, TimeoutError)):
            Client(f"tcp://127.0.0.1:{port}", timeout=3, set_as_default=False)


def status(data: Path, *args: str, env: dict[str, str] | None = None) -> Any:
    return runner.invoke(app, ["--data-dir", str(data), "cluster", "status", *args], env=env)


@pytest.mark.parametrize(
    "spec", ["http://127.0.0.1:8787", "inproc://127.0.0.1/1/2", "ucx://127.0.0.1:8786"]
)
def test_unsupported_schedulers_are_refused_at_once(tmp_path: Path, spec: str) -> None:
    result = status(tmp_path, "--scheduler", spec)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    scheme = spec.split("://")[0]
    assert len(lines) == 1 and f"the {scheme}:// scheme is not supported" in lines[0]
    assert "tls://HOST:PORT" in lines[0]


def test_plain_tcp_to_another_host_needs_insecure(tmp_path: Path) -> None:
    # 0.0.0.0 is not loopback by its address (so it is "another host" here) while the
    # connection attempt itself stays on this machine.
    refused = status(tmp_path, "--scheduler", "tcp://0.0.0.0:9")
    assert refused.exit_code == 2, refused.output
    assert "refusing plain TCP to another host" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1
    risky = status(
        tmp_path, "--scheduler", "tcp://0.0.0.0:9", "--insecure",
        env={"GEOLOCATE_DASK_CONNECT_TIMEOUT_S": "2"},
    )  # fmt: skip
    lines = risky.stderr.strip().splitlines()
    assert lines[0].startswith("warning: --insecure: the Dask scheduler at tcp://0.0.0.0:9")
    assert "can run code" in lines[0]
    assert risky.exit_code == 1 and "cannot reach the Dask scheduler" in lines[-1]
    # loopback over plain TCP stays allowed (a scheduler of one's own), and says nothing
    local = status(tmp_path, "--scheduler", "tcp://127.0.0.1:9", env={
        "GEOLOCATE_DASK_CONNECT_TIMEOUT_S": "2"})  # fmt: skip
    assert local.exit_code == 1 and "warning" not in local.stderr
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in local.stderr


def test_tls_without_credentials_is_one_line(tmp_path: Path) -> None:
    result = status(tmp_path, "--scheduler", "tls://127.0.0.1:9")
    assert result.exit_code == 2, result.output
    assert "no TLS credentials for it" in result.stderr
    assert "DASK_DISTRIBUTED__COMM__TLS__CA_FILE" in result.stderr


def test_cluster_certs_writes_a_ca_and_private_keys_a_cluster_accepts(tmp_path: Path) -> None:
    folder = tmp_path / "certs"
    made = runner.invoke(app, ["cluster", "certs", str(folder), "--json"])
    assert made.exit_code == 0, made.output
    assert "DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY=" in made.stderr
    for name in ("ca.key", "scheduler.key", "worker.key", "client.key"):
        assert stat.S_IMODE((folder / name).stat().st_mode) == 0o600, name
    again = runner.invoke(app, ["cluster", "certs", str(folder)])
    assert again.exit_code == 2 and "already holds credentials" in again.stderr
    # a scheduler and worker with these certificates accept the client certificate
    files = {r: tls.role_files(folder, r) for r in tls.ROLES}
    security = Security(
        tls_ca_file=str(files["client"].ca),
        tls_scheduler_cert=str(files["scheduler"].cert),
        tls_scheduler_key=str(files["scheduler"].key),
        tls_worker_cert=str(files["worker"].cert),
        tls_worker_key=str(files["worker"].key),
        tls_client_cert=str(files["client"].cert),
        tls_client_key=str(files["client"].key),
        require_encryption=True,
    )
    with (
        LocalCluster(
            n_workers=1, processes=False, host="127.0.0.1", dashboard_address="127.0.0.1:0",
            security=security,
        ) as cluster,
        Client(cluster.scheduler_address, security=tls.client_security(folder),
               set_as_default=False, timeout=10) as client,
    ):  # fmt: skip
        assert cluster.scheduler_address.startswith("tls://")
        assert client.submit(sum, [2, 3]).result() == 5
        # a tls:// scheduler of one's own: the client certificate from Dask's configuration
        client_files = {
            "distributed.comm.tls.ca-file": str(files["client"].ca),
            "distributed.comm.tls.client.cert": str(files["client"].cert),
            "distributed.comm.tls.client.key": str(files["client"].key),
        }
        site = make_site(tmp_path / "data")
        with (
            dask.config.set(client_files),
            open_executor(str(cluster.scheduler_address), 1, site) as executor,
        ):
            assert len(executor.workers()) == 1


# -- the database password stays out of tasks -------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def password_db(data_dir: Path) -> Iterator[str]:
    """A catalogue that asks for a password over TCP (scram), as role alice."""
    pg = EmbeddedCluster(data_dir, tcp_port=free_port())
    pg.start()
    engine = make_engine(parse_url(pg.url()))
    try:
        schema.upgrade(engine)
        with engine.begin() as conn:
            conn.exec_driver_sql("CREATE ROLE alice LOGIN SUPERUSER PASSWORD 'pw-Zq81xT'")
        yield f"postgresql://alice:pw-Zq81xT@127.0.0.1:{pg.tcp_port}/geolocate"
    finally:
        engine.dispose()


def _recording(fn: Callable[..., Any], seen: list[bytes]) -> Callable[..., Any]:
    def record(kwargs: dict[str, Any]) -> None:
        """Pickle what arrived, a serialized graph unpacked first (its frames may be
        compressed): a str anywhere in it shows as its UTF-8 bytes."""
        for value in kwargs.values():
            if isinstance(value, Serialized):
                value = deserialize(value.header, value.frames)
            seen.append(cloudpickle.dumps(value))

    if inspect.iscoroutinefunction(fn):

        async def wrapped_async(*args: Any, **kwargs: Any) -> Any:
            record(kwargs)
            return await fn(*args, **kwargs)

        return wrapped_async

    def wrapped(*args: Any, **kwargs: Any) -> Any:
        record(kwargs)
        return fn(*args, **kwargs)

    return wrapped


def test_no_task_carries_the_database_password(password_db: str, data_dir: Path) -> None:
    url, password = password_db, b"pw-Zq81xT"
    site = make_site(data_dir, url)
    assert password not in pickle.dumps(site)
    with pytest.raises(ValueError, match="without the password"):
        Site(site.data_dir, site.data_id, url)
    # the workers hold the URL in their own environment, as `cluster start` sets it
    cluster = LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
        env={"GEOLOCATE_DATABASE_URL": url},
    )  # fmt: skip
    seen: list[bytes] = []
    scheduler = cluster.scheduler
    scheduler.stream_handlers["update-graph"] = _recording(
        scheduler.stream_handlers["update-graph"], seen
    )
    scheduler.handlers["broadcast"] = _recording(scheduler.handlers["broadcast"], seen)
    try:
        # the workers' setup check connects to the database with the password (scram)
        with open_executor(str(cluster.scheduler_address), 1, site, need_database=True) as executor:
            job = SampleJob(site, 0, (1, 2), 0, 1)
            [(chunk, desc)] = list(executor.map(sample_features, [job]))
            assert chunk == 0 and len(desc) == 0
            canary = executor.client.submit(len, "canary-4711").result()
            assert canary == len("canary-4711")
    finally:
        cluster.close()
    blob = b"".join(seen)
    assert b"canary-4711" in blob and b"sample_features" in blob  # the recorder sees tasks
    assert password not in blob


# -- cluster.json ---------------------------------------------------------------------------


def geolocate(data: Path, *args: str) -> "subprocess.Popen[str]":
    script = Path(sys.executable).with_name("geolocate")
    return subprocess.Popen(
        [str(script), "--data-dir", str(data), "cluster", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_two_starts_at_once_and_a_damaged_record(tmp_path: Path) -> None:
    data = tmp_path / "data"
    racing = [geolocate(data, "start", "-j", "1", "--json") for _ in range(2)]
    outcomes = [(p.wait(120), *p.communicate()) for p in racing]
    record = None
    try:
        assert sorted(rc for rc, _, _ in outcomes) == [0, 1], outcomes
        record = next(json.loads(out) for rc, out, _ in outcomes if rc == 0)
        refused = next(err for rc, _, err in outcomes if rc == 1)
        assert f"a cluster is already running at {record['address']}" in refused
        (data / "cluster" / "cluster.json").write_text('{"address": "tls://127.0.0.1:1", ')
        status = geolocate(data, "status")
        _, err = status.communicate(timeout=60)
        assert status.returncode == 1 and len(err.strip().splitlines()) == 1, err
        assert "cluster.json is damaged" in err and "geolocate cluster stop" in err
    finally:
        stop = geolocate(data, "stop")
        _, err = stop.communicate(timeout=120)
    assert stop.returncode == 0, err
    assert "the cluster record was damaged: ended its processes" in err
    assert record is not None
    pids = [record["scheduler_pid"], *record["worker_pids"]]
    assert not [p for p in pids if psutil.pid_exists(p) and psutil.Process(p).status() != "zombie"]
    assert not (data / "cluster" / "cluster.json").exists()
