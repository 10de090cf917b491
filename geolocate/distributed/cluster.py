"""`geolocate cluster start|status|stop`: a local Dask cluster that outlives the command.

``start`` launches ``dask scheduler`` and N ``dask worker --nthreads 1 --preload
geolocate.distributed.worker`` processes detached from the terminal (their own sessions),
waits until every worker has joined, and records the address, pids and log files in
``<data folder>/cluster/cluster.json`` (see record.py). Commands use it with ``--scheduler
cluster`` (or its address); it is never used implicitly. ``stop`` shuts the scheduler and its
workers down and makes sure every recorded process is gone.

Every socket of the cluster listens on 127.0.0.1 (comm, nanny and HTTP servers alike) and
speaks TLS with certificates made for this start in ``cluster/tls`` (0600 keys, no CA key
kept): another local user can reach the ports but cannot join or send a message. The
database URL, password included, reaches the workers through their environment only.
"""

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import suppress
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import psutil
from distributed import Client

from geolocate.distributed import tls
from geolocate.distributed.record import (
    ClusterRecord,
    DamagedRecord,
    cluster_dir,
    found_pids,
    is_dask,
    locked,
    read_record,
    remove_record,
    tls_dir,
    write_record,
)
from geolocate.distributed.worker import resident_report
from geolocate.errors import ClusterError

if TYPE_CHECKING:
    from distributed.security import Security

LOOPBACK = "127.0.0.1"
# The scheduler's and workers' HTTP servers always start (--no-dashboard only drops the
# dashboard pages): on loopback, and serving the health check alone, not logs or /info.
HTTP_ROUTES = "['distributed.http.health']"


def recorded_address(data_dir: Path) -> str:
    """The address of the cluster `geolocate cluster start` runs for this data folder."""
    record = read_record(data_dir)
    if record is None:
        raise ClusterError(
            f"no cluster was started from the data folder {data_dir}: run "
            "`geolocate cluster start -j N` first, or give --scheduler tls://HOST:PORT"
        )
    return record.address


def _spawn(args: list[str], log: Path, env: dict[str, str]) -> subprocess.Popen[bytes]:
    with open(log, "ab") as handle:
        return subprocess.Popen(
            [sys.executable, "-m", *args],
            stdin=subprocess.DEVNULL,
            stdout=handle,
            stderr=handle,
            env=env,
            start_new_session=True,  # survives the command and a Ctrl-C in its terminal
        )


def _tail(log: Path, lines: int = 3) -> str:
    try:
        text = log.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(text[-lines:])


def start(
    data_dir: Path,
    n_workers: int,
    *,
    port: int = 0,
    cache_mb: int = 4096,
    database_url: str | None = None,
    timeout_s: float = 60.0,
) -> ClusterRecord:
    """Start a scheduler and ``n_workers`` one-thread workers; return what was recorded.

    ``database_url``: put in the workers' environment (GEOLOCATE_DATABASE_URL), where tasks
    find its password; tasks carry the URL without it.
    """
    if n_workers < 1:
        raise ClusterError("a cluster needs at least one worker (-j 1 or more)")
    with locked(data_dir):
        try:
            old = read_record(data_dir)
        except DamagedRecord as exc:
            raise ClusterError(f"{exc}, then start again") from None
        if old is not None and any(is_dask(pid) for pid in old.pids()):
            raise ClusterError(
                f"a cluster is already running at {old.address} (pids "
                f"{', '.join(map(str, old.pids()))}): `geolocate cluster stop` first"
            )
        record = _start_locked(data_dir, n_workers, port, cache_mb, database_url, timeout_s)
    try:
        with Client(
            record.address,
            timeout=timeout_s,
            set_as_default=False,
            security=tls.client_security(tls_dir(data_dir)),
        ) as client:
            client.wait_for_workers(n_workers, timeout=max(1.0, timeout_s))
    except Exception as exc:
        stop(data_dir)
        raise ClusterError(
            f"the cluster at {record.address} did not get its {n_workers} workers ({exc}); "
            f"see the logs in {cluster_dir(data_dir)}"
        ) from None
    return record


def _start_locked(
    data_dir: Path,
    n_workers: int,
    port: int,
    cache_mb: int,
    database_url: str | None,
    timeout_s: float,
) -> ClusterRecord:
    folder = cluster_dir(data_dir)
    creds = tls.make_credentials(tls_dir(data_dir), keep_ca_key=False)
    scheduler_file = folder / "scheduler.json"
    scheduler_file.unlink(missing_ok=True)
    env = {
        **os.environ,
        "GEOLOCATE_WORKER_CACHE_MB": str(cache_mb),
        "DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION": "True",
        "DASK_DISTRIBUTED__SCHEDULER__HTTP__ROUTES": HTTP_ROUTES,
        "DASK_DISTRIBUTED__WORKER__HTTP__ROUTES": HTTP_ROUTES,
    }
    if database_url is not None:
        env["GEOLOCATE_DATABASE_URL"] = database_url

    def with_tls(role: str) -> list[str]:
        files = creds[role]
        return ["--tls-ca-file", str(files.ca), "--tls-cert", str(files.cert),
                "--tls-key", str(files.key)]  # fmt: skip

    log = folder / "scheduler.log"
    scheduler = _spawn(
        ["distributed.cli.dask_scheduler", "--host", LOOPBACK, "--port", str(port),
         "--protocol", "tls", *with_tls("scheduler"), "--scheduler-file", str(scheduler_file),
         "--no-dashboard", "--dashboard-address", f"{LOOPBACK}:0"],
        log, env,
    )  # fmt: skip
    deadline = time.monotonic() + timeout_s
    while not scheduler_file.is_file():
        if scheduler.poll() is not None or time.monotonic() > deadline:
            scheduler.kill()
            raise ClusterError(f"the Dask scheduler did not start: {_tail(log)} (log: {log})")
        time.sleep(0.1)
    address = str(json.loads(scheduler_file.read_text())["address"])
    memory = max(psutil.virtual_memory().total // n_workers, 256 << 20)
    workers, logs = [], [str(log)]
    for i in range(n_workers):
        wlog = folder / f"worker-{i}.log"
        logs.append(str(wlog))
        args = ["distributed.cli.dask_worker", address, "--host", LOOPBACK,
                *with_tls("worker"), "--nthreads", "1", "--name", f"geolocate-{i}",
                "--memory-limit", str(memory), "--preload", "geolocate.distributed.worker",
                "--no-dashboard", "--dashboard-address", f"{LOOPBACK}:0",
                "--local-directory", str(folder / "work")]  # fmt: skip
        workers.append(_spawn(args, wlog, env))
    record = ClusterRecord(
        address, scheduler.pid, [w.pid for w in workers], n_workers, time.time(), logs
    )
    write_record(data_dir, record)
    return record


def status(
    address: str, timeout_s: float = 10.0, security: "Security | None" = None
) -> dict[str, Any]:
    """Workers and, per worker, the indexes it holds resident and their bytes."""
    from geolocate.distributed.dask_engine import connect

    client = connect(address, timeout_s, security)
    try:
        info = client.scheduler_info(n_workers=-1)
        reports = client.run(resident_report, on_error="return")
    finally:
        client.close()
    workers = []
    for addr, w in sorted(info["workers"].items(), key=lambda kv: str(kv[1].get("name"))):
        report = reports.get(addr, {})
        if isinstance(report, BaseException):
            report = {"error": str(report)}
        workers.append(
            {
                "address": addr,
                "name": str(w.get("name")),
                "nthreads": w.get("nthreads"),
                "memory_limit": w.get("memory_limit"),
                **report,
            }
        )
    return {"address": address, "n_workers": len(workers), "workers": workers}


def _end(pids: list[int], timeout_s: float, asked: bool = True) -> None:
    """Wait for the processes to exit (``asked``: they were told to shut down); then
    SIGTERM, then SIGKILL their process groups."""
    for sig in (
        (None, signal.SIGTERM, signal.SIGKILL) if asked else (signal.SIGTERM, signal.SIGKILL)
    ):
        alive = [p for p in pids if is_dask(p)]
        if not alive:
            return
        for pid in alive:
            if sig is not None:
                with suppress(ProcessLookupError, PermissionError):
                    os.killpg(pid, sig)  # each was started in its own session: its group
        with suppress(psutil.NoSuchProcess):
            psutil.wait_procs([psutil.Process(p) for p in alive], timeout=timeout_s)


@dataclass(frozen=True)
class Stopped:
    record: ClusterRecord | None  # None: no record, or a damaged one
    pids: list[int]  # what was ended (or had already exited)
    damaged: bool = False


def stop(data_dir: Path, timeout_s: float = 10.0) -> Stopped | None:
    """Shut the recorded cluster down; None when none was recorded.

    With a damaged record the cluster's processes are found by their command lines (each
    names a file in the cluster folder) and ended, and the record is removed.
    """
    if not cluster_dir(data_dir).is_dir():
        return None  # never started here: make no folder
    with locked(data_dir):
        try:
            record = read_record(data_dir)
        except DamagedRecord:
            record = None
            pids = found_pids(data_dir)
        else:
            if record is None:
                return None
            pids = sorted({*record.pids(), *found_pids(data_dir)})
        asked = False
        if record is not None:
            try:
                with Client(
                    record.address,
                    timeout=3,
                    set_as_default=False,
                    security=tls.client_security(tls_dir(data_dir)),
                ) as client:
                    client.shutdown()
                asked = True
            except Exception:  # already gone, or half: the pids below are ended either way
                pass
        _end(pids, timeout_s, asked)
        remove_record(data_dir)
    return Stopped(record, pids, damaged=record is None)
