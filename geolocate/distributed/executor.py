"""One executor interface, two engines: the local process pool and a Dask cluster.

A batch job (index builds, later feature extraction and evaluation) is a map of a
module-level function over items; the executor runs it and yields results in completion
order. Which engine runs it is the user's choice, one option for every command:

    no scheduler        the local process pool (geolocate.parallel.Pool): exactly today's
    local:N             a Dask LocalCluster the command starts: N worker processes, 1 thread
    tcp://HOST:PORT     a running Dask scheduler (a real cluster, or `geolocate cluster start`)
    cluster             the cluster `geolocate cluster start` recorded in the data folder

The option is ``--scheduler``, else ``GEOLOCATE_DASK_SCHEDULER``. A running
``cluster start`` cluster is *not* used implicitly: without either, behaviour is today's.
"""

from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

from geolocate.distributed.site import Site
from geolocate.parallel import Pool

if TYPE_CHECKING:
    from geolocate.config import Settings

T = TypeVar("T")
R = TypeVar("R")


@dataclass(frozen=True)
class Retry:
    """A task the cluster ran again because the worker it was on died."""

    task: str  # the caller's label of the item
    worker: str  # the lost worker's address

    def __str__(self) -> str:
        return f"{self.task}: re-run elsewhere after worker {self.worker} died while it held it"


class Executor(Protocol):
    """Runs ``fn(item, *args)`` for every item; results in completion order."""

    description: str
    retries: list[Retry]

    def map(
        self,
        fn: Callable[..., R],
        items: Iterable[T],
        *args: Any,
        label: Callable[[T], str] = str,
        prefer: Callable[[T], Sequence[str]] | None = None,
    ) -> Iterator[R]:
        """``prefer(item)``: workers that should run it if they can (loose placement)."""
        ...

    def workers(self) -> dict[str, str]:
        """Worker name -> address of the workers tasks may prefer (empty: the local pool).

        Placement hashes names, not addresses: a worker restarted under its name (``dask
        worker --name``) keeps its cells although its port changed.
        """
        ...


@dataclass
class LocalExecutor:
    """Today's process pool (inline for one worker), behind the executor interface."""

    pool: Pool
    description: str = "local process pool"
    retries: list[Retry] = field(default_factory=list)

    def map(
        self,
        fn: Callable[..., R],
        items: Iterable[T],
        *args: Any,
        label: Callable[[T], str] = str,
        prefer: Callable[[T], Sequence[str]] | None = None,
    ) -> Iterator[R]:
        return self.pool.map(fn, items, *args)

    def workers(self) -> dict[str, str]:
        return {}


@contextmanager
def open_executor(
    scheduler: str | None,
    workers: int,
    site: Site,
    *,
    need_database: bool = False,
    connect_timeout_s: float = 10.0,
    worker_cache_bytes: int = 4096 << 20,
    insecure: bool = False,
) -> Iterator[Executor]:
    """The engine ``scheduler`` names (None: the local pool of ``workers`` processes).

    On Dask every worker is first checked to see ``site`` (its data folder, and the
    database when ``need_database``): a worker that cannot is one clear error, up front.
    Workers without their own plugin (``--preload``) get one with ``worker_cache_bytes``.
    ``insecure``: allow a plain ``tcp://`` scheduler on another host (see address.py).
    """
    if scheduler is None:
        with Pool(workers) as pool:
            plural = "es" if workers > 1 else ""
            yield LocalExecutor(pool, f"local process pool ({workers} process{plural})")
        return
    from geolocate.distributed.dask_engine import dask_executor

    with dask_executor(
        scheduler, site, need_database, connect_timeout_s, worker_cache_bytes, insecure=insecure
    ) as executor:
        yield executor


def executor_for(
    settings: "Settings", scheduler: str | None, workers: int, url: str, *, need_db: bool
) -> tuple[Site, AbstractContextManager[Executor]]:
    """The engine the user asked for — ``scheduler``, else the settings'
    ``GEOLOCATE_DASK_SCHEDULER``, else the local pool — and the site its workers must see."""
    from geolocate.distributed.site import make_site

    site = make_site(settings.data_dir, url)
    return site, open_executor(
        scheduler if scheduler is not None else settings.dask_scheduler,
        workers,
        site,
        need_database=need_db,
        connect_timeout_s=settings.dask_connect_timeout_s,
        worker_cache_bytes=settings.worker_cache_mb << 20,
        insecure=settings.dask_insecure,
    )
