"""Which worker owns which cell: rendezvous (highest random weight) hashing.

Every (worker, cell) pair gets a pseudo-random weight from a hash; a cell belongs to the
worker with the highest weight. When a worker joins, it takes only the cells it now wins;
when one leaves, only its cells move, each to its runner-up. No state is stored: any root
that knows the current worker names computes the same owners.
"""

import hashlib
from collections.abc import Iterable, Sequence


def weight(worker: str, item: int | str) -> int:
    """A stable 64-bit weight of (worker, item): the same on every machine and run."""
    digest = hashlib.blake2b(f"{worker}\0{item}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def owner(item: int | str, workers: Sequence[str]) -> str:
    """The worker that owns ``item`` among ``workers`` (ties, never seen, by name)."""
    if not workers:
        raise ValueError("no workers to place on")
    return max(workers, key=lambda w: (weight(w, item), w))


def owners(items: Iterable[int | str], workers: Sequence[str]) -> dict[int | str, str]:
    """``item -> owner`` for every item."""
    return {item: owner(item, workers) for item in items}


def ranked(item: int | str, workers: Sequence[str]) -> list[str]:
    """Workers in order of preference for ``item``: the owner first, then its runners-up."""
    return sorted(workers, key=lambda w: (weight(w, item), w), reverse=True)
