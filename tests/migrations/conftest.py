"""pytest-alembic's fixtures: an empty database and the packaged migrations."""

from collections.abc import Iterator

import pytest
from sqlalchemy import Engine
from sqlalchemy.engine import URL

from geolocate.database import make_engine
from geolocate.schema import package_dir


@pytest.fixture
def alembic_config() -> dict[str, str]:
    return {"script_location": str(package_dir("migrations"))}


@pytest.fixture
def alembic_engine(empty_db_url: URL) -> Iterator[Engine]:
    engine = make_engine(empty_db_url)
    try:
        yield engine
    finally:
        engine.dispose()
