"""What a worker must see to run geolocate tasks: the data folder and, for builds, the database.

A worker on another machine sees the data folder only through shared storage mounted at the
same path. An empty local folder at that path would look fine and silently miss every
file, so each data folder carries an identity file and a worker checks that it reads the
same identity as the client. The site carries the database URL without its password: each
process finds the password in its own memory or environment (see geolocate.credentials).
Problems surface as one :class:`WorkerSetupError` naming the
worker and the path or database (never its password), instead of a task that hangs or
fails later with a missing file.
"""

import os
import uuid
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import text
from sqlalchemy.engine import URL

from geolocate import credentials
from geolocate.database import describe, make_engine, parse_url
from geolocate.errors import WorkerSetupError

DATA_ID_FILE = ".geolocate-data-id"


@dataclass(frozen=True)
class Site:
    """Where a task finds its data: small and picklable, sent with every task."""

    data_dir: str
    data_id: str
    database_url: str | None = None  # without its password; only tasks that read the catalogue

    def __post_init__(self) -> None:
        if self.database_url is not None and credentials.has_password(self.database_url):
            raise ValueError("a Site travels with tasks: give its URL without the password")

    @property
    def path(self) -> Path:
        return Path(self.data_dir)


def data_folder_id(data_dir: Path) -> str:
    """The data folder's identity, created on first use (atomically: O_EXCL)."""
    marker = data_dir / DATA_ID_FILE
    data_dir.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(marker, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        return marker.read_text().strip()
    with os.fdopen(fd, "w") as handle:
        handle.write(uuid.uuid4().hex + "\n")
    return marker.read_text().strip()


def make_site(data_dir: Path, database_url: str | None = None) -> Site:
    """The site of ``data_dir``; the URL's password stays in this process."""
    url = credentials.public(database_url) if database_url is not None else None
    return Site(str(data_dir), data_folder_id(data_dir), url)


def site_database(site: Site) -> URL:
    """The site's database as this process connects to it (its own password put back)."""
    assert site.database_url is not None
    return parse_url(credentials.resolve(site.database_url, site.path))


def check_site(site: Site, worker: str, need_database: bool) -> None:
    """Raise WorkerSetupError unless this process sees the site's data folder (and database)."""
    marker = site.path / DATA_ID_FILE
    try:
        seen = marker.read_text().strip()
    except FileNotFoundError:
        what = "no such folder" if not site.path.is_dir() else f"no {DATA_ID_FILE} in it"
        raise WorkerSetupError(
            f"worker {worker} cannot see the data folder {site.data_dir} ({what}): mount the "
            "same shared data folder at the same path on every worker"
        ) from None
    except OSError as exc:
        raise WorkerSetupError(
            f"worker {worker} cannot read the data folder {site.data_dir} ({exc.strerror}): "
            "give the worker's user access to the shared data folder"
        ) from None
    if seen != site.data_id:
        raise WorkerSetupError(
            f"worker {worker} sees another data folder at {site.data_dir} (identity {seen[:8]}, "
            f"expected {site.data_id[:8]}): mount the client's shared data folder there"
        )
    if need_database and site.database_url is not None:
        url = site_database(site)
        engine = make_engine(url)
        try:
            with engine.connect() as conn:
                conn.execute(text("SELECT 1"))
        except Exception as exc:  # any driver error: the message matters, not the type
            reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
            raise WorkerSetupError(
                f"worker {worker} cannot reach the database at {describe(url)} ({reason}): "
                "every worker needs PostGIS over TCP and its password in its own "
                "GEOLOCATE_DATABASE_URL (for the embedded database set "
                "GEOLOCATE_EMBEDDED_TCP_PORT: workers read its password from the data folder)"
            ) from None
        finally:
            engine.dispose()
