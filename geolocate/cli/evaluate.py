"""`geolocate evaluate`: localize a query set with known positions and measure it."""

import math
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Column, Table

from geolocate import jsonio
from geolocate.cli import deprecated
from geolocate.cli.context import settings_of
from geolocate.cli.options import (
    ID_MAX,
    AsJson,
    Budget,
    Checks,
    Collection,
    DistanceThreshold,
    Insecure,
    Leaves,
    MaxDist,
    MemoryBudget,
    MinConfidence,
    Placement,
    Preselect,
    QueryMaxFeatures,
    QueryMaxSide,
    Quiet,
    RotatedRetry,
    Scheduler,
    SearchPlacement,
    Verbose,
    dask_settings,
    search_options,
)
from geolocate.cli.progress import Reporter
from geolocate.cli.schemes import run_schemes
from geolocate.cli.stored_runs import print_compare, print_list
from geolocate.database import open_catalogue
from geolocate.errors import ConfigError
from geolocate.evaluate import runs
from geolocate.evaluate.job import EvaluationJob, run_evaluation
from geolocate.evaluate.runner import EvalOptions
from geolocate.evaluate.schemes import check_schemes
from geolocate.evaluate.tables import INTERVAL_NOTE, ablation_rows, summary_rows
from geolocate.evaluate.truth import load_queries
from geolocate.parallel import workers_or_all
from geolocate.query.match import DEFAULT_MAX_DIST_SQ, MatchParams
from geolocate.query.pipeline import DEFAULT_MEMORY_BUDGET, QueryOptions
from geolocate.query.pool import PoolParams
from geolocate.query.searchers import DEFAULT_ST
from geolocate.words import plural
from geolocate.workspace import Workspace

out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def evaluate(
    ctx: typer.Context,
    collection: Collection = None,
    queries: Annotated[
        Path | None,
        typer.Option(
            "--queries",
            help="Query photos with EXIF GPS (a folder), or a CSV path,lat,lon[,role,matches] "
            "(with a role column, only 'query' rows).",
        ),
    ] = None,
    within: Annotated[
        float,
        typer.Option("--within", help="A result this close (m) to the truth is right.", min=0),
    ] = 80.0,
    top_k: Annotated[
        str, typer.Option("--top-k", "-k", help="Top-k cut-offs, comma separated.")
    ] = "1,5,10,20,50",
    prior: Annotated[
        str,
        typer.Option(
            "--prior",
            help="none, or truth:RADIUS_M: a circle of that radius, its centre displaced "
            "uniformly within it from the truth (a simulated GPS fix; seeded).",
        ),
    ] = "none",
    seed: Annotated[int, typer.Option("--seed", help="Seed of the simulated priors.", min=0)] = 0,
    label: Annotated[str | None, typer.Option("--label", help="A name for the run.")] = None,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output",
            "-o",
            help="Folder for queries.csv, summary.json and (with --plots) the PNGs. Default: "
            "<data folder>/evaluations/run-<id> (with --schemes: one subfolder per scheme).",
            show_default=False,
        ),
    ] = None,
    with_plots: Annotated[
        bool,
        typer.Option(
            "--plots",
            help="Also draw recall_at_k.png, precision_at_k.png and coverage.png into --output.",
        ),
    ] = False,
    plot: Annotated[Path | None, typer.Option("--plot", hidden=True)] = None,  # deprecated
    ablate: Annotated[
        bool,
        typer.Option(
            "--ablate",
            help="Also rank by: the single best cell; all cells pooled; + verification; "
            "+ prior filter.",
        ),
    ] = False,
    checks: Checks = MatchParams.checks,
    preselect: Preselect = MatchParams.preselect,
    max_dist: MaxDist = DEFAULT_MAX_DIST_SQ,
    min_confidence: MinConfidence = PoolParams.unknown_below,
    max_features: QueryMaxFeatures = None,
    max_side: QueryMaxSide = None,
    rotated_retry: RotatedRetry = False,
    memory_budget_mb: MemoryBudget = DEFAULT_MEMORY_BUDGET >> 20,
    workers: Annotated[
        int,
        typer.Option(
            "--workers",
            "-j",
            help="Query processes (0: all cores); each keeps --memory-budget of indexes. "
            "Latencies then include the competition for cores.",
            min=0,
        ),
    ] = 1,
    list_runs: Annotated[
        bool, typer.Option("--list", help="List the stored runs (of --collection if given).")
    ] = False,
    compare: Annotated[
        bool,
        typer.Option(
            "--compare",
            help="Show stored runs side by side, with the paired difference of each against "
            "the first and its 95% interval: --compare 3 4 [5 ...].",
        ),
    ] = False,
    run_ids: Annotated[
        list[int] | None,
        typer.Argument(
            help="With --compare: the ids of the runs (`--list` shows them).",
            show_default=False,
            min=1,
            max=ID_MAX,
        ),
    ] = None,
    schemes: Annotated[
        str | None,
        typer.Option(
            "--schemes",
            help="Compare cell schemes on the same queries, one stored run each, some of "
            "dynamic,fixed,single (the current set; a fixed-radius grid at equal index "
            "memory; one cell over everything), ikdt:M, dkdt:M (everything over M kd-trees, "
            "--budget shared). Builds missing baseline sets and indexes.",
        ),
    ] = None,
    as_json: AsJson = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
    placement: SearchPlacement = Placement.cells,
    leaves: Leaves = None,
    budget: Budget = None,
    st: DistanceThreshold = DEFAULT_ST,
    scheduler: Scheduler = None,
    insecure: Insecure = False,
) -> None:
    """Measure localization on queries whose positions are known.

    Reports, per k, the share of queries with a result within --within metres among the
    top k (the cell paper's Fig. 10); precision@k where the true database matches are known
    (a manifest's matches column); the median and 90th-percentile error of the estimated
    position; and how the confidence behaves (share answered, precision of the answers).
    The run is stored in the catalogue (evaluation_runs, evaluation_queries) with a
    per-query CSV; every call evaluates anew and stores a new run (only `geolocate demo`
    reuses a stored run made with the same queries, cells, indexes and code). Results go
    to stdout, progress to stderr.

    Examples:

    \b
      geolocate evaluate -c city --queries city/manifest.csv --plots -o results/
      geolocate evaluate -c lund --queries lund/ --prior truth:200 --json
      geolocate evaluate -c lund --queries lund/ --max-features 4000 --max-side 1600
      geolocate evaluate --list
      geolocate evaluate --compare 3 4 5
      geolocate evaluate -c city --queries city/manifest.csv --schemes dynamic,fixed,single
      geolocate evaluate -c city --queries city/manifest.csv --placement dkdt -m 8 \
          --budget 128 --scheduler cluster

    --placement ikdt|dkdt searches a partition set (`index build --placement`); with
    --scheduler the searches run on a Dask cluster, and each of the --workers query
    processes is a root with its own connection to it.
    """
    settings = dask_settings(settings_of(ctx), scheduler, insecure)
    if list_runs or compare or run_ids:
        engine = open_catalogue(settings)
        if list_runs:
            with engine.connect() as conn:
                print_list(runs.list_runs(conn, collection), as_json)
            return
        if not compare or len(run_ids or []) < 2:
            raise ConfigError(
                "give --compare and two or more run ids, e.g. --compare 3 4 "
                "(`geolocate evaluate --list` shows them)"
            )
        with engine.connect() as conn:
            print_compare([runs.load(conn, r) for r in run_ids or []], as_json)
        return
    if plot is not None:
        deprecated.warn("--plot DIR", "--plots (the PNGs go into --output)")
    if queries is None:
        raise ConfigError("give --queries FOLDER|CSV (or --list, or --compare RUN RUN ...)")
    options = EvalOptions(
        within_m=within,
        ks=parse_ks(top_k),
        prior_radius_m=parse_prior(prior),
        seed=seed,
        ablate=ablate,
        workers=workers_or_all(workers),
        query=QueryOptions(
            match=MatchParams(checks=checks, max_dist_sq=max_dist, preselect=preselect),
            pool=PoolParams(unknown_below=min_confidence),
            memory_budget=memory_budget_mb << 20,
            search=search_options(settings, placement, scheduler, leaves, budget, st),
            max_features=max_features,
            max_side=max_side,
            rotated_retry=rotated_retry,
        ),
    )
    options.validate()  # bad options before the question of which collection
    names = [s.strip() for s in (schemes or "").split(",") if s.strip()]
    if schemes is not None:
        check_schemes(names)
    ws = Workspace.open(settings, collection)
    if schemes is not None:
        plot_dir = plot
        if with_plots and plot_dir is None:
            plot_dir = output or ws.data_dir / "evaluations" / f"schemes-{ws.collection}"
        run_schemes(ws, queries, options, names, label, output, plot_dir, as_json, quiet, verbose)
        return
    cases, skipped = load_queries(queries)  # bad input fails before any progress bar
    with Reporter(quiet=quiet or as_json, verbose=verbose) as progress:
        job = run_evaluation(
            ws,
            cases,
            options,
            progress,
            label=label,
            out_dir=output,
            plot_dir=plot,
            with_plots=with_plots,
            source=str(queries),
            skipped=skipped,
            overwrite=True,
        )
    _print_job(job, as_json)


def parse_prior(text: str) -> float | None:
    """``none`` -> None; ``truth:RADIUS_M`` -> the radius."""
    if text == "none":
        return None
    kind, _, radius = text.partition(":")
    try:
        value = float(radius)
    except ValueError:
        value = -1.0
    if kind != "truth" or not (value > 0 and math.isfinite(value)):
        raise ConfigError(
            f"--prior {text!r}: expected none or truth:RADIUS_M (e.g. truth:200, a simulated "
            "GPS fix displaced up to 200 m from the true position)"
        )
    return value


def parse_ks(text: str) -> tuple[int, ...]:
    try:
        ks = tuple(sorted({int(k) for k in text.split(",") if k.strip()}))
    except ValueError:
        ks = ()
    if not ks or ks[0] < 1:
        raise ConfigError(f"--top-k {text!r}: expected positive integers like 1,5,10,20,50")
    return ks


def _print_job(job: EvaluationJob, as_json: bool) -> None:
    summary = job.evaluation.summary
    if as_json:
        typer.echo(
            jsonio.dumps(
                {
                    "run": job.run_id,
                    "out_dir": str(job.out_dir),
                    "files": [str(f) for f in job.files],
                    "skipped": [str(s) for s in job.skipped],
                    **summary.as_dict(),
                }
            )
        )
        return
    for item in job.skipped:
        err.print(f"skipped: {item}")
    table = Table(Column("measure", no_wrap=True), "value", title=f"evaluation run {job.run_id}")
    for name, value in summary_rows(summary):
        table.add_row(name, value)
    out.print(table)
    out.print(INTERVAL_NOTE, markup=False)
    if job.evaluation.ablation:
        ablation = Table("stage", *[f"@{k}" for k in summary.ks], "precision@1", title="ablation")
        for row in ablation_rows(job.evaluation.ablation, summary.ks, summary):
            ablation.add_row(*row)
        out.print(ablation)
    out.print(f"per-query CSV and summary in {job.out_dir}")
    for f in job.files[2:]:
        out.print(f"plot: {f}")
    if job.skipped:
        out.print(f"{plural(len(job.skipped), 'query', 'queries')} skipped (listed on stderr)")
