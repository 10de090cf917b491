"""The one value every stage takes: where the catalogue is, where the data lives, which
collection. A stage also takes a frozen config, decides itself what is already done,
reports progress through one :data:`~geolocate.progress.Progress` callback, and returns a
report."""

import functools
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Concatenate, ParamSpec, TypeVar

from sqlalchemy import Engine

from geolocate.catalogue import collections
from geolocate.catalogue.collections import Collection
from geolocate.catalogue.locks import Lock, held
from geolocate.config import Settings

P = ParamSpec("P")
R = TypeVar("R")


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


@contextmanager
def writing(engine: Engine) -> Iterator[None]:
    """Hold the catalogue for a job that writes it (Lock.WRITE, shared): `db downgrade`
    refuses meanwhile. Once held, the schema is checked again: a downgrade that ran after
    this process opened the catalogue stops the job with one line, before it writes."""
    from geolocate import schema

    with held(engine, Lock.WRITE, 0, shared=True):
        schema.require_current(engine)
        yield


def writes(
    stage: Callable[Concatenate[Workspace, P], R],
) -> Callable[Concatenate[Workspace, P], R]:
    """A stage that writes the catalogue runs :func:`writing` its workspace's engine."""

    @functools.wraps(stage)
    def run(ws: Workspace, /, *args: P.args, **kwargs: P.kwargs) -> R:
        with writing(ws.engine):
            return stage(ws, *args, **kwargs)

    return run
