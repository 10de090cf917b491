"""The database server going away mid-job: one line, exit 1, and the re-run resumes.

The server is the job's own embedded PostGIS (not the test session's), stopped cleanly or
killed by PID while `.venv/bin/geolocate ingest` runs as a subprocess.
"""

import os
import signal
import subprocess
import sys
from pathlib import Path

import psycopg
import pytest
from flow import wait_for
from photos import shared_data

from geolocate.embedded import EmbeddedCluster

GEOLOCATE = str(Path(sys.executable).with_name("geolocate"))


def run_embedded(data: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GEOLOCATE_")}
    return subprocess.run(
        [GEOLOCATE, "--data-dir", str(data), *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )


@pytest.mark.slow
def test_server_gone_mid_job_is_one_line_and_the_rerun_resumes(data_dir: Path) -> None:
    """A clean stop (the server ends sessions) and a kill -9 of the server (they vanish)."""
    manifest = shared_data() / "lund" / "manifest.csv"
    ingest_args = ["ingest", str(manifest), "-c", "lund", "--role", "db", "-q"]
    cluster = EmbeddedCluster(data_dir)

    def stored() -> int:
        with psycopg.connect(cluster.url()) as conn:
            row = conn.execute("SELECT count(*) FROM images").fetchone()
        return int(row[0]) if row else 0

    env = {k: v for k, v in os.environ.items() if not k.startswith("GEOLOCATE_")}
    for how in ("stop", "kill -9"):
        assert run_embedded(data_dir, "db", "start").returncode == 0
        already = stored()
        job = subprocess.Popen(
            [GEOLOCATE, "--data-dir", str(data_dir), *ingest_args, "-j", "1", "--batch-size", "2"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        wait_for(lambda: stored() >= already + 2)  # noqa: B023 (called in this iteration)
        if how == "stop":
            cluster.stop()
        else:
            pid = cluster.status().pid
            assert pid is not None
            os.kill(pid, signal.SIGKILL)
        _, stderr = job.communicate(timeout=120)
        assert job.returncode == 1, stderr
        lines = stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in stderr, (how, stderr)
        assert lines[0].startswith("error: the database connection was lost: "), how
        assert lines[0].endswith("; re-run the command, it resumes"), how

    rerun = run_embedded(data_dir, *ingest_args)
    assert rerun.returncode == 0, rerun.stderr  # the next command starts the server again
    assert stored() == 15  # every db photo of the set, once
