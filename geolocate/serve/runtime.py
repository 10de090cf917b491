"""What one root process holds while it serves: the catalogue's engine, a Localizer per
collection (its resident indexes: the LRU cache here, or the Dask workers' cache with a
scheduler), and the bounded queue that keeps CPU work off the event loop.

A Localizer is not safe for two queries at once (its cache, its threads), and one query
already uses every core (kNN and RANSAC on its threads): so one thread runs the queries,
in order, and at most ``max_queue`` are held (running and waiting); past that a request
is refused at once with 503, never left to stall. Root replicas (``-j R``) are processes.
"""

import asyncio
import dataclasses
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from typing import Any, TypeVar

from sqlalchemy import Engine, text

from geolocate.catalogue import collections
from geolocate.database import open_catalogue
from geolocate.errors import CollectionNotFound, NotReady
from geolocate.query.pipeline import Localizer
from geolocate.serve.errors import Busy, NotServed, QueryTimeout
from geolocate.serve.settings import ServeSettings
from geolocate.workspace import Workspace

T = TypeVar("T")


class Drain:
    """Requests in flight, and whether the root is shutting down (set by its signal)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.in_flight = 0
        self.draining = False

    def enter(self) -> None:
        with self._lock:
            self.in_flight += 1

    def leave(self) -> None:
        with self._lock:
            self.in_flight -= 1


class QueryQueue:
    """One worker thread; at most ``limit`` calls held; each awaited up to ``timeout_s``."""

    def __init__(self, limit: int, timeout_s: float) -> None:
        self.limit, self.timeout_s = limit, timeout_s
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="geolocate-query")
        self._held = 0
        self._lock = threading.Lock()
        self._seconds = 1.0  # the last query's time: what Retry-After says

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        with self._lock:
            if self._held >= self.limit:
                raise Busy(self._held, max(1, round(self._seconds * self._held)))
            self._held += 1
        future = self._pool.submit(self._timed, fn, *args)
        future.add_done_callback(self._release)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(future), self.timeout_s)
        except TimeoutError:
            future.cancel()  # a query still waiting never starts; a running one ends itself
            raise QueryTimeout(self.timeout_s) from None

    def _timed(self, fn: Callable[..., T], *args: Any) -> T:
        t = time.perf_counter()
        try:
            return fn(*args)
        finally:
            self._seconds = time.perf_counter() - t

    def _release(self, _: object) -> None:
        with self._lock:
            self._held -= 1

    @property
    def held(self) -> int:
        return self._held

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


@dataclasses.dataclass
class Runtime:
    """The lifespan's resources; handlers reach them through ``Depends``."""

    settings: ServeSettings
    engine: Engine
    localizers: dict[str, Localizer]
    unready: dict[str, str]  # collection -> why it is not served (not indexed yet...)
    queue: QueryQueue
    warm_notes: list[str]
    stack: ExitStack

    def localizer(self, name: str) -> Localizer:
        """The collection's Localizer; CollectionNotFound or NotReady (why) otherwise."""
        if name in self.localizers:
            return self.localizers[name]
        if name in self.unready:
            raise NotReady(self.unready[name])
        with self.engine.connect() as conn:
            known = collections.names(conn)
        if name in known:  # there, but not among those this server was started with
            raise NotServed(name, sorted(self.localizers))
        raise CollectionNotFound(name, known)

    def ready(self) -> str | None:
        """None when ready to answer, else why not (the catalogue, the cluster)."""
        try:
            with self.engine.connect() as conn:
                conn.execute(text("SELECT 1"))
        except Exception as exc:  # any failure to reach it is the answer, not a 500
            return f"the catalogue does not answer ({type(exc).__name__})"
        if not self.localizers:
            return "no collection is ready to serve: " + (
                "; ".join(self.unready.values()) or "the catalogue holds none"
            )
        for name, localizer in self.localizers.items():
            workers = getattr(getattr(localizer.searcher, "executor", None), "workers", None)
            if workers is not None and not workers():
                return f"collection {name!r}: no Dask worker has joined the scheduler yet"
        return None

    def close(self) -> None:
        self.queue.close()
        self.stack.close()
        self.engine.dispose()


def open_runtime(settings: ServeSettings, quiet: bool = False) -> Runtime:
    """Open the catalogue and a Localizer per collection served; with ``warm``, load and
    verify their indexes. A collection named with -c must be ready; without -c every
    ready one is served and the others are listed with their reason."""
    engine = open_catalogue(settings.catalogue)
    stack = ExitStack()
    localizers: dict[str, Localizer] = {}
    unready: dict[str, str] = {}
    notes: list[str] = []
    try:
        with engine.connect() as conn:
            names = settings.collections or collections.names(conn)
            for name in settings.collections:
                collections.require(conn, name)  # unknown: CollectionNotFound, at once
        for name in names:
            ws = Workspace(engine, settings.catalogue.data_dir, name)
            try:
                localizer = stack.enter_context(Localizer(ws, settings.query))
            except NotReady as exc:
                if settings.collections:
                    raise
                unready[name] = str(exc)
                continue
            localizers[name] = localizer
            if settings.warm:
                notes += [f"{name}: {n}" for n in localizer.warm()]
    except BaseException:
        stack.close()
        engine.dispose()
        raise
    for line in [] if quiet else [*notes, *(f"not served: {why}" for why in unready.values())]:
        print(f"note: {line}", file=sys.stderr, flush=True)
    queue = QueryQueue(settings.max_queue, settings.timeout_s)
    return Runtime(settings, engine, localizers, unready, queue, notes, stack)
