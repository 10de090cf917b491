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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemes_prepare import (  # bench/ is the script's folder
    PROGRESS,
    Steps,
    build_indexes,
    dynamic_sets,
    ingest_db,
    render,
    say,
)
from schemes_report import write_outputs, write_results

from geolocate.catalogue import cellsets, collections
from geolocate.catalogue import runs as catalogue_runs
from geolocate.config import Settings
from geolocate.database import open_catalogue
from geolocate.evaluate import runs
from geolocate.evaluate.baselines import prepare_sets
from geolocate.evaluate.job import run_evaluation
from geolocate.evaluate.runner import EvalOptions
from geolocate.evaluate.truth import load_queries
from geolocate.query.match import MatchParams
from geolocate.query.pipeline import QueryOptions
from geolocate.workspace import Workspace


@dataclass
class RunSpec:
    """One evaluation of the bench: a cell set, a prior."""

    name: str  # column title, e.g. "dynamic 1000"
    scheme: str
    set_id: int
    prior_m: float | None


LABEL_PREFIX = "bench schemes: "


def label_of(spec: RunSpec) -> str:
    prior = "no prior" if spec.prior_m is None else f"prior {spec.prior_m:g} m"
    return f"{LABEL_PREFIX}{spec.name}, {prior}"


def evaluate_all(
    ws: Workspace,
    world: Path,
    specs: list[RunSpec],
    args: argparse.Namespace,
    steps: Steps,
    out: Path,
) -> dict[str, int]:
    """label -> run id, each run stored, or reused by the evaluate stage (same parameters,
    cells and clean code version)."""
    cases, _ = load_queries(world / "manifest.csv")
    done: dict[str, int] = {}
    for spec in specs:
        label = label_of(spec)
        say(f"[5] evaluate {label}: {len(cases)} queries")
        options = EvalOptions(
            prior_radius_m=spec.prior_m,
            seed=args.seed,
            workers=args.workers,
            cell_set_id=spec.set_id,
            # every query without a prior visits every cell (the paper's search, no coarse
            # index, so the schemes differ only by their cells): the whole set must stay
            # loaded, or the LRU cache reloads it for each query
            query=QueryOptions(
                memory_budget=args.memory_budget_mb << 20, match=MatchParams(preselect=0)
            ),
        )
        job = run_evaluation(
            ws,
            cases,
            options,
            PROGRESS,
            label=label,
            out_dir=out / "runs" / label.split(": ", 1)[1].replace(" ", "-").replace(",", ""),
            extra_params={"bench": "schemes", "scheme": spec.scheme, "source": str(world)},
            source=str(world / "manifest.csv"),
            overwrite=args.fresh,
        )
        done[label] = job.run_id
        steps.done(f"evaluate {spec.name}, {label.rsplit(', ', 1)[1]}", reused=job.reused)
    return done


def stored_specs(ws: Workspace) -> tuple[list[RunSpec], dict[str, int]]:
    """The bench's runs stored so far (the newest of each label, whatever code made it) in
    the bench's column order, and label -> run id: what a bench still evaluating, or
    stopped, has so far. Nothing is built or checked: only the stored runs are read."""
    with ws.engine.connect() as conn:
        col = collections.require(conn, ws.collection)
        serving = cellsets.get(conn, col).id
        listed = catalogue_runs.list_runs(conn, ws.collection)
    newest = {r.label: r for r in listed if r.label and r.label.startswith(LABEL_PREFIX)}
    specs = []
    for label, run in newest.items():
        name, prior = label.removeprefix(LABEL_PREFIX).rsplit(", ", 1)
        prior_m = None if prior == "no prior" else float(prior.split()[1])
        specs.append(RunSpec(name, run.params["scheme"], run.params["cell_set_id"], prior_m))

    def column(spec: RunSpec) -> tuple[int, int]:  # serving dynamic, fixed, single, the rest
        order = {"fixed": 1, "single": 2}.get(spec.scheme, 0 if spec.set_id == serving else 3)
        return order, spec.set_id

    specs.sort(key=lambda spec: (spec.prior_m is not None, spec.prior_m or 0.0, column(spec)))
    if not specs or column(specs[0])[0] != 0:
        raise SystemExit(f"{ws.collection}: no stored run of the serving dynamic set yet")
    return specs, {label_of(spec): newest[label_of(spec)].id for spec in specs}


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
    parser.add_argument(
        "--stored-only",
        action="store_true",
        help="evaluate nothing: report the runs stored so far (a bench still running, or "
        "stopped), the first column's run among them",
    )
    args = parser.parse_args()

    settings = Settings(data_dir=args.data_dir) if args.data_dir else Settings()
    data_dir = settings.data_dir
    steps = Steps()
    engine = open_catalogue(settings)
    steps.done("open catalogue")
    contrast = "" if args.density_contrast is None else f"-c{args.density_contrast:g}"
    name = f"city-{args.images}-{args.queries}-s{args.seed}{contrast}"
    world = data_dir / "bench-schemes" / name
    collection = f"bench-{name}"
    out = args.out or data_dir / "bench-schemes" / f"results-{name}"

    ws = Workspace(engine, data_dir, collection)
    if args.stored_only:
        specs, run_ids = stored_specs(ws)
        with engine.connect() as conn:
            n_ready = collections.image_counts(conn, ws.require())["n_ready"]
        n_maxes = sorted({int(s.name.split()[1]) for s in specs if s.scheme == "dynamic"})
        report(ws, world, specs, run_ids, args, steps, out, n_ready, n_maxes, ["stored runs"])
        return
    render(world, args, steps)
    n_ready = ingest_db(ws, world, args.workers, steps)
    main_n = max(6, n_ready // 10)
    n_maxes = (
        [int(v) for v in args.n_max.split(",")] if args.n_max else [main_n, main_n // 2, 2 * main_n]
    )
    say(f"[3] cells: dynamic n_max {', '.join(map(str, n_maxes))}")
    dyn = dynamic_sets(ws, n_maxes, args.workers, steps)
    nothing = build_indexes(ws, list(dyn.values()), args.workers)
    steps.done("dynamic indexes", reused=nothing)
    say("[4] fixed (equal index memory) and single: cell sets and indexes")
    chosen, notes = prepare_sets(
        ws, ["dynamic", "fixed", "single"], workers=args.workers, progress=PROGRESS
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
    run_ids = evaluate_all(ws, world, specs, args, steps, out)
    report(ws, world, specs, run_ids, args, steps, out, n_ready, n_maxes, notes)


def report(
    ws: Workspace,
    world: Path,
    specs: list[RunSpec],
    run_ids: dict[str, int],
    args: argparse.Namespace,
    steps: Steps,
    out: Path,
    n_ready: int,
    n_maxes: list[int],
    notes: list[str],
) -> None:
    """Tables, plots, results.md and results.json of these runs."""
    engine = ws.engine
    with engine.connect() as conn:
        made_by = sorted({runs.load(conn, i).code_version for i in run_ids.values()})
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
        "load_before": [round(v, 2) for v in steps.load_before],
        "code_version": ", ".join(made_by),  # of the runs: reused ones may be older
        "world": str(world),
        "collection": ws.collection,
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
