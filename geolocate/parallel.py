"""Shared machinery of batch jobs: a bounded process pool."""

import multiprocessing
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, as_completed, wait
from typing import Any, TypeVar

import cv2

T = TypeVar("T")
R = TypeVar("R")


def workers_or_all(n: int) -> int:
    """A worker count where 0 means every core of this machine (the CLI's ``-j 0``)."""
    return n if n > 0 else multiprocessing.cpu_count() or 1


def init_worker() -> None:
    cv2.setNumThreads(1)  # parallelism comes from processes; threads would oversubscribe


class Pool:
    """Bounded parallel map over a process pool (inline when workers == 1)."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._executor: ProcessPoolExecutor | None = None

    def __enter__(self) -> "Pool":
        if self.workers > 1:
            self._executor = ProcessPoolExecutor(
                self.workers,
                mp_context=multiprocessing.get_context("forkserver"),
                initializer=init_worker,
            )
        return self

    def __exit__(self, *exc: object) -> None:
        if self._executor is not None:
            self._executor.shutdown(cancel_futures=True)

    def map(
        self, fn: Callable[..., R], items: Iterable[T], *args: Any, ordered: bool = False
    ) -> Iterator[R]:
        """Results in completion order (``ordered``: in the order of ``items``); at most a
        few tasks per worker are in flight."""
        if self._executor is None:
            init_worker()
            for item in items:
                yield fn(item, *args)
            return
        window = self.workers * 4
        if ordered:
            queue: deque[Future[R]] = deque()
            for item in items:
                queue.append(self._executor.submit(fn, item, *args))
                if len(queue) >= window:
                    yield queue.popleft().result()
            while queue:
                yield queue.popleft().result()
            return
        pending: set[Future[R]] = set()
        for item in items:
            pending.add(self._executor.submit(fn, item, *args))
            if len(pending) >= window:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield future.result()
        for future in as_completed(pending):
            yield future.result()
