"""`geolocate demo`: the whole flow on a synthetic city (or real photos), one command."""

import dataclasses
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Column, Table

from geolocate import jsonio
from geolocate.cli.context import settings_of
from geolocate.cli.options import AsJson, Quiet, Verbose, Workers
from geolocate.cli.progress import Reporter
from geolocate.demo import DemoOptions, run_demo, small
from geolocate.evaluate.metrics import Summary
from geolocate.evaluate.tables import side_by_side
from geolocate.workspace import Workspace

out = Console(highlight=False, soft_wrap=True)


def demo(
    ctx: typer.Context,
    small_size: Annotated[
        bool, typer.Option("--small", help="A reduced world (240 images, 16 queries): ~1 min.")
    ] = False,
    data: Annotated[
        Path | None,
        typer.Option(
            "--data",
            help="A folder of real geotagged photos with a manifest.csv whose role column "
            "splits database (db) and query photos.",
        ),
    ] = None,
    images: Annotated[
        int, typer.Option("--images", help="Synthetic database images.", min=24)
    ] = DemoOptions.images,
    queries: Annotated[
        int, typer.Option("--queries", help="Synthetic queries.", min=1)
    ] = DemoOptions.queries,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the city and the priors.", min=0)] = (
        DemoOptions.seed
    ),
    prior_m: Annotated[
        float, typer.Option("--prior-m", help="Radius (m) of the simulated GPS prior.", min=1)
    ] = DemoOptions.prior_m,
    n_max: Annotated[
        int | None,
        typer.Option(
            "--n-max",
            help="Most images per cell. Default: a tenth of the database, at least 6.",
            show_default=False,
        ),
    ] = None,
    out_dir: Annotated[
        Path | None,
        typer.Option(
            "--output",
            "-o",
            help="Folder for the plots, CSVs and report. Default: "
            "<data folder>/demo/results-<name>.",
            show_default=False,
        ),
    ] = None,
    workers: Workers = 0,
    fresh: Annotated[
        bool, typer.Option("--fresh", help="Evaluate again even if the same runs are stored.")
    ] = False,
    as_json: AsJson = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Run the whole flow and show what it measures: the README's main job.

    Renders (or reuses) a synthetic city of a few thousand geotagged images, ingests its
    database images, splits them into dynamic cells, builds each cell's index, localizes
    the queries without and with a simulated GPS prior, prints a summary table and writes
    the plots (cell sizes, cell map, recall against k, precision against coverage, two
    example matches). A re-run reuses everything already built.

    Examples:

    \b
      geolocate demo                          # ~2,000 images, 50 queries
      geolocate demo --small                  # the size CI runs
      geolocate demo --data lund/ --prior-m 50   # a folder with manifest.csv
    """
    settings = settings_of(ctx)
    base = small() if small_size else DemoOptions()
    options = dataclasses.replace(
        base,
        images=base.images if small_size else images,
        queries=base.queries if small_size else queries,
        seed=base.seed if small_size else seed,
        prior_m=prior_m,
        n_max=n_max,
        data=data,
        out=out_dir,
        workers=workers,
        fresh=fresh,
    )
    ws = Workspace.open(settings, "demo")
    with Reporter(quiet=quiet or as_json, verbose=verbose) as progress:
        result = run_demo(ws, options, progress)
    if as_json:
        typer.echo(jsonio.dumps(result.as_dict()))
        return
    labels = list(result.summaries)
    table = Table(
        Column("measure", no_wrap=True),
        *[f"{label} (run {result.runs[label]})" for label in labels],
    )
    summaries = [Summary.from_dict(result.summaries[label]) for label in labels]
    for measure, values in side_by_side(summaries):
        table.add_row(measure, *values)
    out.print(table)
    steps = ", ".join(f"{step} {sec:.0f} s" for step, sec in result.seconds.items())
    out.print(f"took {sum(result.seconds.values()):.0f} s: {steps}")
    out.print(f"plots, per-query CSVs and the report in {result.out}:")
    for f in result.files:
        out.print(f"  {f.relative_to(result.out) if f.is_relative_to(result.out) else f}")
