"""Commands started together on one embedded catalogue (issue 25, item 3).

Before: two commands started at once on a fresh data folder crashed in 3 of 3 trials
(deadlocks, duplicate keys in alembic_version or schema_sql_files, "could not open
relation with OID" from the drift check reading views another process was recreating);
20 at once gave 19 tracebacks. The same race hit the migration after an upgrade of
geolocate and the re-apply of db/*.sql after drift. Real `geolocate` processes, started
together, on a real embedded PostGIS.
"""

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import psycopg

from geolocate.embedded import EmbeddedCluster

GEOLOCATE = str(Path(sys.executable).with_name("geolocate"))
COMMANDS = (("collections", "list", "--json"), ("db", "status"))


def together(data_dir: Path, n: int, timeout: float) -> list[subprocess.CompletedProcess[str]]:
    """``n`` commands (collections list and db status in turn) started at once."""
    env = {**os.environ, "GEOLOCATE_DATA_DIR": str(data_dir)}
    procs = [
        (
            COMMANDS[i % 2],
            subprocess.Popen(
                [GEOLOCATE, *COMMANDS[i % 2]],
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            ),
        )
        for i in range(n)
    ]
    deadline = time.monotonic() + timeout
    done = []
    try:
        for args, proc in procs:
            out, err = proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
            done.append(subprocess.CompletedProcess(args, proc.returncode, out, err))
    finally:  # a hung one (the old deadlock) is ended, not left behind
        for _, proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    return done


def assert_all_succeeded(done: list[subprocess.CompletedProcess[str]]) -> None:
    failed = [f"{' '.join(d.args)}: exit {d.returncode}: {d.stderr[-600:]}" for d in done if
              d.returncode != 0]  # fmt: skip
    assert failed == [], f"{len(failed)} of {len(done)} failed; first:\n{failed[0]}"
    for d in done:
        if d.args[0] == "collections":
            assert json.loads(d.stdout) == []
        else:
            assert re.search(r"schema_up_to_date\s+True", d.stdout), d.stdout


def catalogue(data_dir: Path) -> psycopg.Connection:
    return psycopg.connect(EmbeddedCluster(data_dir).url(), autocommit=True)


def test_twenty_commands_on_a_fresh_data_folder_all_succeed(data_dir: Path) -> None:
    # 20 processes on a small machine: each imports the tool and one of them initialises
    # and starts the server; the rest wait for it, then for the migration.
    assert_all_succeeded(together(data_dir, 20, timeout=240))
    with catalogue(data_dir) as conn:
        assert conn.execute("SELECT count(*) FROM alembic_version").fetchone() == (1,)


def test_commands_started_together_after_drift_or_an_upgrade_all_succeed(
    data_dir: Path,
) -> None:
    assert_all_succeeded(together(data_dir, 1, timeout=120))
    with catalogue(data_dir) as conn:  # drift: a view of db/ dropped by hand
        conn.execute("DROP VIEW cell_stats")
    assert_all_succeeded(together(data_dir, 8, timeout=180))
    with catalogue(data_dir) as conn:
        assert conn.execute("SELECT to_regclass('cell_stats') IS NOT NULL").fetchone() == (True,)

    # A catalogue one revision behind, as after installing a newer geolocate.
    env = {**os.environ, "GEOLOCATE_DATA_DIR": str(data_dir)}
    down = subprocess.run(
        [GEOLOCATE, "db", "downgrade", "-1"], env=env, capture_output=True, text=True
    )
    assert down.returncode == 0, down.stderr
    assert "(behind head" in down.stdout
    assert_all_succeeded(together(data_dir, 8, timeout=180))
