"""Shared machinery of batch jobs: a bounded process pool and the progress bar."""

import multiprocessing
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, as_completed, wait
from typing import Any, TypeVar

import cv2
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TaskID,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

T = TypeVar("T")
R = TypeVar("R")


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

    def map(self, fn: Callable[..., R], items: Iterable[T], *args: Any) -> Iterator[R]:
        """Results in completion order; at most a few tasks per worker are in flight."""
        if self._executor is None:
            init_worker()
            for item in items:
                yield fn(item, *args)
            return
        window = self.workers * 4
        pending: set[Future[R]] = set()
        for item in items:
            pending.add(self._executor.submit(fn, item, *args))
            if len(pending) >= window:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield future.result()
        for future in as_completed(pending):
            yield future.result()


class RateColumn(ProgressColumn):
    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        return Text(f"{speed:6.1f}/s" if speed else "     -/s")


def progress_bar(enabled: bool) -> Progress:
    return Progress(
        TextColumn("{task.description:22}"),
        BarColumn(),
        MofNCompleteColumn(),
        TaskProgressColumn(),
        RateColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        disable=not enabled,
        transient=False,
    )


def counted_task(
    progress: Progress, description: str
) -> tuple[Callable[[object], None], Callable[[int], None]]:
    """``(advance, start)`` callbacks for a job that learns its size late (an evaluation).

    ``start(n)`` shows the bar (after the job's checks passed, so an error comes alone)
    and, called again, resets it for the next run; ``advance(item)`` counts one done.
    """
    tasks: list[TaskID] = []

    def start(n: int) -> None:
        if tasks:
            progress.reset(tasks[0], total=n)
        else:
            tasks.append(progress.add_task(description, total=n))

    def advance(_: object) -> None:
        progress.advance(tasks[0])

    return advance, start
