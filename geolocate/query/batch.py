"""A batch of queries over one Localizer per process: evaluation and calibration alike.

With one worker the batch runs here, on the Localizer the caller opened (and closes). With
more, each pool process opens its own Localizer on its first task and keeps it for the
rest, so each index is loaded once per process; the caller's is closed first, so its
indexes are not held twice.
"""

from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

from geolocate.database import make_engine, parse_url
from geolocate.parallel import Pool
from geolocate.query.pipeline import Localizer, QueryOptions
from geolocate.workspace import Workspace

T = TypeVar("T")
R = TypeVar("R")

# A pool process's Localizers, kept across its tasks.
_localizers: dict[tuple[str, str, int | None], Localizer] = {}


def localize_batch(
    localizer: Localizer,
    fn: Callable[..., R],
    items: Iterable[T],
    *args: Any,
    workers: int = 1,
) -> Iterator[R]:
    """``fn(localizer, item, *args)`` for each item; in completion order with ``workers`` > 1
    (``fn`` is then a module-level function, run in the pool's processes)."""
    if workers <= 1:
        try:
            for item in items:
                yield fn(localizer, item, *args)
        finally:
            localizer.close()
        return
    localizer.close()
    ws = localizer.ws
    where = (ws.url, ws.data_dir, ws.collection, localizer.options, localizer.cell_set_id)
    with Pool(workers) as pool:
        yield from pool.map(_in_worker, items, where, fn, *args)


def _in_worker(
    item: T,
    where: tuple[str, Any, str, QueryOptions, int | None],
    fn: Callable[..., R],
    *args: Any,
) -> R:
    url, data_dir, collection, options, cell_set_id = where
    key = (url, collection, cell_set_id)
    if key not in _localizers:
        ws = Workspace(make_engine(parse_url(url)), data_dir, collection)
        _localizers[key] = Localizer(ws, options, cell_set_id)
    return fn(_localizers[key], item, *args)
