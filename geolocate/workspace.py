"""The one value every stage takes: where the catalogue is, where the data lives, which
collection. A stage also takes a frozen config, decides itself what is already done,
reports progress through one :data:`~geolocate.progress.Progress` callback, and returns a
report."""

from dataclasses import dataclass, replace
from pathlib import Path

from sqlalchemy import Engine

from geolocate.catalogue import collections
from geolocate.catalogue.collections import Collection
from geolocate.config import Settings


@dataclass(frozen=True)
class Workspace:
    engine: Engine
    data_dir: Path
    collection: str

    @classmethod
    def open(cls, settings: Settings, collection: str | None) -> "Workspace":
        """The catalogue of ``settings`` (embedded: started and migrated) for ``collection``;
        None: the catalogue's only collection (:func:`~geolocate.catalogue.collections.
        default_name`, the rule every command follows)."""
        from geolocate.database import open_catalogue

        engine = open_catalogue(settings)
        if collection is None:
            with engine.connect() as conn:
                collection = collections.default_name(conn)
        return cls(engine, settings.data_dir, collection)

    def on(self, collection: str) -> "Workspace":
        """The same catalogue and data folder, another collection."""
        return replace(self, collection=collection)

    @property
    def url(self) -> str:
        """The catalogue URL with its password, for worker processes (never print it)."""
        return self.engine.url.render_as_string(hide_password=False)

    def find(self) -> Collection | None:
        with self.engine.connect() as conn:
            return collections.find(conn, self.collection)

    def require(self) -> Collection:
        """The collection, or CollectionNotFound (the same error from every stage)."""
        with self.engine.connect() as conn:
            return collections.require(conn, self.collection)
