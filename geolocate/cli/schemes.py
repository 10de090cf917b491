"""`geolocate evaluate --schemes`: the same queries on dynamic, fixed and single-cell sets."""

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from geolocate.cli.progress import Reporter
from geolocate.evaluate import schemes as api
from geolocate.evaluate.runner import EvalOptions
from geolocate.evaluate.tables import comparison_rows
from geolocate.workspace import Workspace

out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def run_schemes(
    ws: Workspace,
    queries: Path,
    options: EvalOptions,
    schemes: list[str],
    label: str | None,
    out_dir: Path | None,
    plot_dir: Path | None,
    as_json: bool,
) -> None:
    """Run the comparison and print one table (or, with ``as_json``, the list of runs)."""
    with Reporter(quiet=as_json) as progress:
        report = api.evaluate_schemes(
            ws,
            queries,
            options,
            schemes,
            progress,
            label=label,
            out_dir=out_dir,
            plot_dir=plot_dir,
            overwrite=True,
        )
    if as_json:
        typer.echo(json.dumps(api.runs_json(report)))
        return
    for line in report.notes:
        err.print(f"note: {line}")
    table = Table("measure", *[r.scheme for r in report.runs], title=f"schemes on {ws.collection}")
    for measure, values in comparison_rows(report):
        table.add_row(measure, *values)
    out.print(table)
    for r in report.runs:
        out.print(f"{r.scheme}: run {r.job.run_id} ({r.label}), files in {r.job.out_dir}")
    for f in report.plots:
        out.print(f"plot: {f}")
