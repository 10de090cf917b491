"""The worker side: a WorkerPlugin with a per-worker cache of loaded indexes.

Start a worker of a real cluster with::

    dask worker tcp://SCHEDULER:8786 --nthreads 1 --preload geolocate.distributed.worker

The preload installs :class:`GeolocatePlugin` (OpenCV to one thread: parallelism comes
from worker processes; a cache of ``GEOLOCATE_WORKER_CACHE_MB`` of loaded indexes). A
client registers the same plugin on connecting (idempotent: a preloaded worker keeps its
own budget), so workers started without ``--preload`` get it too.

Indexes stay resident across tasks in the plugin's cache, not in Dask Actors (an actor's
state dies with its worker and it runs on one thread); a task names the index by folder
and manifest, and the worker loads it from the verified folder on first use (manifest
sha256 check before FLANN sees a file). A lost worker's tasks run elsewhere and reload.
"""

import os
import weakref
from collections.abc import Hashable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import cv2
from distributed import Worker, get_worker
from distributed.diagnostics.plugin import WorkerPlugin

from geolocate.config import Settings
from geolocate.distributed.site import Site, check_site
from geolocate.index.cache import IndexCache
from geolocate.index.flann import LoadedIndex, Manifest

PLUGIN_NAME = "geolocate"


class WorkerState:
    """What one worker keeps between tasks: the index cache and the sites already checked."""

    def __init__(self, address: str, cache_bytes: int) -> None:
        self.address = address
        self.cache = IndexCache(cache_bytes)
        self.labels: dict[Hashable, str] = {}
        self.checked: set[tuple[Site, bool]] = set()

    def ensure(self, site: Site, need_database: bool = False) -> None:
        """Check once per site that this worker sees its data folder (and database)."""
        if (site, need_database) not in self.checked:
            check_site(site, self.address, need_database)
            self.checked.add((site, need_database))

    def index(
        self, key: Hashable, label: str, folder: Path, manifest: Manifest
    ) -> AbstractContextManager[LoadedIndex]:
        """The loaded index for ``key``, from the cache or loaded from the verified folder,
        pinned while the block searches it (a worker runs tasks on several threads)."""
        self.labels[key] = label
        return self.cache.use(key, lambda: LoadedIndex(folder, manifest))

    def discard(self, key: Hashable) -> None:
        self.cache.discard(key)

    def report(self) -> dict[str, Any]:
        return {
            "pid": os.getpid(),
            "indexes": [
                {"index": self.labels.get(key, str(key)), "bytes": index.file_bytes}
                for key, index in self.cache.items()
            ],
            "resident_bytes": self.cache.resident_bytes,
            "cache_bytes": self.cache.budget,
            "loads": self.cache.loads,
            "hits": self.cache.hits,
        }


# Keyed by the Worker object, not kept in the plugin: a client registering the plugin again
# replaces the plugin object, and must not drop the indexes the worker holds.
_STATES: "weakref.WeakKeyDictionary[Worker, WorkerState]" = weakref.WeakKeyDictionary()


def _state_of(worker: Worker, cache_bytes: int) -> WorkerState:
    found = _STATES.get(worker)
    if found is None:
        found = _STATES[worker] = WorkerState(str(worker.address), cache_bytes)
    return found


class GeolocatePlugin(WorkerPlugin):
    """Sets OpenCV to one thread (workers are processes) and creates the worker's state."""

    idempotent = True
    name = PLUGIN_NAME

    def __init__(self, cache_bytes: int) -> None:
        self.cache_bytes = cache_bytes

    def setup(self, worker: Worker) -> None:
        cv2.setNumThreads(1)
        _state_of(worker, self.cache_bytes)  # a worker's own (preloaded) budget wins


def state() -> WorkerState:
    """This worker's state (created with the worker's own settings on a bare worker)."""
    worker = get_worker()
    if worker not in _STATES:
        cv2.setNumThreads(1)
    return _state_of(worker, Settings().worker_cache_mb << 20)


def resident_report(dask_worker: Worker) -> dict[str, Any]:
    """What this worker holds resident (for ``client.run``, which passes the worker in)."""
    found = _STATES.get(dask_worker)
    if found is None:
        return {
            "pid": os.getpid(),
            "indexes": [],
            "resident_bytes": 0,
            "cache_bytes": 0,
            "loads": 0,
            "hits": 0,
        }
    return found.report()


async def dask_setup(worker: Worker) -> None:
    """Preload hook of ``dask worker --preload geolocate.distributed.worker``."""
    await worker.plugin_add(GeolocatePlugin(Settings().worker_cache_mb << 20), name=PLUGIN_NAME)
