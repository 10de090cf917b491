"""A Lund world for the service's tests: the db photos ingested, cells built, indexed."""

from pathlib import Path

from flow import prepared
from photos import manifest, shared_data
from sqlalchemy.engine import URL

from geolocate.config import Settings
from geolocate.database import make_engine

LUND = "lund"


def lund_world(url: URL, data: Path) -> Settings:
    """Prepare Lund in ``url`` and ``data``; the settings that reach them."""
    engine = make_engine(url)
    try:
        prepared(engine, url, data, LUND, n_max=6)
    finally:
        engine.dispose()
    return Settings(database_url=url.render_as_string(hide_password=False), data_dir=data)


def query_photos() -> list[Path]:
    root = shared_data() / LUND
    rows = manifest(LUND).values()
    return sorted(root / row["path"] for row in rows if row["role"] == "query")
