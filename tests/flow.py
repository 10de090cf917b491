"""The steps most end-to-end tests share: run the CLI in-process, prepare a real set."""

import json
import math
import sys
import time
from pathlib import Path

import snapshots
from photos import shared_data
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL
from typer.testing import CliRunner

from geolocate.catalogue.locks import Lock
from geolocate.cli import app
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.workspace import Workspace

runner = CliRunner()
GEOLOCATE = str(Path(sys.executable).with_name("geolocate"))


def cli(url: URL, data: Path, *args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(
        app,
        [
            "--database-url",
            url.render_as_string(hide_password=False),
            "--data-dir",
            str(data),
            *args,
        ],
    )


def metres(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    dx = (lon1 - lon2) * 111_320 * math.cos(math.radians(lat1))
    return math.hypot((lat1 - lat2) * 111_320, dx)


def ingested(engine: Engine, db_url: URL, data: Path, set_name: str) -> None:
    """Ingest the set's db photos (SIFT, default options): for real the first time in a
    process, cloned after that (snapshots.py). ``db_url``'s database must be fresh."""

    def build() -> None:
        summary = ingest(
            Workspace(engine, data, set_name),
            [shared_data() / set_name / "manifest.csv"],
            IngestOptions(role="db", workers=2),
        )
        assert summary.failures == []

    snapshots.cloned((set_name, "db"), engine, db_url, data, build)


def prepared(engine: Engine, db_url: URL, data: Path, set_name: str, n_max: int) -> None:
    """Ingest the set's db photos, split them into cells and index every cell.

    Built for real by the first test of a process that asks for (set, n_max), and cloned
    from it for the others (snapshots.py): the ingest once per set, the cells and indexes
    once per n_max. ``db_url``'s database must be fresh from the template."""

    def build() -> None:
        ingested(engine, db_url, data, set_name)
        split = cli(
            db_url, data, "cells", "build", "-c", set_name, "--scheme", "dynamic",
            "--n-max", str(n_max),
        )  # fmt: skip
        assert split.exit_code == 0, split.output
        indexed = cli(db_url, data, "index", "build", "-c", set_name, "--json")
        assert indexed.exit_code == 0, indexed.output
        assert all(r["status"] == "built" for r in json.loads(indexed.stdout))

    snapshots.cloned((set_name, "db", n_max), engine, db_url, data, build)


def wait_for(condition, what: str = "", timeout: float = 60.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, (
            f"never saw {what}" if what else "the job never got there"
        )
        time.sleep(0.02)


def command(db_url: URL, data: Path, *args: str) -> list[str]:
    """The argv of the installed `geolocate` on this catalogue and data folder (a subprocess)."""
    return [GEOLOCATE, "--database-url", db_url.render_as_string(hide_password=False),
            "--data-dir", str(data), *args]  # fmt: skip


def advisory_locks(engine: Engine, kind: Lock, key: int, granted: bool) -> int:
    """Sessions holding (``granted``) or waiting for the advisory lock ``kind`` on ``key``."""
    with engine.connect() as conn:
        return int(
            conn.execute(
                text(
                    "SELECT count(*) FROM pg_locks WHERE locktype = 'advisory' "
                    "AND classid = :k AND objid = :c AND granted = :g"
                ),
                {"k": int(kind), "c": key, "g": granted},
            ).scalar_one()
        )
