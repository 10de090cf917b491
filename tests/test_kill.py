"""kill -9 of a parallel job: its workers go with it and commit nothing afterwards.

Real processes: `.venv/bin/geolocate` runs as a subprocess with a process pool of 2, and
the test kills the parent by PID while the workers are busy.
"""

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
from flow import cli, ingested, wait_for
from photos import shared_data
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

GEOLOCATE = str(Path(sys.executable).with_name("geolocate"))


def spawn(db_url: URL, data: Path, *args: str) -> subprocess.Popen[bytes]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GEOLOCATE_")}
    return subprocess.Popen(
        [
            GEOLOCATE,
            "--database-url",
            db_url.render_as_string(hide_password=False),
            "--data-dir",
            str(data),
            *args,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )


def workers_of(proc: psutil.Process) -> list[psutil.Process]:
    """The pool's worker processes (children of the forkserver, grandchildren of the job)."""
    return [p for p in proc.children(recursive=True) if p.ppid() != proc.pid]


def _status(proc: psutil.Process) -> str | None:
    try:
        return str(proc.status())
    except psutil.NoSuchProcess:
        return None


def kill_and_reap(proc: subprocess.Popen[bytes]) -> tuple[float, list[psutil.Process]]:
    """kill -9 the job; returns when it was killed and what it left alive after 10 s."""
    left = psutil.Process(proc.pid).children(recursive=True)
    assert len(left) >= 3, left  # forkserver (and resource tracker) and the 2 workers
    killed = time.time()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    _, alive = psutil.wait_procs(left, timeout=10)
    # A zombie has ended (it holds no memory, runs nothing): only its reaping is late, which
    # is up to whichever process adopted it.
    alive = [p for p in alive if _status(p) not in (psutil.STATUS_ZOMBIE, None)]
    for orphan in alive:  # a failing test leaves nothing running either
        with contextlib.suppress(psutil.NoSuchProcess):
            orphan.kill()
    return killed, alive


@pytest.mark.slow
def test_killed_index_build_takes_its_workers_and_commits_nothing_after(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    ingested(engine, db_url, tmp_path, "lund")
    assert cli(db_url, tmp_path, "cells", "build", "-c", "lund", "--n-max", "4").exit_code == 0
    with engine.connect() as conn:
        n_cells = conn.execute(text("SELECT count(*) FROM cell_stats")).scalar_one()

    def built() -> int:
        with engine.connect() as conn:
            return int(conn.execute(text("SELECT count(*) FROM cell_indexes")).scalar_one())

    job = spawn(db_url, tmp_path, "index", "build", "-c", "lund", "-j", "2", "--trees", "48")
    wait_for(lambda: built() >= 1)
    killed, alive = kill_and_reap(job)
    assert alive == []
    with engine.connect() as conn:
        stamps = (
            conn.execute(
                # built_at: when the committing transaction began, in UTC
                text("SELECT extract(epoch FROM built_at AT TIME ZONE 'UTC') FROM cell_indexes")
            )
            .scalars()
            .all()
        )
    assert len(stamps) < n_cells  # killed midway
    late = [float(s) - killed for s in stamps if float(s) > killed + 0.25]
    assert late == []  # no worker began a commit after its parent died


@pytest.mark.parametrize("command", ["ingest", pytest.param("evaluate", marks=pytest.mark.slow)])
def test_killed_ingest_and_evaluate_take_their_workers(
    command: str, engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    manifest = shared_data() / "lund" / "manifest.csv"
    if command == "ingest":
        args = ["ingest", str(manifest), "-c", "lund", "-j", "2", "-q"]
    else:
        ingested(engine, db_url, tmp_path, "lund")
        assert cli(db_url, tmp_path, "cells", "build", "-c", "lund", "--n-max", "6").exit_code == 0
        assert cli(db_url, tmp_path, "index", "build", "-c", "lund").exit_code == 0
        args = ["evaluate", "-c", "lund", "-q", str(manifest), "-j", "2"]
    job = spawn(db_url, tmp_path, *args)
    wait_for(lambda: len(workers_of(psutil.Process(job.pid))) >= 2)
    time.sleep(0.5)  # the workers are at work
    _, alive = kill_and_reap(job)
    assert alive == []
