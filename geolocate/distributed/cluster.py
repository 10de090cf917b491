"""`geolocate cluster start|status|stop`: a local Dask cluster that outlives the command.

``start`` launches ``dask scheduler`` and N ``dask worker --nthreads 1 --preload
geolocate.distributed.worker`` processes detached from the terminal (their own sessions),
waits until every worker has joined, and records the address, pids and log files in
``<data folder>/cluster/cluster.json``. Commands use it with ``--scheduler cluster`` (or its
address); it is never used implicitly. ``stop`` shuts the scheduler and its workers down
and makes sure every recorded process is gone.
"""

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import suppress
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import psutil
from distributed import Client

from geolocate.distributed.worker import resident_report
from geolocate.errors import ClusterError

STATE_FILE = "cluster.json"


@dataclass(frozen=True)
class ClusterRecord:
    address: str
    scheduler_pid: int
    worker_pids: list[int]
    n_workers: int
    started_at: float
    logs: list[str] = field(default_factory=list)

    def pids(self) -> list[int]:
        return [self.scheduler_pid, *self.worker_pids]


def cluster_dir(data_dir: Path) -> Path:
    return data_dir / "cluster"


def read_record(data_dir: Path) -> ClusterRecord | None:
    path = cluster_dir(data_dir) / STATE_FILE
    if not path.is_file():
        return None
    return ClusterRecord(**json.loads(path.read_text()))


def recorded_address(data_dir: Path) -> str:
    """The address of the cluster `geolocate cluster start` runs for this data folder."""
    record = read_record(data_dir)
    if record is None:
        raise ClusterError(
            f"no cluster was started from the data folder {data_dir}: run "
            "`geolocate cluster start -j N` first, or give --scheduler tcp://HOST:PORT"
        )
    return record.address


def _ours(pid: int) -> bool:
    """A recorded pid that still runs a Dask process (pids are reused after a reboot)."""
    try:
        return "distributed.cli" in " ".join(psutil.Process(pid).cmdline())
    except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
        return False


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
    host: str = "127.0.0.1",
    port: int = 0,
    cache_mb: int = 4096,
    timeout_s: float = 60.0,
) -> ClusterRecord:
    """Start a scheduler and ``n_workers`` one-thread workers; return what was recorded."""
    if n_workers < 1:
        raise ClusterError("a cluster needs at least one worker (-j 1 or more)")
    old = read_record(data_dir)
    if old is not None and any(_ours(pid) for pid in old.pids()):
        raise ClusterError(
            f"a cluster is already running at {old.address} (pids "
            f"{', '.join(map(str, old.pids()))}): `geolocate cluster stop` first"
        )
    folder = cluster_dir(data_dir)
    folder.mkdir(parents=True, exist_ok=True)
    scheduler_file = folder / "scheduler.json"
    scheduler_file.unlink(missing_ok=True)
    env = {**os.environ, "GEOLOCATE_WORKER_CACHE_MB": str(cache_mb)}
    log = folder / "scheduler.log"
    scheduler = _spawn(
        ["distributed.cli.dask_scheduler", "--host", host, "--port", str(port),
         "--scheduler-file", str(scheduler_file), "--no-dashboard"],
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
        workers.append(
            _spawn(
                [
                    "distributed.cli.dask_worker",
                    address,
                    "--nthreads",
                    "1",
                    "--name",
                    f"geolocate-{i}",
                    "--memory-limit",
                    str(memory),
                    "--preload",
                    "geolocate.distributed.worker",
                    "--no-dashboard",
                    "--local-directory",
                    str(folder / "work"),
                ],
                wlog,
                env,
            )
        )
    record = ClusterRecord(
        address, scheduler.pid, [w.pid for w in workers], n_workers, time.time(), logs
    )
    (folder / STATE_FILE).write_text(json.dumps(asdict(record), indent=1))
    try:
        with Client(address, timeout=timeout_s, set_as_default=False) as client:
            client.wait_for_workers(n_workers, timeout=max(1.0, deadline - time.monotonic()))
    except Exception as exc:
        stop(data_dir)
        raise ClusterError(
            f"the cluster at {address} did not get its {n_workers} workers ({exc}); "
            f"see the logs in {folder}"
        ) from None
    return record


def status(address: str, timeout_s: float = 10.0) -> dict[str, Any]:
    """Workers and, per worker, the indexes it holds resident and their bytes."""
    from geolocate.distributed.dask_engine import connect

    client = connect(address, timeout_s)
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


def _end(pids: list[int], timeout_s: float) -> None:
    """Wait for the processes to exit; then SIGTERM, then SIGKILL their process groups."""
    for sig in (None, signal.SIGTERM, signal.SIGKILL):
        alive = [p for p in pids if _ours(p)]
        if not alive:
            return
        for pid in alive:
            if sig is not None:
                with suppress(ProcessLookupError, PermissionError):
                    os.killpg(pid, sig)  # each was started in its own session: its group
        with suppress(psutil.NoSuchProcess):
            psutil.wait_procs([psutil.Process(p) for p in alive], timeout=timeout_s)


def stop(data_dir: Path, timeout_s: float = 10.0) -> ClusterRecord | None:
    """Shut the recorded cluster down; None when none was recorded."""
    record = read_record(data_dir)
    if record is None:
        return None
    try:
        with Client(record.address, timeout=3, set_as_default=False) as client:
            client.shutdown()
    except Exception:  # already gone, or half: the pids below are ended either way
        pass
    _end(record.pids(), timeout_s)
    (cluster_dir(data_dir) / STATE_FILE).unlink(missing_ok=True)
    return record
