"""Loaded indexes kept across queries, least recently used first out, within a byte budget.

An index is *pinned* while it is searched (:meth:`IndexCache.use`) and is never closed
then: closing a FLANN index under a search frees its trees and crashes the process
(segmentation fault, or ``FLANNException ... current index deleted``). Eviction closes
only unpinned indexes; one that is pinned while the cache is over its budget is closed
when its last user releases it. So the budget bounds what is kept *between* searches;
what is searched at once is bounded by the caller (a query searches its cells in turns,
:func:`turns`), and one index larger than the budget is still searched, then closed.

The cache is shared by a process's threads (a query's threads, a server's requests, a
Dask worker's tasks): every change happens under one lock, and two threads that need the
same index load it once.
"""

import threading
from collections import Counter, OrderedDict
from collections.abc import Callable, Hashable, Iterator, Sequence
from contextlib import contextmanager
from typing import TypeVar

from geolocate.index.flann import LoadedIndex

T = TypeVar("T")


class IndexCache:
    """At most ``budget_bytes`` of unpinned index files kept in memory."""

    def __init__(self, budget_bytes: int) -> None:
        self.budget = budget_bytes
        self._items: OrderedDict[Hashable, LoadedIndex] = OrderedDict()
        self._pins: Counter[Hashable] = Counter()
        self._doomed: dict[Hashable, list[LoadedIndex]] = {}  # discarded while pinned
        self._lock = threading.Lock()
        self._loading: dict[Hashable, threading.Lock] = {}  # one load per key at a time
        self.loads = 0
        self.hits = 0

    @property
    def resident_bytes(self) -> int:
        with self._lock:
            return self._resident_bytes()

    def _resident_bytes(self) -> int:
        return sum(index.file_bytes for index in self._items.values())

    @contextmanager
    def use(self, key: Hashable, load: Callable[[], LoadedIndex]) -> Iterator[LoadedIndex]:
        """The index of ``key`` (from the cache, or ``load()``), pinned for the block."""
        index = self._pin(key, load)
        try:
            yield index
        finally:
            self._unpin(key)

    def _pin(self, key: Hashable, load: Callable[[], LoadedIndex]) -> LoadedIndex:
        with self._lock:
            loading = self._loading.setdefault(key, threading.Lock())
        with loading:
            with self._lock:
                index = self._items.get(key)
                if index is not None:
                    self.hits += 1
                    self._items.move_to_end(key)
                    self._pins[key] += 1
                    return index
            index = load()  # outside the cache's lock: other keys load and search meanwhile
            with self._lock:
                self.loads += 1
                self._items[key] = index
                self._pins[key] += 1
                self._evict()
            return index

    def _unpin(self, key: Hashable) -> None:
        with self._lock:
            self._pins[key] -= 1
            if self._pins[key] > 0:
                return
            del self._pins[key]
            for doomed in self._doomed.pop(key, []):
                doomed.close()
            self._evict()

    def _evict(self) -> None:
        """Close unpinned indexes, least recently used first, until within the budget."""
        for key in list(self._items):
            if self._resident_bytes() <= self.budget:
                return
            if not self._pins[key]:
                self._items.pop(key).close()

    def discard(self, key: Hashable) -> None:
        """Drop ``key``'s index: closed now, or by its last user if it is being searched."""
        with self._lock:
            index = self._items.pop(key, None)
            if index is None:
                return
            if self._pins[key]:
                self._doomed.setdefault(key, []).append(index)
            else:
                index.close()

    def clear(self) -> None:
        with self._lock:
            keys = list(self._items)
        for key in keys:
            self.discard(key)

    def items(self) -> list[tuple[Hashable, LoadedIndex]]:
        """The resident indexes, least recently used first."""
        with self._lock:
            return list(self._items.items())

    def pinned(self) -> int:
        """How many indexes are being searched now."""
        with self._lock:
            return sum(1 for n in self._pins.values() if n)

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)


def turns(items: Sequence[T], size: Callable[[T], int], budget: int) -> list[list[T]]:
    """``items`` in order, cut into runs of at most ``budget`` bytes (an item larger than
    the budget alone in its own): what one query loads and searches at once."""
    out: list[list[T]] = []
    total = 0
    for item in items:
        n = size(item)
        if out and out[-1] and total + n <= budget:
            out[-1].append(item)
            total += n
        else:
            out.append([item])
            total = n
    return out
