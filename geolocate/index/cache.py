"""Loaded indexes kept across queries, least recently used first out, within a byte budget."""

from collections import OrderedDict
from collections.abc import Callable, Hashable

from geolocate.index.flann import LoadedIndex


class IndexCache:
    """At most ``budget_bytes`` of index files in memory (one index may exceed it alone)."""

    def __init__(self, budget_bytes: int) -> None:
        self.budget = budget_bytes
        self._items: OrderedDict[Hashable, LoadedIndex] = OrderedDict()
        self.loads = 0
        self.hits = 0

    @property
    def resident_bytes(self) -> int:
        return sum(index.file_bytes for index in self._items.values())

    def get(self, key: Hashable, load: Callable[[], LoadedIndex]) -> LoadedIndex:
        if key in self._items:
            self.hits += 1
            self._items.move_to_end(key)
            return self._items[key]
        index = load()
        self.loads += 1
        self._items[key] = index
        while len(self._items) > 1 and self.resident_bytes > self.budget:
            _, evicted = self._items.popitem(last=False)
            evicted.close()
        return index

    def discard(self, key: Hashable) -> None:
        index = self._items.pop(key, None)
        if index is not None:
            index.close()

    def clear(self) -> None:
        for key in list(self._items):
            self.discard(key)

    def items(self) -> list[tuple[Hashable, LoadedIndex]]:
        """The resident indexes, least recently used first."""
        return list(self._items.items())

    def __len__(self) -> int:
        return len(self._items)
