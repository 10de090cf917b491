"""What the Dask tests share: Lund's database photos ingested into a fresh data folder, and a
LocalCluster of one-thread worker processes."""

import logging
import tempfile
from pathlib import Path

import snapshots
from distributed import LocalCluster
from photos import shared_data
from sqlalchemy import Engine
from sqlalchemy.engine import URL

from geolocate.database import make_engine
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.workspace import Workspace


def ingest_lund(url: URL, prefix: str) -> tuple[Path, Engine]:
    """Lund's database photos (500 features each) in a new data folder under /tmp: ingested
    by the first module of a process that asks, cloned for the others (snapshots.py)."""
    data = Path(tempfile.mkdtemp(prefix=prefix, dir="/tmp"))
    engine = make_engine(url)

    def ingested() -> None:
        summary = ingest(
            Workspace(engine, data, "lund"),
            [shared_data() / "lund" / "manifest.csv"],
            IngestOptions(role="db", workers=2, max_features=500),
        )
        assert summary.failures == []

    snapshots.cloned(("lund", "db", "500 features"), engine, url, data, ingested)
    return data, engine


def local_cluster(n_workers: int = 2) -> LocalCluster:
    return LocalCluster(
        n_workers=n_workers,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        silence_logs=logging.ERROR,
    )
