"""Does the dynamic scheme win? Dynamic vs fixed vs single cells, with enough queries to tell.

    .venv/bin/python bench/schemes.py                                 # 10,000 images, 500 queries
    .venv/bin/python bench/schemes.py --density-contrast 2000         # the paper's urban/rural
    .venv/bin/python bench/schemes.py --images 300 --queries 20       # a smoke run (~5 min)

On one synthetic city (fixed seed) it localizes the same queries on: the dynamic cell set
(n_max = a tenth of the database), a fixed-radius grid at the same index memory, one cell
over everything, and dynamic sets at two other n_max (half and twice), each without a
prior and with a simulated GPS prior of 200 m. It prints the measures with their 95%
Wilson intervals and the paired difference of every run against the dynamic set (paired
bootstrap over the queries), writes the plots and ``results.md`` / ``results.json``, and
the wall seconds of every step.

Every step reuses what a previous run left in the data folder (``--data-dir``, default the
geolocate data folder): the rendered city, the ingested images, the cell sets and their
indexes, and stored runs with the same parameters, cells and code version (from a clean
checkout; edited code evaluates again). A killed run re-run goes on where it stopped.
"""

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemes_report import write_outputs, write_results  # bench/ is the script's folder
from sqlalchemy import Engine, text

from geolocate.cells import build_dynamic
from geolocate.config import Settings
from geolocate.database import open_catalogue
from geolocate.evaluate import runs, schemes
from geolocate.evaluate.job import run_evaluation
from geolocate.evaluate.runner import EvalOptions
from geolocate.evaluate.truth import load_queries
from geolocate.index import build as index_build
from geolocate.index.flann import IndexParams
from geolocate.ingest import catalogue
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.parallel import counted_task, progress_bar
from geolocate.query.pipeline import QueryOptions

ORIGIN = (55.7047, 13.1910)
PROGRESS = sys.stdout.isatty()


def say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


@dataclass
class RunSpec:
    """One evaluation of the bench: a cell set, a prior."""

    name: str  # column title, e.g. "dynamic 1000"
    scheme: str
    set_id: int
    prior_m: float | None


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


def stored_run(engine: Engine, collection: str, spec: RunSpec, seed: int) -> int | None:
    """A run of this bench with the same label, prior, seed, cell set and clean code."""
    version = runs.code_version()
    if version.endswith(".dirty"):
        return None
    prior = EvalOptions(prior_radius_m=spec.prior_m).prior_label
    with engine.connect() as conn:
        for r in reversed(runs.list_runs(conn, collection)):
            p = r.params
            if (
                r.label == label_of(spec)
                and p.get("prior") == prior
                and p.get("seed") == seed
                and p.get("cell_set_id") == spec.set_id
                and r.code_version == version
            ):
                return r.id
    return None


def label_of(spec: RunSpec) -> str:
    prior = "no prior" if spec.prior_m is None else f"prior {spec.prior_m:g} m"
    return f"bench schemes: {spec.name}, {prior}"


def evaluate_all(
    engine: Engine,
    data_dir: Path,
    world: Path,
    collection: str,
    specs: list[RunSpec],
    args: argparse.Namespace,
    steps: Steps,
    out: Path,
) -> dict[str, int]:
    """label -> run id, each run stored or reused."""
    cases, _ = load_queries(world / "manifest.csv")
    done: dict[str, int] = {}
    for spec in specs:
        label = label_of(spec)
        found = None if args.fresh else stored_run(engine, collection, spec, args.seed)
        if found is not None:
            done[label] = found
            steps.done(f"evaluate {spec.name}, {label.rsplit(', ', 1)[1]}", reused=True)
            continue
        say(f"[5] evaluate {label}: {len(cases)} queries")
        options = EvalOptions(
            prior_radius_m=spec.prior_m,
            seed=args.seed,
            workers=args.workers,
            cell_set_id=spec.set_id,
            # every query without a prior visits every cell: the whole set must stay loaded,
            # or the LRU cache reloads it for each query
            query=QueryOptions(memory_budget=args.memory_budget_mb << 20),
        )
        with progress_bar(PROGRESS) as progress:
            advance, on_start = counted_task(progress, "localizing queries")
            job = run_evaluation(
                engine,
                data_dir,
                collection,
                cases,
                options,
                label=label,
                out_dir=out / "runs" / label.split(": ", 1)[1].replace(" ", "-").replace(",", ""),
                extra_params={"bench": "schemes", "scheme": spec.scheme, "source": str(world)},
                advance=advance,
                on_start=on_start,
                source=str(world / "manifest.csv"),
            )
        done[label] = job.run_id
        steps.done(f"evaluate {spec.name}, {label.rsplit(', ', 1)[1]}")
    return done


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=10_000)
    parser.add_argument("--queries", type=int, default=500)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--density-contrast",
        type=float,
        default=None,
        help="images per km² in the towns over the countryside (default: the city's, ~180)",
    )
    parser.add_argument(
        "--n-max",
        default=None,
        help="comma-separated n_max of the dynamic sets, the first matched by fixed and "
        "single (default: a tenth of the database, then half and twice that)",
    )
    parser.add_argument("--prior-m", type=float, default=200.0)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--data-dir", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--fresh", action="store_true", help="evaluate again even if stored")
    parser.add_argument(
        "--memory-budget-mb",
        type=int,
        default=6144,
        help="index cache of each query process; must hold one whole cell set (~4.4 GiB "
        "at 10,000 images)",
    )
    parser.add_argument(
        "--prepare-only",
        action="store_true",
        help="stop after the cell sets and indexes (the evaluations run on the next call)",
    )
    args = parser.parse_args()

    settings = Settings(data_dir=args.data_dir) if args.data_dir else Settings()
    data_dir = settings.data_dir
    load_before = os.getloadavg()
    steps = Steps()
    engine = open_catalogue(settings)
    steps.done("open catalogue")
    contrast = "" if args.density_contrast is None else f"-c{args.density_contrast:g}"
    name = f"city-{args.images}-{args.queries}-s{args.seed}{contrast}"
    world = data_dir / "bench-schemes" / name
    collection = f"bench-{name}"
    out = args.out or data_dir / "bench-schemes" / f"results-{name}"

    render(world, args, steps)
    n_ready = ingest_db(engine, data_dir, world, collection, args.workers, steps)
    main_n = max(6, n_ready // 10)
    n_maxes = (
        [int(v) for v in args.n_max.split(",")] if args.n_max else [main_n, main_n // 2, 2 * main_n]
    )
    say(f"[3] cells: dynamic n_max {', '.join(map(str, n_maxes))}")
    dyn = dynamic_sets(engine, collection, n_maxes, args.workers, steps)
    nothing = build_indexes(engine, data_dir, collection, list(dyn.values()), args.workers)
    steps.done("dynamic indexes", reused=nothing)
    say("[4] fixed (equal index memory) and single: cell sets and indexes")
    chosen, notes = schemes.prepare_sets(
        engine, data_dir, collection, ["dynamic", "fixed", "single"], workers=args.workers, note=say
    )
    steps.done("fixed and single sets + indexes", reused=all(s.reused for s in chosen[1:]))
    if args.prepare_only:
        say("prepared; the evaluations run when called without --prepare-only")
        return
    by_scheme = {s.scheme: s for s in chosen}
    columns = [
        (f"dynamic {n_maxes[0]}", "dynamic", dyn[n_maxes[0]]),
        ("fixed", "fixed", by_scheme["fixed"].set_id),
        ("single", "single", by_scheme["single"].set_id),
        *[(f"dynamic {n}", "dynamic", dyn[n]) for n in n_maxes[1:]],
    ]
    specs = [
        RunSpec(col, scheme, set_id, prior)
        for prior in (None, args.prior_m)
        for col, scheme, set_id in columns
    ]
    run_ids = evaluate_all(engine, data_dir, world, collection, specs, args, steps, out)
    conditions: dict[str, Any] = {
        "images": args.images,
        "ingested": n_ready,
        "queries": args.queries,
        "seed": args.seed,
        "density_contrast": args.density_contrast,
        "n_max": n_maxes,
        "prior_m": args.prior_m,
        "workers": args.workers,
        "cores": os.cpu_count(),
        "load_before": [round(v, 2) for v in load_before],
        "code_version": runs.code_version(),
        "world": str(world),
        "collection": collection,
        "notes": notes,
    }
    markdown, doc, files = write_outputs(
        engine, out, specs, [label_of(s) for s in specs], run_ids, conditions
    )
    steps.done("tables and plots")
    conditions["load_after"] = [round(v, 2) for v in os.getloadavg()]
    for f in files:
        say(f"plot: {f}")
    write_results(out, markdown, doc, steps, say)


if __name__ == "__main__":
    main()
