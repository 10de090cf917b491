"""The embedded PostGIS: a private PostgreSQL cluster inside the data folder.

Layout under ``<data_dir>/pg``::

    data/        the cluster (initdb), owned by the account that runs the server
    run/         the Unix socket; no TCP port unless ``embedded_tcp_port`` is set
    server.log   the server's log
    password     the superuser password (only used over TCP)
    .lock        serialises init/start/stop between concurrent geolocate processes

PostgreSQL refuses to run as root, so as root the server runs as the ``postgres`` system
account (created by Debian's ``postgresql`` package), which owns ``<data_dir>/pg``.
"""

import fcntl
import os
import secrets
import shutil
import subprocess
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import psycopg

from geolocate import datadir
from geolocate.errors import DataDirError, EmbeddedDatabaseError
from geolocate.pginstall import (
    PostgresInstall,
    check_postgis,
    find_postgres,
)

DB_NAME = "geolocate"
DB_USER = "geolocate"
SERVER_ACCOUNT = "postgres"
DEFAULT_SOCKET_PORT = 5432  # with no TCP, only names the socket file: .s.PGSQL.5432
# sockaddr_un.sun_path is 108 bytes including the NUL.
MAX_SOCKET_PATH = 107


@dataclass(frozen=True)
class ClusterStatus:
    """What `geolocate db status` reports about the embedded cluster."""

    root: Path
    initialized: bool
    running: bool
    pid: int | None
    port: int | None
    socket_dir: Path | None
    listen_addresses: str | None


def _run_as_server(as_account: bool) -> list[str]:
    return ["runuser", "-u", SERVER_ACCOUNT, "--"] if as_account else []


class EmbeddedCluster:
    """Create, start, stop and describe the private cluster in ``<data_dir>/pg``."""

    def __init__(
        self,
        data_dir: Path,
        *,
        pg_bindir: Path | None = None,
        tcp_port: int | None = None,
    ) -> None:
        self.data_dir = data_dir
        self.root = data_dir / "pg"
        self.pgdata = self.root / "data"
        self.socket_dir = self.root / "run"
        self.log_file = self.root / "server.log"
        self.password_file = self.root / "password"
        self._lock_file = self.root / ".lock"
        self._pg_bindir = pg_bindir
        self._install: PostgresInstall | None = None
        self.tcp_port = tcp_port
        self.as_root = os.geteuid() == 0

    # -- discovery ---------------------------------------------------------------

    @property
    def install(self) -> PostgresInstall:
        if self._install is None:
            install = find_postgres(self._pg_bindir)
            check_postgis(install)
            self._install = install
        return self._install

    @property
    def initialized(self) -> bool:
        return (self.pgdata / "PG_VERSION").is_file()

    def _pid_file(self) -> list[str] | None:
        try:
            return (self.pgdata / "postmaster.pid").read_text().splitlines()
        except (FileNotFoundError, PermissionError):
            return None

    def _live_postmaster(self) -> int | None:
        """PID of the server running on this cluster, or None (stale pid files are ignored)."""
        lines = self._pid_file()
        if not lines or not lines[0].strip().isdigit():
            return None
        pid = int(lines[0])
        return pid if _is_postgres_process(pid) else None

    def status(self) -> ClusterStatus:
        pid = self._live_postmaster()
        lines = self._pid_file() if pid else None
        port = int(lines[3]) if lines and len(lines) > 3 and lines[3].isdigit() else None
        socket_dir = Path(lines[4]) if lines and len(lines) > 4 and lines[4] else None
        listen = lines[5] if lines and len(lines) > 5 else None
        return ClusterStatus(
            root=self.root,
            initialized=self.initialized,
            running=pid is not None,
            pid=pid,
            port=port,
            socket_dir=socket_dir,
            listen_addresses=listen or None,
        )

    def url(self, *, driver: str = "") -> str:
        """Connection URL of the running server (libpq form unless ``driver`` is given)."""
        state = self.status()
        if not state.running or state.port is None:
            raise EmbeddedDatabaseError(
                f"the embedded database in {self.root} is not running: start it with "
                "`geolocate db start`"
            )
        scheme = f"postgresql+{driver}" if driver else "postgresql"
        if state.listen_addresses and state.listen_addresses not in ("", "''"):
            password = self.password_file.read_text().strip()
            return f"{scheme}://{DB_USER}:{password}@127.0.0.1:{state.port}/{DB_NAME}"
        return f"{scheme}://{DB_USER}@/{DB_NAME}?host={state.socket_dir}&port={state.port}"

    # -- lifecycle ---------------------------------------------------------------

    def start(self) -> bool:
        """Initialise if needed and start the server. False if it was already running."""
        install = self.install  # fail on missing binaries before touching the disk
        self._prepare_root()
        with self._locked():
            if not self.initialized:
                self._initdb(install)
            started = self._live_postmaster() is None
            if started:
                self._clear_stale_locks()
                self._pg_ctl_start(install)
            # Also when already running: a start killed before this step left no database.
            self._ensure_database()
        return started

    def stop(self) -> bool:
        """Stop the server cleanly (fast shutdown). False if it was not running."""
        if not self.root.is_dir() or self._live_postmaster() is None:
            return False
        with self._locked():
            if self._live_postmaster() is None:
                return False
            self._server_cmd(
                [
                    self.install.binary("pg_ctl"),
                    "stop",
                    "-D",
                    str(self.pgdata),
                    "-m",
                    "fast",
                    "-w",
                    "-t",
                    "60",
                ],
                "stop",
            )
        return True

    # -- internals ---------------------------------------------------------------

    def _prepare_root(self) -> None:
        socket_path = self.socket_dir / f".s.PGSQL.{self.tcp_port or DEFAULT_SOCKET_PORT}.lock"
        if len(str(socket_path)) > MAX_SOCKET_PATH:
            raise DataDirError(
                f"data dir {self.data_dir} is too deep for a Unix socket "
                f"({len(str(socket_path))} > {MAX_SOCKET_PATH} characters): choose a shorter path"
            )
        datadir.prepare(self.data_dir, server_group=SERVER_ACCOUNT if self.as_root else None)
        try:
            self.root.mkdir(exist_ok=True)
            # One probe name per process: with a shared one, two commands starting at once
            # removed each other's probe and failed with "No such file or directory".
            probe = self.root / f".write-test-{os.getpid()}-{secrets.token_hex(4)}"
            probe.write_text("ok")
            probe.unlink()
        except OSError as exc:
            raise DataDirError(
                f"data dir {self.data_dir} is not writable ({exc.strerror}): choose another "
                "with --data-dir or GEOLOCATE_DATA_DIR"
            ) from None
        self.socket_dir.mkdir(exist_ok=True)
        if self.as_root:
            shutil.chown(self.root, SERVER_ACCOUNT, SERVER_ACCOUNT)
            shutil.chown(self.socket_dir, SERVER_ACCOUNT, SERVER_ACCOUNT)
            reach = subprocess.run(
                [*_run_as_server(True), "test", "-w", str(self.root)], capture_output=True
            )
            if reach.returncode != 0:
                raise DataDirError(
                    f"data dir {self.data_dir} cannot be reached by the '{SERVER_ACCOUNT}' "
                    "account that runs the embedded server as root: choose one outside /root, "
                    "e.g. GEOLOCATE_DATA_DIR=/var/lib/geolocate"
                )
        self.root.chmod(0o700)
        self.socket_dir.chmod(0o700)

    @contextmanager
    def _locked(self) -> Iterator[None]:
        with open(self._lock_file, "a") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    def _server_cmd(self, argv: Sequence[str], what: str) -> subprocess.CompletedProcess[str]:
        result = subprocess.run(
            [*_run_as_server(self.as_root), *argv],
            capture_output=True,
            text=True,
            cwd=self.root,  # the server account may not be able to enter our cwd
        )
        if result.returncode != 0:
            detail = _last_line(result.stderr) or _last_line(self._log_tail())
            raise EmbeddedDatabaseError(
                f"embedded PostgreSQL failed to {what}: {detail} (log: {self.log_file})"
            )
        return result

    def _initdb(self, install: PostgresInstall) -> None:
        # initdb into a scratch folder and rename it: a killed initdb leaves no half cluster.
        scratch = self.root / "data.initdb"
        if scratch.exists():
            shutil.rmtree(scratch)
        self.password_file.write_text(secrets.token_urlsafe(24) + "\n")
        self.password_file.chmod(0o600)
        if self.as_root:
            shutil.chown(self.password_file, SERVER_ACCOUNT, SERVER_ACCOUNT)
        self._server_cmd(
            [
                install.binary("initdb"),
                "-D",
                str(scratch),
                "-U",
                DB_USER,
                "-E",
                "UTF8",
                "--no-locale",
                "--auth-local=trust",  # the socket folder is 0700: only its owner (and root)
                "--auth-host=scram-sha-256",
                f"--pwfile={self.password_file}",
            ],
            "initialise its cluster",
        )
        scratch.rename(self.pgdata)

    def _clear_stale_locks(self) -> None:
        """Remove lock files left by a crashed server whose PID now names another process."""
        candidates = [self.pgdata / "postmaster.pid", *self.socket_dir.glob(".s.PGSQL.*.lock")]
        for lock in candidates:
            try:
                first = lock.read_text().splitlines()[0].strip()
            except (OSError, IndexError):
                continue
            if not (first.isdigit() and _is_postgres_process(int(first))):
                lock.unlink(missing_ok=True)

    def _pg_ctl_start(self, install: PostgresInstall) -> None:
        port = self.tcp_port or DEFAULT_SOCKET_PORT
        listen = "127.0.0.1" if self.tcp_port else ""
        options = (
            f"-c listen_addresses='{listen}' -c port={port} "
            f"-c unix_socket_directories='{self.socket_dir}' -c unix_socket_permissions=0700"
        )
        argv = [
            install.binary("pg_ctl"),
            "start",
            "-D",
            str(self.pgdata),
            "-l",
            str(self.log_file),
            "-w",
            "-t",
            "60",
            "-o",
            options,
        ]
        # After a crash, orphaned backends can hold the old shared memory for a moment.
        for attempt in range(5):
            try:
                self._server_cmd(argv, "start")
                return
            except EmbeddedDatabaseError:
                if attempt == 4 or "shared memory" not in self._log_tail():
                    raise
                time.sleep(1.0)

    def _ensure_database(self) -> None:
        """Create the ``geolocate`` database with PostGIS on first start."""
        state = self.status()
        where = f"host={state.socket_dir} port={state.port} user={DB_USER}"
        with psycopg.connect(f"{where} dbname=postgres", autocommit=True) as conn:
            exists = conn.execute("SELECT 1 FROM pg_database WHERE datname = %s", (DB_NAME,))
            if exists.fetchone() is None:
                conn.execute(f'CREATE DATABASE "{DB_NAME}"')
        with psycopg.connect(f"{where} dbname={DB_NAME}", autocommit=True) as conn:
            conn.execute("CREATE EXTENSION IF NOT EXISTS postgis")

    def _log_tail(self) -> str:
        try:
            return self.log_file.read_text(errors="replace")[-4000:]
        except OSError:
            return ""


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    return lines[-1] if lines else ""


def _is_postgres_process(pid: int) -> bool:
    """True if ``pid`` is alive and runs a postgres binary (not a reused PID)."""
    try:
        exe = os.readlink(f"/proc/{pid}/exe")
    except FileNotFoundError:
        return False
    except PermissionError:
        # Another user's live process: trust the name it was started with.
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0]
        except OSError:
            return False
        return os.path.basename(cmdline.decode(errors="replace")) in ("postgres", "postmaster")
    return os.path.basename(exe) in ("postgres", "postmaster")
