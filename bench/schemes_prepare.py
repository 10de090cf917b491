"""The preparing steps of bench/schemes.py: render, ingest, cell sets, indexes; each reused.

Kept apart from the evaluations and the main function so that each file reads on its own.
"""

import argparse
import sys
import time
from pathlib import Path

from sqlalchemy import Engine, text

from geolocate.cells import build_dynamic
from geolocate.evaluate import schemes
from geolocate.index import build as index_build
from geolocate.index.flann import IndexParams
from geolocate.ingest import catalogue
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.parallel import progress_bar

ORIGIN = (55.7047, 13.1910)
PROGRESS = sys.stdout.isatty()


def say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class Steps:
    """Wall seconds per step, and which steps only reused what was there."""

    def __init__(self) -> None:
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
    with progress_bar(PROGRESS) as progress:
        task = progress.add_task("rendering", total=args.images + args.queries)
        make_city(world, params, overwrite=True, on_progress=lambda n: progress.advance(task, n))
    steps.done("render city")


def ingest_db(
    engine: Engine, data_dir: Path, world: Path, collection: str, workers: int, steps: Steps
) -> int:
    with open(world / "manifest.csv") as handle:
        n_db = sum(1 for line in handle if line.rstrip().endswith(",db,"))
    ready, failed = _ingested(engine, collection)
    if ready + failed >= n_db:
        say(f"[2] ingest: {ready} images of {collection!r} already stored")
        steps.done("ingest", reused=True)
        return ready
    say(f"[2] ingest: {n_db - ready} database images into {collection!r}")
    ingest(
        engine,
        data_dir,
        [world / "manifest.csv"],
        IngestOptions(collection=collection, role="db", workers=workers, progress=PROGRESS),
    )
    steps.done("ingest")
    return _ingested(engine, collection)[0]


def _ingested(engine: Engine, collection: str) -> tuple[int, int]:
    with engine.connect() as conn:
        col = catalogue.find_collection(conn, collection)
        if col is None:
            return 0, 0
        row = conn.execute(
            text(
                "SELECT (SELECT count(*) FROM images WHERE collection_id = :c "
                "AND status = 'ready'), "
                "(SELECT count(*) FROM ingest_failures WHERE collection_id = :c)"
            ),
            {"c": col.id},
        ).one()
    return int(row[0]), int(row[1])


def dynamic_sets(
    engine: Engine, collection: str, n_maxes: list[int], workers: int, steps: Steps
) -> dict[int, int]:
    """n_max -> set id. The first n_max is the serving (current) set; the others are
    baseline sets, so that fixed and single are matched to the first."""
    with engine.connect() as conn:
        col = catalogue.require_collection(conn, collection)
        digest = schemes.load_positions(conn, col.id).digest()
        n_images = len(schemes.load_positions(conn, col.id).ids)
        current = conn.execute(
            text(
                "SELECT s.id, s.scheme, s.params, s.n_images FROM cell_sets s "
                "WHERE s.id = current_cell_set(:c)"
            ),
            {"c": col.id},
        ).first()
    found: dict[int, int] = {}
    reused = True
    for i, n_max in enumerate(n_maxes):
        if i == 0:
            if (
                current is not None
                and current.scheme == "dynamic"
                and current.params.get("n_max") == n_max
                and current.n_images == n_images
            ):
                found[n_max] = int(current.id)
                continue
            report = build_dynamic(engine, collection, n_max=n_max, workers=workers)
        else:
            key = {"scheme": "dynamic", "n_max": n_max, "images_sha256": digest}
            with engine.connect() as conn:
                have = schemes.find_baseline(conn, col.id, key)
            if have is not None:
                found[n_max] = have
                continue
            report = build_dynamic(
                engine,
                collection,
                n_max=n_max,
                workers=workers,
                purpose="baseline",
                extra_params={"baseline": key},
            )
        reused = False
        found[n_max] = report.set_id
        say(f"  dynamic n_max {n_max}: {report.n_cells} cells")
    steps.done("dynamic cell sets", reused=reused)
    return found


def build_indexes(
    engine: Engine, data_dir: Path, collection: str, set_ids: list[int], workers: int
) -> bool:
    """Build every stale index of these sets; True when there was nothing to build."""
    with engine.connect() as conn:
        col = catalogue.require_collection(conn, collection)
    nothing = True
    for set_id in set_ids:
        todo = index_build.plan(
            engine, data_dir, col.id, "stale", IndexParams(), cell_set_id=set_id
        )
        if not todo:
            continue
        nothing = False
        say(f"  set {set_id}: building {len(todo)} cell indexes")
        with progress_bar(PROGRESS) as progress:
            task = progress.add_task("building indexes", total=len(todo))
            for _ in index_build.build_many(engine, data_dir, col.id, todo, IndexParams(), workers):
                progress.advance(task)
    return nothing
