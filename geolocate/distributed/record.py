"""``<data folder>/cluster/cluster.json``: what `geolocate cluster start` started.

The record is written to a temporary name and renamed over the old one, so a reader sees
the old or the new record, never half of one; ``start`` and ``stop`` hold an exclusive lock
on ``cluster/.lock`` while they read, start or end processes and write it, so two commands
started together cannot both start a cluster. A damaged record is reported as such
(:class:`DamagedRecord`); ``stop`` then ends the processes it finds by their command lines.
"""

import fcntl
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import psutil

from geolocate.errors import ClusterError

STATE_FILE = "cluster.json"
LOCK_FILE = ".lock"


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


class DamagedRecord(ClusterError):
    """cluster.json exists but is not a record (a crash mid-write of an older version, an edit)."""


def cluster_dir(data_dir: Path) -> Path:
    return data_dir / "cluster"


def tls_dir(data_dir: Path) -> Path:
    """The credentials of the cluster `geolocate cluster start` runs (see tls.py)."""
    return cluster_dir(data_dir) / "tls"


def read_record(data_dir: Path) -> ClusterRecord | None:
    """The record; None when there is none; DamagedRecord when it cannot be read as one."""
    path = cluster_dir(data_dir) / STATE_FILE
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise DamagedRecord(f"cannot read {path} ({exc.strerror})") from None
    try:
        return ClusterRecord(**json.loads(text))
    except (ValueError, TypeError) as exc:
        raise DamagedRecord(
            f"{path} is damaged ({str(exc).splitlines()[0]}): `geolocate cluster stop` ends "
            "the cluster's processes and removes it"
        ) from None


def write_record(data_dir: Path, record: ClusterRecord) -> None:
    path = cluster_dir(data_dir) / STATE_FILE
    tmp = path.with_name(f".{STATE_FILE}.{os.getpid()}.tmp")
    with open(tmp, "w") as handle:
        json.dump(asdict(record), handle, indent=1)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def remove_record(data_dir: Path) -> None:
    (cluster_dir(data_dir) / STATE_FILE).unlink(missing_ok=True)


@contextmanager
def locked(data_dir: Path) -> Iterator[None]:
    """Hold the cluster folder's lock (blocks while another start or stop holds it)."""
    folder = cluster_dir(data_dir)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / LOCK_FILE, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def is_dask(pid: int) -> bool:
    """A recorded pid that still runs a Dask process (pids are reused after a reboot)."""
    try:
        return "distributed.cli" in " ".join(psutil.Process(pid).cmdline())
    except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
        return False


def found_pids(data_dir: Path) -> list[int]:
    """Dask processes started for this data folder, found by their command lines (each names
    a file in the cluster folder): what ``stop`` ends when the record is damaged."""
    folder = str(cluster_dir(data_dir)) + os.sep
    pids = []
    for proc in psutil.process_iter(["pid", "cmdline"]):
        cmd = proc.info.get("cmdline") or []
        if any("distributed.cli" in c for c in cmd) and any(c.startswith(folder) for c in cmd):
            pids.append(int(proc.info["pid"]))
    return pids
