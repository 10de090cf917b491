"""Progress of a stage, reported through one callback type; the library never draws.

A stage calls ``progress(Event(...))``: ``total`` starts (or restarts) a counted task,
``advance`` counts units done, ``note`` is a line for the log. The CLI renders events as
bars and lines on stderr (:mod:`geolocate.cli.progress`); a notebook passes its own
callable or :func:`silent`.
"""

from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Event:
    task: str  # what is being counted: "ingesting", "building indexes", ...
    advance: int = 0  # units finished since the last event of this task
    total: int | None = None  # given: (re)starts the task with this many units
    note: str | None = None  # a line worth logging (a step begun, a thing skipped)
    detail: bool = False  # a note only --verbose shows


Progress = Callable[[Event], None]


def silent(_: Event) -> None:
    """A Progress that ignores everything."""


def note(progress: Progress, text: str, *, detail: bool = False) -> None:
    """Log one line through ``progress``."""
    progress(Event("", note=text, detail=detail))
