"""The README's main job: the whole flow on one world, with numbers and pictures at the end.

world (synthetic city, or a folder of real photos with a manifest) → ingest the database
images → dynamic cells → one index per cell → evaluate the queries without and with a
simulated GPS prior → summary table and plots.

Every step reuses what an earlier run left: the rendered city (complete once its
``world.json`` exists), the ingested images (content hashes), the cell set (same n_max and
the same images), the indexes (not stale), and the evaluation runs (same parameters, same
cell set, same code version). A killed demo re-run goes on where it stopped.
"""

import csv
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, text

from geolocate.cells import plots as cell_plots
from geolocate.cells.splitter import build_dynamic
from geolocate.errors import ConfigError
from geolocate.evaluate import plots as eval_plots
from geolocate.evaluate import runs
from geolocate.evaluate.job import run_evaluation
from geolocate.evaluate.metrics import Outcome
from geolocate.evaluate.report import draw_top_match, max_side_of, write_report
from geolocate.evaluate.runner import EvalOptions
from geolocate.index import build as index_build
from geolocate.index.flann import IndexParams
from geolocate.ingest import catalogue
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.parallel import counted_task, progress_bar

Say = Callable[[str], None]


@dataclass(frozen=True)
class DemoOptions:
    images: int = 2000  # synthetic database images
    queries: int = 50
    seed: int = 1
    prior_m: float = 200.0  # radius of the simulated GPS prior
    n_max: int | None = None  # None: a tenth of the database, at least 6
    data: Path | None = None  # a folder of real photos with manifest.csv (role column)
    out: Path | None = None  # None: <data folder>/demo/results-<collection>
    workers: int = 0  # 0: all cores
    fresh: bool = False  # evaluate again even if the same runs are stored
    progress: bool = True


@dataclass
class DemoResult:
    collection: str
    world: Path
    out: Path
    runs: dict[str, int]  # label -> run id
    summaries: dict[str, Any]  # label -> summary dict
    files: list[Path] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)  # per step

    def as_dict(self) -> dict[str, Any]:
        return {
            "collection": self.collection,
            "world": str(self.world),
            "out": str(self.out),
            "runs": self.runs,
            "summaries": self.summaries,
            "files": [str(f) for f in self.files],
            "reused": self.reused,
            "seconds": self.seconds,
        }


def small() -> DemoOptions:
    """The reduced size CI runs end to end (about a minute)."""
    return DemoOptions(images=240, queries=16, seed=11)


def run_demo(engine: Engine, data_dir: Path, options: DemoOptions, say: Say) -> DemoResult:
    reused: list[str] = []
    seconds: dict[str, float] = {}
    lap = _stopwatch(seconds)
    world, collection = _world(data_dir, options, say, reused)
    lap("world")
    manifest = world / "manifest.csv"
    workers = options.workers or os.cpu_count() or 1

    n_db = _rows(manifest, "db")
    n_ready, n_failed = _ingested(engine, collection)
    if n_ready + n_failed >= n_db:
        say(
            f"[2/6] ingest: {n_ready} database images of {collection!r} already stored"
            + (f" ({n_failed} failed before: `geolocate ingest --report`)" if n_failed else "")
        )
        reused.append("ingest")
    else:
        say(f"[2/6] ingest: {n_db - n_ready} database images into collection {collection!r}")
        summary = ingest(
            engine,
            data_dir,
            [manifest],
            IngestOptions(
                collection=collection, role="db", workers=workers, progress=options.progress
            ),
        )
        if summary.failures:
            reasons = ", ".join(f"{n} {r}" for r, n in summary.failed_by_reason.items())
            say(
                f"  skipped {len(summary.failures)} photos ({reasons}): "
                f"`geolocate ingest --report -c {collection}` lists them"
            )
        n_ready, _ = _ingested(engine, collection)

    lap("ingest")
    n_max = options.n_max or max(6, n_ready // 10)
    if _current_set_matches(engine, collection, n_max, n_ready):
        say(f"[3/6] cells: the current dynamic set (n_max {n_max}) covers every image")
        reused.append("cells")
    else:
        say(f"[3/6] cells: splitting {n_ready} images with n_max {n_max}")
        report = build_dynamic(engine, collection, n_max=n_max, workers=workers)
        say(
            f"  {report.n_cells} cells, radius {report.min_radius_m:.0f}"
            f" to {report.max_radius_m:.0f} m"
        )

    lap("cells")
    with engine.connect() as conn:
        col = catalogue.require_collection(conn, collection)
    todo = index_build.plan(engine, data_dir, col.id, "stale", IndexParams())
    if not todo:
        say("[4/6] indexes: every cell's index is up to date")
        reused.append("indexes")
    else:
        say(f"[4/6] indexes: building {len(todo)} cell indexes")
        with progress_bar(options.progress) as progress:
            task = progress.add_task("building indexes", total=len(todo))
            for _ in index_build.build_many(engine, data_dir, col.id, todo, IndexParams(), workers):
                progress.advance(task)

    lap("indexes")
    out = options.out or data_dir / "demo" / f"results-{collection}"
    variants = {"no prior": None, f"prior {options.prior_m:g} m": options.prior_m}
    run_ids: dict[str, int] = {}
    outcomes: dict[str, list[Outcome]] = {}
    summaries: dict[str, Any] = {}
    n_queries = _rows(manifest, "query")
    for i, (label, radius) in enumerate(variants.items()):
        say(f"[5/6] evaluate ({label}): {n_queries} queries")
        stored = (
            None
            if options.fresh
            else _stored_run(engine, collection, f"demo: {label}", radius, options.seed)
        )
        if stored is not None:
            say(f"  reusing run {stored.id} (same queries, cells, code)")
            reused.append(f"run {stored.id}")
        else:
            with progress_bar(options.progress) as progress:
                advance, on_start = counted_task(progress, "localizing queries")
                job = run_evaluation(
                    engine,
                    data_dir,
                    collection,
                    manifest,
                    EvalOptions(prior_radius_m=radius, seed=options.seed, workers=workers),
                    label=f"demo: {label}",
                    out_dir=out / f"run-{'prior' if i else 'no-prior'}",
                    advance=advance,
                    on_start=on_start,
                )
            with engine.connect() as conn:
                stored = runs.load(conn, job.run_id)
        run_ids[label] = stored.id
        outcomes[label] = stored.outcomes
        summaries[label] = stored.summary.as_dict()
        lap(f"evaluate ({label})")

    say(f"[6/6] plots into {out}")
    files = cell_plots.write_plots(engine, out, collection)
    files += eval_plots.write_plots(outcomes, 80.0, 50, out)
    files += _example_matches(engine, collection, outcomes["no prior"], out)
    files.append(write_report(engine, run_ids["no prior"], out / "report"))
    lap("plots")
    return DemoResult(collection, world, out, run_ids, summaries, files, reused, seconds)


def _stopwatch(seconds: dict[str, float]) -> Callable[[str], None]:
    """``lap(step)`` records the seconds since the previous lap (or the start) under step."""
    last = [time.perf_counter()]

    def lap(step: str) -> None:
        now = time.perf_counter()
        seconds[step] = round(now - last[0], 2)
        last[0] = now

    return lap


def _world(data_dir: Path, options: DemoOptions, say: Say, reused: list[str]) -> tuple[Path, str]:
    if options.data is not None:
        manifest = options.data / "manifest.csv"
        if not manifest.is_file():
            raise ConfigError(
                f"--data {options.data}: needs a manifest.csv with path,lat,lon,role "
                "(role db or query), like ../shared/data/lund"
            )
        with open(manifest, newline="") as handle:
            header = next(csv.reader(handle), [])
        if "role" not in [h.strip() for h in header]:
            raise ConfigError(
                f"{manifest}: no role column: mark each row db or query to split the photos"
            )
        say(f"[1/6] world: real photos in {options.data}")
        return options.data.resolve(), f"demo-{options.data.resolve().name}"
    name = f"city-{options.images}-{options.queries}-s{options.seed}"
    world = data_dir / "demo" / name
    if (world / "world.json").is_file() and (world / "manifest.csv").is_file():
        say(f"[1/6] world: reusing the synthetic city in {world}")
        reused.append("world")
    else:
        from geolocate.synth.city import CityParams, make_city  # cv2, scipy: only when used

        say(f"[1/6] world: rendering a synthetic city of {options.images} images in {world}")
        params = CityParams(
            options.images, options.queries, options.seed, (55.7047, 13.1910), None,
            options.workers or None,
        )  # fmt: skip
        with progress_bar(options.progress) as progress:
            task = progress.add_task("rendering", total=options.images + options.queries)
            make_city(
                world, params, overwrite=True, on_progress=lambda n: progress.advance(task, n)
            )
    return world, f"demo-{name}"


def _rows(manifest: Path, role: str) -> int:
    with open(manifest, newline="") as handle:
        return sum(1 for r in csv.DictReader(handle) if (r.get("role") or "").strip() == role)


def _ingested(engine: Engine, collection: str) -> tuple[int, int]:
    """(images ready, photos that failed) of the collection; failures are not retried."""
    with engine.connect() as conn:
        col = catalogue.find_collection(conn, collection)
        if col is None:
            return 0, 0
        ready, failed = conn.execute(
            text(
                "SELECT (SELECT count(*) FROM images WHERE collection_id = :c "
                "AND status = 'ready'), "
                "(SELECT count(*) FROM ingest_failures WHERE collection_id = :c)"
            ),
            {"c": col.id},
        ).one()
        return int(ready), int(failed)


def _current_set_matches(engine: Engine, collection: str, n_max: int, n_images: int) -> bool:
    with engine.connect() as conn:
        row = conn.execute(
            text(
                "SELECT s.scheme, s.params, s.n_images FROM collections c "
                "JOIN cell_sets s ON s.id = current_cell_set(c.id) WHERE c.name = :n"
            ),
            {"n": collection},
        ).first()
    return (
        row is not None
        and row.scheme == "dynamic"
        and row.params.get("n_max") == n_max
        and row.n_images == n_images
    )


def _stored_run(
    engine: Engine, collection: str, label: str, radius: float | None, seed: int
) -> runs.StoredRun | None:
    """The newest stored demo run with these parameters on the current cells and code.

    Never from edited code (a ``.dirty`` version): its numbers may be out of date.
    """
    version = runs.code_version()
    if version.endswith(".dirty"):
        return None
    prior = EvalOptions(prior_radius_m=radius).prior_label
    with engine.connect() as conn:
        current = conn.execute(
            text("SELECT current_cell_set(id) FROM collections WHERE name = :n"),
            {"n": collection},
        ).scalar_one()
        for stored in reversed(runs.list_runs(conn, collection)):
            p = stored.params
            if (
                stored.label == label
                and p.get("prior") == prior
                and p.get("seed") == seed
                and p.get("cell_set_id") == current
                and stored.code_version == version
            ):
                return runs.load(conn, stored.id)
    return None


def _example_matches(
    engine: Engine, collection: str, outcomes: list[Outcome], out: Path, count: int = 2
) -> list[Path]:
    """The query beside its top result for the ``count`` best-scoring right answers."""
    with engine.connect() as conn:
        max_side = max_side_of(conn, collection)
    right = [o for o in outcomes if o.results and o.top_match and o.results[0].distance_m <= 80]
    right.sort(key=lambda o: -o.results[0].score)
    return [
        draw_top_match(o, max_side, out / f"match_{i}.png") for i, o in enumerate(right[:count], 1)
    ]
