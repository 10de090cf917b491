"""The Dask engine: connect (or start a LocalCluster), check the workers, map with retries.

Connecting registers the worker plugin (one-thread OpenCV, the index cache) and asks every
worker to check that it sees the data folder (and the database for jobs that write the
catalogue). A worker dying mid-task is Dask's business: the scheduler re-runs the task
elsewhere (placement is a preference, ``allow_other_workers=True``, never a hard
restriction: dask/distributed#7346); the executor reads the scheduler's ``remove-worker``
events afterwards and lists which tasks were re-run, so the output can say so.
"""

import logging
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import CancelledError
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from typing import Any, TypeVar

from distributed import Client, LocalCluster, as_completed
from distributed.security import Security

from geolocate import credentials
from geolocate.distributed.address import client_security, parse_scheduler
from geolocate.distributed.executor import Retry
from geolocate.distributed.site import Site, check_site
from geolocate.distributed.worker import PLUGIN_NAME, GeolocatePlugin
from geolocate.errors import ClusterError, SchedulerUnreachable, WorkerSetupError

T = TypeVar("T")
R = TypeVar("R")
DEFAULT_CACHE_BYTES = 4096 << 20


def connect(address: str, timeout_s: float, security: Security | None = None) -> Client:
    """A client on a running scheduler, or one SchedulerUnreachable naming the address."""
    try:
        return Client(address, timeout=timeout_s, set_as_default=False, security=security)
    except (OSError, TimeoutError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise SchedulerUnreachable(
            f"cannot reach the Dask scheduler at {address} ({reason}): start it "
            "(`geolocate cluster start`, or `dask scheduler` there) or fix --scheduler / "
            "GEOLOCATE_DASK_SCHEDULER"
        ) from None


def _probe(site: Site, need_database: bool, dask_worker: Any) -> None:
    check_site(site, str(dask_worker.address), need_database)


def prepare(
    client: Client,
    site: Site,
    need_database: bool,
    timeout_s: float,
    cache_bytes: int = DEFAULT_CACHE_BYTES,
) -> None:
    """Plugin on every worker (now and later), then every worker checks the site."""
    address = str(client.scheduler_info().get("address", "?"))
    try:
        client.wait_for_workers(1, timeout=timeout_s)
    except TimeoutError:
        raise ClusterError(
            f"the Dask scheduler at {address} has no workers: start some with `dask worker "
            f"{address} --nthreads 1 --preload geolocate.distributed.worker`"
        ) from None
    client.register_plugin(GeolocatePlugin(cache_bytes), name=PLUGIN_NAME)
    answers = client.run(_probe, site, need_database, on_error="return")
    failed = [exc for exc in answers.values() if isinstance(exc, BaseException)]
    if failed:
        first = failed[0]
        more = f" (and {len(failed) - 1} more workers)" if len(failed) > 1 else ""
        if isinstance(first, WorkerSetupError):
            raise WorkerSetupError(f"{first}{more}")
        raise ClusterError(f"a worker failed its setup check: {first}{more}")


@dataclass
class DaskExecutor:
    client: Client
    address: str
    description: str
    retries: list[Retry] = field(default_factory=list)

    def workers(self) -> dict[str, str]:
        # A client whose scheduler died answers with an empty dict (after its reconnection
        # attempts): the job cannot go on.
        info = self.client.scheduler_info(n_workers=-1) if self._alive() else {}
        if "workers" not in info:
            raise self._lost(0, None)
        return {str(w.get("name", addr)): addr for addr, w in info["workers"].items()}

    def _alive(self) -> bool:
        return self.client.status in ("running", "connecting", "newly-created")

    def map(
        self,
        fn: Callable[..., R],
        items: Iterable[T],
        *args: Any,
        label: Callable[[T], str] = str,
        prefer: Callable[[T], Sequence[str]] | None = None,
    ) -> Iterator[R]:
        if not self._alive():
            raise self._lost(0, None)
        token = uuid.uuid4().hex[:8]
        name = getattr(fn, "__name__", "task").strip("_")
        futures = []
        labels: dict[str, str] = {}
        for i, item in enumerate(items):
            key = f"{name}-{i}-{token}"
            placement: dict[str, Any] = {}
            wanted = list(prefer(item)) if prefer is not None else []
            if wanted:
                placement = {"workers": wanted, "allow_other_workers": True}
            futures.append(self.client.submit(fn, item, *args, key=key, pure=False, **placement))
            labels[key] = label(item)
        done = 0
        try:
            for future in as_completed(futures, loop=self.client.loop):
                try:
                    result = future.result()
                except CancelledError:
                    raise self._lost(done, len(futures)) from None
                except OSError as exc:
                    if self.client.status not in ("running", "connecting"):
                        raise self._lost(done, len(futures)) from None
                    raise exc
                done += 1
                future.release()
                yield result
        finally:
            self._note_retries(labels)
            for future in futures:
                if not future.done():
                    future.cancel()

    def _lost(self, done: int, total: int | None) -> SchedulerUnreachable:
        where = f" after {done} of {total} tasks" if total is not None else ""
        return SchedulerUnreachable(
            f"lost the Dask scheduler at {self.address}{where}: the job is incomplete (run it "
            "again: finished items are kept)"
        )

    def _note_retries(self, labels: dict[str, str]) -> None:
        with suppress(Exception):  # a gone scheduler has no events to tell
            for _when, msg in self.client.get_events("all"):
                if not isinstance(msg, dict) or msg.get("action") != "remove-worker":
                    continue
                if msg.get("expected"):
                    continue
                for key in sorted(map(str, msg.get("processing-tasks", ()))):
                    if key in labels:
                        retry = Retry(labels[key], str(msg.get("worker", "?")))
                        if retry not in self.retries:
                            self.retries.append(retry)


def local_cluster(n_workers: int, site: Site) -> LocalCluster:
    """``local:N``: every socket on 127.0.0.1, TLS with credentials that exist only in this
    process's memory (and its workers'), the database password in the workers' environment."""
    full = credentials.known().get(site.database_url or "")
    return LocalCluster(
        n_workers=n_workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",  # ":0" would listen on every interface
        security=Security.temporary(),
        env={"GEOLOCATE_DATABASE_URL": full} if full else None,
        silence_logs=logging.ERROR,
    )


@contextmanager
def dask_executor(
    spec: str,
    site: Site,
    need_database: bool,
    timeout_s: float,
    cache_bytes: int = DEFAULT_CACHE_BYTES,
    *,
    insecure: bool = False,
) -> Iterator[DaskExecutor]:
    """The Dask engine ``spec`` names; ``insecure`` allows plain TCP to another host."""
    kind, value = parse_scheduler(spec)
    cluster: LocalCluster | None = None
    if kind == "local":
        cluster = local_cluster(int(value), site)
        address = str(cluster.scheduler_address)
        description = f"Dask LocalCluster ({value} workers, {address})"
    elif kind == "cluster":
        from geolocate.distributed.cluster import recorded_address

        address = recorded_address(site.path)
        description = f"Dask cluster of `geolocate cluster start` ({address})"
    else:
        address = str(value)
        description = f"Dask scheduler {address}"
    security = client_security(address, site.path, insecure) if cluster is None else None
    try:
        client = (
            Client(cluster, set_as_default=False)
            if cluster
            else connect(address, timeout_s, security)
        )
        try:
            prepare(client, site, need_database, timeout_s, cache_bytes)
            yield DaskExecutor(client, address, description)
        finally:
            with suppress(Exception):
                client.close()
    finally:
        if cluster is not None:
            with suppress(Exception):
                cluster.close()
