"""Progress events drawn for people: rich bars and log lines, always on stderr.

Every long command makes one :class:`Reporter` and hands it to the library as its
``progress`` callback; stdout stays for results, so commands pipe cleanly. ``--quiet``
shows nothing but errors; ``--verbose`` also shows the detail notes.
"""

from types import TracebackType

from rich.console import Console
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

from geolocate.progress import Event

err = Console(stderr=True, highlight=False, soft_wrap=True)


class _Rate(ProgressColumn):
    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        return Text(f"{speed:6.1f}/s" if speed else "     -/s")


class Reporter:
    """A :data:`~geolocate.progress.Progress` callback: bars and notes on stderr.

    Use it as a context manager around the library call, so the bars stop cleanly (also
    when the call raises) before anything is printed on stdout.
    """

    def __init__(self, *, quiet: bool = False, verbose: bool = False) -> None:
        self.quiet, self.verbose = quiet, verbose
        self._bars = Progress(
            TextColumn("{task.description:22}"),
            BarColumn(),
            MofNCompleteColumn(),
            TaskProgressColumn(),
            _Rate(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=err,
            disable=quiet,
            transient=False,
        )
        self._tasks: dict[str, TaskID] = {}
        self._live = False

    def __enter__(self) -> "Reporter":
        return self  # the bars start with the first counted task: an early error comes alone

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._live:
            self._bars.stop()
            self._live = False

    def note(self, text: str) -> None:
        """A log line from the CLI itself (not shown with --quiet)."""
        self(Event("", note=text))

    def __call__(self, event: Event) -> None:
        if event.note is not None and not self.quiet and (self.verbose or not event.detail):
            self._bars.console.print(event.note)
        if event.total is not None:
            if event.total == 0:  # nothing to count: no "0/0 0%" bar
                return
            if event.task in self._tasks:
                self._bars.reset(self._tasks[event.task], total=event.total)
            else:
                self._tasks[event.task] = self._bars.add_task(event.task, total=event.total)
            if not self._live and not self.quiet:
                self._bars.start()
                self._live = True
        if event.advance and event.task in self._tasks:
            self._bars.advance(self._tasks[event.task], event.advance)
