"""Shared machinery of batch jobs: a bounded process pool."""

import multiprocessing
import os
import select
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, as_completed, wait
from typing import Any, TypeVar

import cv2

from geolocate import credentials

T = TypeVar("T")
R = TypeVar("R")


def workers_or_all(n: int) -> int:
    """A worker count where 0 means every core of this machine (the CLI's ``-j 0``)."""
    return n if n > 0 else multiprocessing.cpu_count() or 1


# In a pool worker: the job that started the pool (pid, and a pidfd where there are pidfds).
_parent: tuple[int, int | None] | None = None


def init_worker(parent_pid: int | None = None, urls: dict[str, str] | None = None) -> None:
    cv2.setNumThreads(1)  # parallelism comes from processes; threads would oversubscribe
    if urls:  # the database passwords the job holds, for tasks whose URLs carry none
        credentials.remember(urls)
    if parent_pid is not None:
        watch_parent(parent_pid)


def watch_parent(pid: int) -> None:
    """End this worker the moment process ``pid`` (the job that started the pool) dies.

    A kill -9 of the job leaves its workers blocked on the task queue, whose other end
    they hold themselves, and they keep the forkserver and resource tracker alive too.
    PR_SET_PDEATHSIG cannot help: a forkserver worker's parent is the forkserver, not the
    job. A thread waits on a pidfd of the job instead (polls where there are no pidfds)
    and exits the process at once: its database connections drop, so an open transaction
    rolls back, and no task finished later is committed.
    """
    global _parent
    try:
        fd: int | None = os.pidfd_open(pid)
    except ProcessLookupError:
        os._exit(1)
    except (AttributeError, OSError):  # not Linux >= 5.3
        fd = None
    _parent = (pid, fd)

    def wait() -> None:
        if fd is not None:
            select.select([fd], [], [])  # readable once the process has terminated
        else:
            while parent_alive():
                time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=wait, name="parent-watch", daemon=True).start()


def parent_alive() -> bool:
    """False in a pool worker whose job has died; True anywhere else."""
    if _parent is None:
        return True
    pid, fd = _parent
    if fd is not None:
        return not select.select([fd], [], [], 0)[0]
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def exit_if_orphaned() -> None:
    """Call right before a worker commits: a job killed a moment ago gets no commit."""
    if not parent_alive():
        os._exit(1)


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
                initargs=(os.getpid(), credentials.known()),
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
