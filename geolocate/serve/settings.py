"""What `geolocate serve` is told: where to listen, what to serve, how much to queue.

One pydantic-settings class (``GEOLOCATE_SERVE_*``; the token also as
``GEOLOCATE_API_TOKEN``) beside the catalogue's :class:`~geolocate.config.Settings`,
which it carries: the app factory takes this one value and nothing reads the environment.
"""

import ipaddress

from pydantic import AliasChoices, Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from geolocate.config import Settings
from geolocate.errors import ConfigError
from geolocate.query.result import QueryOptions

LOOPBACK_NAMES = ("localhost",)


def is_loopback(host: str) -> bool:
    """Whether ``host`` only listens on this machine (127.0.0.0/8, ::1, localhost)."""
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class ServeSettings(BaseSettings):
    """The service's own settings; ``catalogue`` says where the data is."""

    model_config = SettingsConfigDict(
        env_prefix="GEOLOCATE_SERVE_", extra="ignore", populate_by_name=True
    )

    catalogue: Settings = Field(default_factory=Settings, exclude=True)
    query: QueryOptions = Field(default_factory=QueryOptions, exclude=True)
    collections: list[str] = Field(
        default_factory=list, description="Collections served (empty: every ready one)."
    )
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    roots: int = Field(default=1, ge=1, description="Root processes behind the one socket.")
    warm: bool = Field(default=False, description="Load and verify every index before ready.")
    max_queue: int = Field(
        default=8, ge=1, description="Queries a root holds (running and waiting) before 503."
    )
    timeout_s: float = Field(default=60.0, gt=0, description="A query past this: 504.")
    max_bytes: int = Field(default=20 << 20, ge=1, description="Largest photo upload (bytes).")
    api_token: SecretStr | None = Field(
        default=None, validation_alias=AliasChoices("api_token", "GEOLOCATE_API_TOKEN")
    )
    cors: list[str] = Field(default_factory=list, description="Origins allowed by CORS.")
    tiles: str | None = Field(default=None, description="XYZ basemap tile URL template.")
    ogc: bool = Field(default=False, description="The gis layers as OGC API - Features at /ogc.")
    leaflet_dir: str | None = Field(
        default=None,
        validation_alias=AliasChoices("leaflet_dir", "GEOLOCATE_LEAFLET_DIR"),
        description="Leaflet's files (default: Debian's /usr/share/javascript/leaflet).",
    )

    @model_validator(mode="after")
    def _token_off_loopback(self) -> "ServeSettings":
        # Off loopback anyone on the network could query: only with a token.
        if not is_loopback(self.host) and self.api_token is None:
            raise ConfigError(
                f"--host {self.host} listens beyond this machine: give --api-token TOKEN "
                "(or GEOLOCATE_API_TOKEN), which every request but /healthz must then carry"
            )
        if self.api_token is not None and not self.api_token.get_secret_value():
            raise ConfigError("--api-token is empty: give a token of at least one character")
        return self

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"
