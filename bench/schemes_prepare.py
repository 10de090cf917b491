"""The preparing steps of bench/schemes.py: render, ingest, cell sets, indexes — stage calls,
each of which reuses what is already done (the stage contract).

Kept apart from the evaluations and the main function so that each file reads on its own.
"""

import argparse
import os
import sys
import time
from pathlib import Path

from geolocate.catalogue import collections
from geolocate.catalogue.cellsets import find_baseline
from geolocate.cells import DynamicOptions, build_dynamic
from geolocate.evaluate.fixed_match import load_positions
from geolocate.index.build import IndexOptions
from geolocate.index.build import build_indexes as index_stage
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.progress import Event, Progress
from geolocate.workspace import Workspace

ORIGIN = (55.7047, 13.1910)


def say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class LogLines:
    """Progress of the stages as log lines on stderr (a bench runs unattended): the notes,
    and each counted task at every tenth of its total, with the time it has taken so far
    and what is left at that pace."""

    def __init__(self) -> None:
        self.tasks: dict[str, tuple[int, int, float]] = {}  # task -> done, total, started

    def __call__(self, event: Event) -> None:
        if event.note:
            say(event.note)
        if event.total is not None:
            self.tasks[event.task] = (0, event.total, time.perf_counter())
        elif event.advance and event.task in self.tasks:
            done, total, started = self.tasks[event.task]
            step = max(1, total // 10)
            now = done + event.advance
            self.tasks[event.task] = (now, total, started)
            if now // step > done // step or now == total:
                spent = time.perf_counter() - started
                left = spent / now * (total - now)
                say(f"    {event.task}: {now}/{total}, {spent / 60:.1f} min, ~{left / 60:.0f} left")


PROGRESS: Progress = LogLines()


class Steps:
    """Wall seconds per step, and which steps only reused what was there."""

    def __init__(self) -> None:
        self.load_before = os.getloadavg()
        self.seconds: dict[str, float] = {}
        self.reused: dict[str, bool] = {}
        self._t = time.perf_counter()

    def done(self, step: str, reused: bool = False) -> None:
        now = time.perf_counter()
        self.seconds[step] = round(now - self._t, 1)
        self.reused[step] = reused
        self._t = now
        say(f"  {step}: {self.seconds[step]:.1f} s" + (" (reused)" if reused else ""))


def render(world: Path, args: argparse.Namespace, steps: Steps) -> None:
    if (world / "world.json").is_file() and (world / "manifest.csv").is_file():
        say(f"[1] world: reusing {world}")
        steps.done("render city", reused=True)
        return
    from geolocate.synth.city import CityParams, make_city

    say(f"[1] world: rendering {args.images} images and {args.queries} queries into {world}")
    params = CityParams(
        args.images, args.queries, args.seed, ORIGIN, None, args.workers, args.density_contrast
    )
    make_city(world, params, overwrite=True, progress=PROGRESS)
    steps.done("render city")


def ingest_db(ws: Workspace, world: Path, workers: int, steps: Steps) -> int:
    """Ingest the database images (photos that failed before are not retried)."""
    say(f"[2] ingest: the database images into {ws.collection!r}")
    summary = ingest(
        ws,
        [world / "manifest.csv"],
        IngestOptions(role="db", workers=workers, retry_failed=False),
        PROGRESS,
    )
    steps.done("ingest", reused=summary.ingested == 0 and not summary.failures)
    with ws.engine.connect() as conn:
        return collections.image_counts(conn, ws.require())["n_ready"]


def dynamic_sets(ws: Workspace, n_maxes: list[int], workers: int, steps: Steps) -> dict[int, int]:
    """n_max -> set id. The first n_max is the serving (current) set; the others are
    baseline sets, so that fixed and single are matched to the first."""
    with ws.engine.connect() as conn:
        col = collections.require(conn, ws.collection)
        digest = load_positions(conn, col.id).digest()
    found: dict[int, int] = {}
    reused = True
    for i, n_max in enumerate(n_maxes):
        key = {"scheme": "dynamic", "n_max": n_max, "images_sha256": digest}
        if i > 0:
            with ws.engine.connect() as conn:
                have = find_baseline(conn, col.id, key)
            if have is not None:
                found[n_max] = have
                continue
        options = DynamicOptions(n_max=n_max, connections=workers)
        if i > 0:
            options = DynamicOptions(
                n_max=n_max, connections=workers, purpose="baseline", extra_params={"baseline": key}
            )
        report = build_dynamic(ws, options, PROGRESS)
        reused = reused and report.reused
        found[n_max] = report.set_id
        say(f"  dynamic n_max {n_max}: {report.n_cells} cells")
    steps.done("dynamic cell sets", reused=reused)
    return found


def build_indexes(ws: Workspace, set_ids: list[int], workers: int) -> bool:
    """Build every stale index of these sets; True when there was nothing to build."""
    built = [
        index_stage(ws, IndexOptions(workers=workers, cell_set_id=set_id), PROGRESS)
        for set_id in set_ids
    ]
    return not any(built)
