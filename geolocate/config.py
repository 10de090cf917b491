"""Settings, read once from ``GEOLOCATE_*`` variables and CLI options.

Business code receives a :class:`Settings` object; nothing else reads the environment.
"""

import os
from pathlib import Path

import platformdirs
from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


def default_data_dir() -> Path:
    """Per-user data folder; ``/var/lib/geolocate`` for root.

    As root the embedded server runs as the ``postgres`` account, which cannot enter
    ``/root``: a system folder keeps the default usable.
    """
    if os.geteuid() == 0:
        return Path("/var/lib/geolocate")
    return platformdirs.user_data_path("geolocate")


class Settings(BaseSettings):
    """Where the catalogue and the data live."""

    model_config = SettingsConfigDict(env_prefix="GEOLOCATE_", extra="ignore")

    database_url: str | None = Field(
        default=None,
        description="SQLAlchemy/libpq URL of an existing PostGIS database. "
        "Unset: run the embedded PostGIS cluster inside the data folder.",
    )
    data_dir: Path = Field(default_factory=default_data_dir)
    pg_bindir: Path | None = Field(
        default=None,
        description="Folder with the PostgreSQL server binaries (postgres, initdb, pg_ctl). "
        "Unset: `pg_config --bindir`, else the newest /usr/lib/postgresql/*/bin.",
    )
    embedded_tcp_port: int | None = Field(
        default=None,
        description="Also listen on 127.0.0.1:PORT (password auth). Unset: Unix socket only.",
    )

    dask_scheduler: str | None = Field(
        default=None,
        description="Run batch jobs on Dask: local:N (a LocalCluster of N one-thread worker "
        "processes), tls://HOST:PORT or tcp://HOST:PORT (a running scheduler), or cluster (the one "
        "`geolocate cluster start` recorded in the data folder). Unset: the local process pool.",
    )
    dask_insecure: bool = Field(
        default=False,
        description="Allow a plain tcp:// Dask scheduler on another host (the CLI's "
        "--insecure): anyone who reaches it can run code on its workers.",
    )
    dask_connect_timeout_s: float = Field(
        default=10.0, gt=0, description="Seconds to wait for a Dask scheduler to answer."
    )
    worker_cache_mb: int = Field(
        default=4096,
        ge=1,
        description="MB of loaded indexes a Dask worker keeps resident (least recently used "
        "out first); read by workers started with --preload geolocate.distributed.worker.",
    )

    @field_validator("data_dir", mode="after")
    @classmethod
    def _absolute(cls, value: Path) -> Path:
        return value.expanduser().absolute()

    @field_validator("database_url", "dask_scheduler", mode="before")
    @classmethod
    def _empty_is_unset(cls, value: object) -> object:
        return None if value == "" else value

    @property
    def embedded(self) -> bool:
        """True when the tool runs its own PostGIS cluster."""
        return self.database_url is None
